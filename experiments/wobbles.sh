#!/usr/bin/env bash
# The paper's Wobbles protocol (section VII.B): pretrain on zones A and B, then train on zone D
# from that network; evaluate on 200 held-out episodes beside the reactive baseline.
#   SEED=0 OUT=runs/wobbles-seed0 experiments/wobbles.sh
set -euo pipefail
SEED=${SEED:-0}
OUT=${OUT:-runs/wobbles-seed$SEED}
Q=${QUADDQN:-quaddqn}
PRE=${PRE_EPISODES:-600}
MAIN=${D_EPISODES:-400}
$Q train --arena wobbles --zone A,B --episodes "$PRE" --seed "$SEED" --run-dir "$OUT/AB" --quiet
$Q train --arena wobbles --zone D --episodes "$MAIN" --seed "$SEED" --init "$OUT/AB/best.pt" \
  --run-dir "$OUT/D" --quiet
$Q eval "$OUT/D/best.pt" --zone D --episodes 200 --json "$OUT/eval_D.json"
$Q eval "$OUT/D/best.pt" --zone all --episodes 200 --json "$OUT/eval_all.json"
$Q eval --policy reactive --arena wobbles --zone D --episodes 200 --json "$OUT/reactive_D.json"
$Q plot "$OUT/D"
