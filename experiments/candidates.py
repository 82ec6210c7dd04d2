"""Fly every kept candidate of a finished run (``RUN/candidates/episode-*.pt``, the networks
its confirmation chose ``best.pt`` from) on a set of evaluation episodes, and set what each
then flies beside what the run's own validation and confirmation saw of it: how good the pick
was, and what another rule would have picked. Keep every validated network a candidate with
``[run] confirm_top`` at least the number of validations::

    .venv/bin/python experiments/candidates.py runs/X --zone fields:pillars,D,blocks:goals \
        --episodes 200 --seed 3

Each candidate's ``quaddqn eval`` summary goes to ``RUN/candidates_eval/`` (already flown ones
are read back, so an interrupted study goes on); the table (markdown) is printed and written to
``RUN/candidates_seedS.md``. Evaluate on a seed no other choice looks at: the rule a study like
this favours is then checked on the usual evaluation seeds.
"""

from __future__ import annotations

import argparse
import csv
import json
import subprocess
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from summarise import zone_successes  # noqa: E402


def _pooled(run: Path) -> dict[int, dict]:
    """The run's confirmation.csv by episode: pooled validation and confirmation success."""
    table = run / "confirmation.csv"
    if not table.is_file():
        return {}
    with table.open(newline="") as f:
        return {int(row["episode"]): row for row in csv.DictReader(f)}


def _fly(candidate: Path, out: Path, zones: str, episodes: int, seed: int) -> dict:
    if not out.is_file():
        quaddqn = str(Path(sys.executable).parent / "quaddqn")
        command = [
            quaddqn, "eval", str(candidate), "--arena", "wobbles",
            "--zone", zones, "--per-zone", "--episodes", str(episodes), "--seed", str(seed),
            "--json", str(out),
        ]  # fmt: skip
        subprocess.run(command, check=True, stdout=subprocess.DEVNULL)
    return json.loads(out.read_text())


pooled_zones = zone_successes  # the per-zone pooled success of a confirmation.csv row


def table(run: Path, zones: list[str], seed: int, fly) -> str:
    """The markdown table: one row per candidate, ``fly(candidate, out_json)`` giving its
    ``quaddqn eval --per-zone`` summary."""
    candidates = sorted((run / "candidates").glob("episode-*.pt"))
    pooled = _pooled(run)
    folder = run / "candidates_eval"
    folder.mkdir(exist_ok=True)
    head = ["episode", "chosen", "pooled weakest", "pooled mean"]
    head += [f"{z} (collisions)" for z in zones] + ["mean", "weakest"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for candidate in candidates:
        episode = int(candidate.stem.split("-")[1])
        by_zone = fly(candidate, folder / f"{candidate.stem}_seed{seed}.json")["by_zone"]
        success = [100 * by_zone[z]["success_rate"] for z in zones]
        collisions = [100 * by_zone[z]["collision_rate"] for z in zones]
        row = pooled.get(episode, {})
        seen = pooled_zones(row)
        cells = [str(episode), row.get("chosen", ""), f"{100 * min(seen):.1f}" if seen else ""]
        cells.append(f"{100 * sum(seen) / len(seen):.1f}" if seen else "")
        cells += [f"{s:.1f} ({c:.1f})" for s, c in zip(success, collisions, strict=True)]
        cells += [f"{sum(success) / len(success):.1f}", f"{min(success):.1f}"]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("run", type=Path)
    parser.add_argument("--zone", required=True, help="comma-separated zones, flown one by one")
    parser.add_argument("--episodes", type=int, default=200)
    parser.add_argument("--seed", type=int, default=3, help="the evaluation seed")
    args = parser.parse_args()
    if not any((args.run / "candidates").glob("episode-*.pt")):
        print(f"{args.run}: no candidates/episode-*.pt", file=sys.stderr)
        return 2

    def fly(candidate: Path, out: Path) -> dict:
        return _fly(candidate, out, args.zone, args.episodes, args.seed)

    text = table(args.run, args.zone.split(","), args.seed, fly)
    (args.run / f"candidates_seed{args.seed}.md").write_text(text)
    print(text, end="")
    return 0


if __name__ == "__main__":
    sys.exit(main())
