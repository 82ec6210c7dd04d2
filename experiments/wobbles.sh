#!/usr/bin/env bash
# The paper's Wobbles protocol (section VII.B): pretrain on zones A and B (a zone per episode),
# then train on zone D from that network, 1,000 episodes in all (300 + 700; the configs give the
# network a stack of 4 depth frames); optionally the final phase, a
# random zone per episode. Evaluates on 200 held-out episodes (evaluation seeds are never training
# seeds) per zone, beside the reactive baseline. One training seed per call:
#   SEED=0 OUT=runs/wobbles-seed0 experiments/wobbles.sh
# Options (environment variables):
#   PRE_EPISODES (300), D_EPISODES (700), FINAL_EPISODES (0: no random-zone phase; the
#   protocol runs 600)
#   FINAL_ZONES (all): the final phase's zones; a zone named twice is drawn twice as often
#   ONLY_FINAL=1: run the final phase alone, from the zone D network already in OUT/D
#   EXTRA: a TOML file layered over every phase's config (the ablations use it)
#   EVAL_EPISODES (200), QUADDQN (the command, default quaddqn)
set -euo pipefail
HERE=$(cd "$(dirname "$0")" && pwd)
SEED=${SEED:-0}
OUT=${OUT:-runs/wobbles-seed$SEED}
Q=${QUADDQN:-quaddqn}
PRE=${PRE_EPISODES:-300}
MAIN=${D_EPISODES:-700}
FINAL=${FINAL_EPISODES:-0}
FINAL_ZONES=${FINAL_ZONES:-all}
N=${EVAL_EPISODES:-200}
EXTRA_ARGS=()
if [ -n "${EXTRA:-}" ]; then EXTRA_ARGS=(--config "$EXTRA"); fi
mkdir -p "$OUT"
if [ -z "${ONLY_FINAL:-}" ]; then
  $Q train --arena wobbles --zone A,B --episodes "$PRE" --seed "$SEED" --run-dir "$OUT/AB" \
    --config "$HERE/configs/wobbles_AB.toml" "${EXTRA_ARGS[@]}" --quiet
  $Q train --arena wobbles --zone D --episodes "$MAIN" --seed "$SEED" --init "$OUT/AB/best.pt" \
    --run-dir "$OUT/D" --config "$HERE/configs/wobbles_D.toml" "${EXTRA_ARGS[@]}" --quiet
  $Q eval "$OUT/D/best.pt" --zone D --episodes "$N" --json "$OUT/eval_D.json"
  $Q eval "$OUT/D/latest.pt" --zone D --episodes "$N" --json "$OUT/eval_D_latest.json"
fi
LAST="$OUT/D"
if [ "$FINAL" -gt 0 ]; then
  $Q train --arena wobbles --zone "$FINAL_ZONES" --episodes "$FINAL" --seed "$SEED" --init "$OUT/D/best.pt" \
    --run-dir "$OUT/all" --config "$HERE/configs/wobbles_all.toml" "${EXTRA_ARGS[@]}" --quiet
  LAST="$OUT/all"
  for zone in A B C D; do
    $Q eval "$OUT/all/best.pt" --zone "$zone" --episodes "$N" --json "$OUT/eval_all_$zone.json"
  done
fi
if [ ! -f "$OUT/../reactive_D.json" ]; then
  $Q eval --policy reactive --arena wobbles --zone D --episodes "$N" --json "$OUT/../reactive_D.json"
fi
$Q plot "$OUT/D"
[ "$LAST" = "$OUT/D" ] || $Q plot "$LAST"
