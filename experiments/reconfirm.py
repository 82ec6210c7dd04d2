"""Re-run a finished run's confirmation with N episodes a candidate: what the run would have
picked with ``confirm_episodes = N`` (training and validations do not depend on it, and the
candidates and their validation episodes are saved in the run folder). Writes
``confirmation_N.csv`` and ``best_N.pt`` beside the run's own files; for runs with goals::

    .venv/bin/python experiments/reconfirm.py runs/wobbles/seed0/all 400
"""

from __future__ import annotations

import sys
from pathlib import Path

from quaddqn.agent import load_policy
from quaddqn.checkpoint import load_checkpoint, save_checkpoint
from quaddqn.seeds import confirmation_seed
from quaddqn.selection import Candidates, fly_validation


def main() -> int:
    if len(sys.argv) != 3:
        print("usage: reconfirm.py RUN_DIR EPISODES", file=sys.stderr)
        return 2
    run, episodes = Path(sys.argv[1]), int(sys.argv[2])
    state = load_checkpoint(run / "resume.pt", required=("candidates",))
    candidates = Candidates(run / "candidates", len(state["candidates"]))
    candidates.load_state_dict(state["candidates"])
    first = load_checkpoint(candidates.path(candidates.entries[0]["episode"]))
    zones = list(dict.fromkeys(row["zone"] for row in first["validation_rows"]))

    def fly(path: Path) -> list[dict]:
        config, act = load_policy(path)
        return fly_validation(config, zones, act, episodes, confirmation_seed)

    best, table = candidates.confirm(fly, True, zones)
    (run / f"confirmation_{episodes}.csv").write_text(table)
    save_checkpoint(run / f"best_{episodes}.pt", best)
    print(f"{run}: best_{episodes}.pt is the network of episode {best['episodes']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
