"""Learning curves of several training seeds of one protocol, phases end to end, in one figure.

For each experiment folder (one per seed, as ``experiments/wobbles.sh`` writes them), the
phases' ``metrics.csv`` are joined in order (``AB`` then ``D``, or ``avoid`` then ``goals``) and
the rolling success rate (and, dashed, the collision rate) over ``--window`` episodes is drawn
against the episode count, with the greedy validations of each phase (``validation.csv``) as
dots; a vertical line marks where each phase starts::

    .venv/bin/python experiments/curves.py runs/wobbles/seed* --phases AB D \\
        --out docs/figures/wobbles_success.png
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from quaddqn.viz.maps import save_figure
from quaddqn.viz.plots import plt, read_metrics, read_validation, rolling_mean


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("folders", nargs="+", type=Path)
    parser.add_argument("--phases", nargs="+", default=["AB", "D"])
    parser.add_argument("--window", type=int, default=50)
    parser.add_argument("--title", default=None)
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args()
    fig, ax = plt.subplots(figsize=(8, 4))
    starts: list[int] = []
    for k, folder in enumerate(args.folders):
        success, collision, begin = [], [], []
        checks_at, checks = [], []
        for phase in args.phases:
            metrics = read_metrics(folder / phase / "metrics.csv")
            begin.append(sum(len(s) for s in success))
            success.append(metrics["success"])
            collision.append(metrics["collision"])
            validation = read_validation(folder / phase / "validation.csv")
            if validation is not None:
                checks_at.append(begin[-1] + validation["episode"])
                checks.append(validation["success_rate"])
        starts = begin if len(begin) > len(starts) else starts
        color = f"C{k}"
        episodes = np.arange(1, sum(len(s) for s in success) + 1)
        ax.plot(
            episodes,
            rolling_mean(np.concatenate(success), args.window),
            color=color,
            label=f"{folder.name} success",
        )
        ax.plot(
            episodes,
            rolling_mean(np.concatenate(collision), args.window),
            color=color,
            linestyle="--",
            alpha=0.6,
            label=f"{folder.name} collision",
        )
        if checks:
            ax.plot(
                np.concatenate(checks_at),
                np.concatenate(checks),
                "o",
                color=color,
                ms=3,
                alpha=0.7,
                label=f"{folder.name} validation (greedy)",
            )
    for start, phase in zip(starts, args.phases, strict=True):
        ax.axvline(start, color="grey", linewidth=0.8)
        ax.text(start + 5, 1.02, phase, color="grey", fontsize=9)
    ax.set_xlabel("training episode (all phases)")
    ax.set_ylabel(f"rate (mean of {args.window} episodes)")
    ax.set_ylim(0, 1.08)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, ncol=2, loc="center left")
    ax.set_title(args.title or " then ".join(args.phases))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    save_figure(fig, args.out)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
