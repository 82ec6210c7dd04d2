#!/usr/bin/env bash
# Ablations on zone D: the Wobbles protocol (experiments/wobbles.sh) with one change layered over
# every phase's config: plain DQN target, dueling head, no goal input, one frame instead of 4,
# one-step targets instead of 3-step returns.
#   SEEDS="0 1 2" ROOT=runs/ablations experiments/ablations.sh [dqn dueling nogoal stack1 nstep1]
# Each run lands in ROOT/NAME-seedS; summarise with
#   python experiments/summarise.py ROOT/dqn-seed* --eval D
set -euo pipefail
HERE=$(cd "$(dirname "$0")" && pwd)
ROOT=${ROOT:-runs/ablations}
NAMES=("$@")
[ ${#NAMES[@]} -gt 0 ] || NAMES=(dqn dueling nogoal stack1 nstep1)
for name in "${NAMES[@]}"; do
  for seed in ${SEEDS:-0}; do
    SEED=$seed OUT="$ROOT/$name-seed$seed" EXTRA="$HERE/configs/ablate_$name.toml" \
      "$HERE/wobbles.sh"
  done
done
