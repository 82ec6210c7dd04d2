"""Where zone D evaluations fail, and whether those starts could be flown at all.

Reads ``quaddqn eval --json`` files of zone D and counts the failed episodes by the checkpoints
they had reached and the path they had flown. For each failed episode it then replays the same
held-out start (the same reset seed) under a family of open-loop manoeuvres — a hard turn to
one side for k steps, optionally straight for a few, then the opposite hard turn for k steps,
then straight — and counts those that get past the first wall (x > 10 m, 2 m beyond it) without
a collision: a start that no manoeuvre passes would be infeasible, not a learning failure::

    .venv/bin/python experiments/first_wall.py runs/wobbles/seed*/eval_D.json
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from quaddqn.env import NavConfig, NavVectorEnv

PAST_WALL_X_M = 10.0


def passes(env: NavVectorEnv, seed: int, actions: list[int], straight: int) -> bool:
    """Whether the open-loop ``actions`` (then ``straight``) take the drone past x = 10 m."""
    env.reset(seed=[seed])
    for t in range(60):
        action = actions[t] if t < len(actions) else straight
        _, _, terminated, truncated, _ = env.step(np.array([action]))
        if terminated[0] or truncated[0]:
            return False
        if env.sim.state[0, 0] > PAST_WALL_X_M:
            return True
    return False


def manoeuvres(n_actions: int) -> list[list[int]]:
    """Hard or half turns to either side for 2-15 steps, 0 or 3 straight, then back."""
    straight, out = n_actions // 2, []
    for turn in (0, 1, n_actions - 2, n_actions - 1):
        for k in range(2, 16):
            for hold in (0, 3):
                out.append([turn] * k + [straight] * hold + [n_actions - 1 - turn] * k)
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("evals", nargs="+", type=Path)
    args = parser.parse_args()
    env = NavVectorEnv(1, NavConfig(arena="wobbles", zone="D"), autoreset=False)
    n_actions = int(env.single_action_space.n)
    plans = manoeuvres(n_actions)
    for path in args.evals:
        rows = json.loads(path.read_text())["rows"]
        failed = [r for r in rows if not r["success"]]
        before_first = [r for r in failed if r["checkpoints"] == 0]
        print(
            f"{path}: {len(failed)} of {len(rows)} failed; {len(before_first)} before the first "
            f"checkpoint, after {min((r['path_length_m'] for r in before_first), default=0):.1f}"
            f" to {max((r['path_length_m'] for r in before_first), default=0):.1f} m of flight"
        )
        for r in before_first:
            ok = sum(passes(env, int(r["seed"]), plan, n_actions // 2) for plan in plans)
            print(
                f"  episode {r['episode']} (seed {r['seed']}): {ok} of {len(plans)} manoeuvres "
                "pass the first wall"
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
