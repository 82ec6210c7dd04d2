#!/usr/bin/env bash
# The paper's Blocks protocol (section VII.A): primitive "avoid only" training (no goal, reward
# per step survived), then goals that vary per episode (one of eight on a 20 m ring) from that
# network. Evaluates on 200 held-out episodes. One training seed per call:
#   SEED=0 OUT=runs/blocks-seed0 experiments/blocks.sh
# Options: AVOID_EPISODES (200), GOAL_EPISODES (800), EVAL_EPISODES (200), QUADDQN. The configs
# give the network a stack of 4 depth frames.
set -euo pipefail
HERE=$(cd "$(dirname "$0")" && pwd)
SEED=${SEED:-0}
OUT=${OUT:-runs/blocks-seed$SEED}
Q=${QUADDQN:-quaddqn}
N=${EVAL_EPISODES:-200}
mkdir -p "$OUT"
$Q train --arena blocks --zone avoid --episodes "${AVOID_EPISODES:-200}" --seed "$SEED" \
  --run-dir "$OUT/avoid" --config "$HERE/configs/blocks_avoid.toml" --quiet
$Q train --arena blocks --zone goals --episodes "${GOAL_EPISODES:-800}" --seed "$SEED" \
  --init "$OUT/avoid/best.pt" --run-dir "$OUT/goals" --config "$HERE/configs/blocks_goals.toml" \
  --quiet
$Q eval "$OUT/goals/best.pt" --zone goals --episodes "$N" --json "$OUT/eval_goals.json"
$Q eval "$OUT/goals/latest.pt" --zone goals --episodes "$N" --json "$OUT/eval_goals_latest.json"
if [ ! -f "$OUT/../reactive_goals.json" ]; then
  $Q eval --policy reactive --arena blocks --zone goals --episodes "$N" \
    --json "$OUT/../reactive_goals.json"
fi
$Q plot "$OUT/goals"
