"""The results table of experiment folders: one row per training seed, then the mean and spread.

Each folder is what ``experiments/wobbles.sh`` or ``experiments/blocks.sh`` wrote: one run folder
per training phase (``AB``, ``D``, ``all`` / ``avoid``, ``goals``), each with its ``metrics.csv``,
and ``eval_<name>.json`` files from ``quaddqn eval --json``::

    .venv/bin/python experiments/summarise.py runs/wobbles-seed0 runs/wobbles-seed1 ... \\
        [--eval D] [--phases AB D] [--json FILE]

Columns: success and collisions of each evaluation (held-out seeds), training episodes and env
steps summed over the phases, and trainer time (the training loop's own clock, from the last
``wall_s`` of each phase's ``metrics.csv``) summed over the phases. A second table gives the
paper's smoothness figures per phase: the largest roll in the last 100 episodes and the share of
sharp turn commands (the largest yaw rates) in the first and the last 100. A third gives, per
phase, the validation that picked ``best.pt`` (from ``validation.csv``, or the candidate that
``confirmation.csv`` chose).
"""

from __future__ import annotations

import argparse
import csv
import json
import statistics
import sys
from pathlib import Path

PHASES = ("avoid", "AB", "goals", "D", "all")


def phase_rows(folder: Path, phases: tuple[str, ...] = PHASES):
    """``(phase, metrics rows)`` of each of ``phases`` whose ``metrics.csv`` has episodes."""
    for phase in phases:
        metrics = folder / phase / "metrics.csv"
        if metrics.exists():
            with metrics.open() as handle:
                rows = list(csv.DictReader(handle))
            if rows:
                yield phase, rows


def phase_totals(folder: Path, phases: tuple[str, ...] = PHASES) -> dict:
    """Episodes, env steps and trainer seconds summed over ``phases`` found in ``folder``."""
    totals = {"phases": [], "episodes": 0, "env_steps": 0, "trainer_s": 0.0}
    for phase, rows in phase_rows(folder, phases):
        totals["phases"].append(phase)
        totals["episodes"] += len(rows)
        totals["env_steps"] += max(int(r["global_step"]) for r in rows)
        totals["trainer_s"] += float(rows[-1]["wall_s"])
    return totals


def smoothness(folder: Path, n: int = 100) -> dict[str, dict]:
    """Per phase: the largest |roll| of any of its last ``n`` episodes (deg) and the share of
    sharp turn commands in its first and last ``n`` episodes (the paper's smoothness figures)."""
    out = {}
    for phase, rows in phase_rows(folder):
        if len(rows) < 2 * n:
            continue

        def share(part: list[dict]) -> float:
            steps = sum(int(r["length"]) for r in part)
            return sum(float(r["sharp_share"]) * int(r["length"]) for r in part) / steps

        out[phase] = {
            "roll_max_abs_deg_last": max(float(r["roll_max_abs_deg"]) for r in rows[-n:]),
            "sharp_share_first": share(rows[:n]),
            "sharp_share_last": share(rows[-n:]),
        }
    return out


def best_picks(folder: Path) -> dict[str, dict]:
    """Per phase with a ``validation.csv``: the validation that picked ``best.pt`` (the last row
    marked best) and how many validations the phase ran; where a ``confirmation.csv`` chose
    among the best few, the chosen one, its numbers over both sets of episodes. ``weakest``: its
    weakest zone's success (``success_<zone>`` columns; ``None`` with one zone)."""
    out = {}
    for phase in PHASES:
        path = folder / phase / "validation.csv"
        if not path.exists():
            continue
        rows = _csv_rows(path)
        picked = [r for r in rows if r["best"] == "1"]
        confirmed = _csv_rows(folder / phase / "confirmation.csv")
        chosen = [r for r in confirmed if r["chosen"] == "1"] or picked
        if chosen:
            pick = chosen[-1]
            zones = zone_successes(pick)
            out[phase] = {
                "episode": int(pick["episode"]),
                "success": float(pick["success_rate"]),
                "collision": float(pick["collision_rate"]),
                "weakest": min(zones) if zones else None,
                "validations": len(rows),
                "confirmed": len(confirmed),
            }
    return out


def zone_successes(row: dict) -> list[float]:
    """The per-zone success of one validation.csv or confirmation.csv row (its
    ``success_<zone>`` columns; the overall ``success_rate`` and zones it did not fly left out)."""
    return [
        float(value)
        for key, value in row.items()
        if key.startswith("success_") and key != "success_rate" and value not in ("", "nan")
    ]


def _csv_rows(path: Path) -> list[dict]:
    if not path.exists():
        return []
    with path.open() as handle:
        return list(csv.DictReader(handle))


def evaluations(folder: Path) -> dict[str, dict]:
    """``{name: summary}`` of every ``eval_*.json`` in ``folder`` (name without ``eval_``)."""
    out = {}
    for path in sorted(folder.glob("eval_*.json")):
        data = json.loads(path.read_text())
        out[path.stem.removeprefix("eval_")] = {
            "success": data["success_rate"],
            "collision": data["collision_rate"],
            "episodes": data.get("episodes", len(data.get("rows", []))),
        }
    return out


def summarise(folders: list[Path], phases: tuple[str, ...] = PHASES) -> dict:
    """Per-folder rows (totals over ``phases``) and, per evaluation, the mean, min and max."""
    rows = [
        {
            "folder": str(f),
            **phase_totals(f, phases),
            "evals": evaluations(f),
            "smooth": smoothness(f),
            "best": best_picks(f),
        }
        for f in folders
    ]
    names = sorted({name for r in rows for name in r["evals"]})
    spread = {}
    for name in names:
        for key in ("success", "collision"):
            values = [r["evals"][name][key] for r in rows if name in r["evals"]]
            spread[f"{name}_{key}"] = {
                "mean": statistics.fmean(values),
                "min": min(values),
                "max": max(values),
                "n": len(values),
            }
    return {"rows": rows, "spread": spread, "evals": names}


def markdown(summary: dict, names: list[str]) -> str:
    """A markdown table: folder, success / collisions per evaluation, episodes, steps, time."""
    head = ["run"] + [f"{n} success / collisions" for n in names]
    head += ["episodes", "env steps", "trainer time"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for row in summary["rows"]:
        cells = [Path(row["folder"]).name]
        for name in names:
            e = row["evals"].get(name)
            cells.append(f"{100 * e['success']:.1f}% / {100 * e['collision']:.1f}%" if e else "-")
        cells += [
            str(row["episodes"]),
            f"{row['env_steps']:,}",
            f"{row['trainer_s'] / 60:.0f} min",
        ]
        lines.append("| " + " | ".join(cells) + " |")
    cells = ["mean (min-max)"]
    for name in names:
        s, c = summary["spread"][f"{name}_success"], summary["spread"][f"{name}_collision"]
        cells.append(
            f"**{100 * s['mean']:.1f}%** ({100 * s['min']:.1f}-{100 * s['max']:.1f}) / "
            f"{100 * c['mean']:.1f}%"
        )
    lines.append("| " + " | ".join(cells + ["", "", ""]) + " |")
    lines += [
        "",
        "| run | phase | largest roll, last 100 episodes | sharp commands, first / last 100 |",
    ]
    lines.append("|---|---|---|---|")
    for row in summary["rows"]:
        for phase, m in row["smooth"].items():
            lines.append(
                f"| {Path(row['folder']).name} | {phase} | {m['roll_max_abs_deg_last']:.1f} deg | "
                f"{100 * m['sharp_share_first']:.0f}% / {100 * m['sharp_share_last']:.0f}% |"
            )
    picks = [(row, phase, b) for row in summary["rows"] for phase, b in row["best"].items()]
    if picks:
        lines += [
            "",
            "| run | phase | `best.pt` from episode | its validation success / collisions "
            "| weakest zone |",
        ]
        lines.append("|---|---|---|---|---|")
        for row, phase, b in picks:
            how = f"of {b['validations']} validations"
            if b["confirmed"]:
                how += f"; confirmed among {b['confirmed']}, numbers over both sets"
            weakest = "-" if b["weakest"] is None else f"{100 * b['weakest']:.0f}%"
            lines.append(
                f"| {Path(row['folder']).name} | {phase} | {b['episode']} ({how}) | "
                f"{100 * b['success']:.0f}% / {100 * b['collision']:.0f}% | {weakest} |"
            )
    return "\n".join(lines)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("folders", nargs="+", type=Path)
    parser.add_argument("--eval", action="append", default=None, help="evaluations to show")
    parser.add_argument("--phases", nargs="+", default=list(PHASES), help="phases the totals count")
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args()
    missing = [str(f) for f in args.folders if not f.is_dir()]
    if missing:
        print(f"summarise: no such folder: {', '.join(missing)}", file=sys.stderr)
        return 2
    summary = summarise(args.folders, tuple(args.phases))
    print(markdown(summary, args.eval or summary["evals"]))
    if args.json is not None:
        args.json.write_text(json.dumps(summary, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
