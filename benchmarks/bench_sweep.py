"""A fixed grid of ``quaddqn sweep`` trials, run one after another and then two (or N) at a time
on a local Ray, on the same machine in one run: the ratio of the two wall-clock times.

Each trial is one CPU, one torch and one Numba thread (``cpus_per_trial = 1``); the grid is
``--trials`` seeds of one tiny-network config trained for ``--steps`` env steps each, so the
trials are alike. Timed: Tune's ``fit`` (the trials, from Ray's start to the last trial's end,
Ray's own start excluded: it is the same for both)::

    nice -n 0 .venv/bin/python benchmarks/bench_sweep.py                # 4 trials, 2 at a time
    .venv/bin/python benchmarks/bench_sweep.py --trials 2 --steps 200   # a quick check it works

Run it on a quiet machine: anything else on the cores is counted against the concurrent run.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

CONFIG = """\
[env]
zone = "A"
max_steps = 100
[dqn]
buffer_size = 20000
learning_starts = 500
precision = "fp32"
[run]
num_envs = 4
episodes = 0
steps = {steps}
threads = 1
validate_every = 0
"""


def cpu_model() -> str:
    """The CPU, as quaddqn labels its figures: model and instruction set."""
    from quaddqn.machine import detect

    return detect().kind


def run(folder: Path, trials: int, steps: int, concurrent: int) -> float:
    """Seconds Tune's fit took for the grid with ``concurrent`` trials at a time."""
    from quaddqn import sweep as sweeps
    from quaddqn.sweepfile import load

    work = folder / f"c{concurrent}"
    work.mkdir()
    (work / "tiny.toml").write_text(CONFIG.format(steps=steps))
    seeds = list(range(trials))
    (work / "grid.toml").write_text(
        f'[sweep]\nconfig = ["tiny.toml"]\nseeds = {seeds}\ncurriculum = false\n'
        "[eval]\nepisodes = 0\n"
    )
    sweep = load(work / "grid.toml", out=work / "out")
    result = sweeps.run_sweep(sweep, max_concurrent=concurrent, echo=lambda line: None)
    if result["failed"] or result["complete"] != trials:
        raise SystemExit(f"bench_sweep: the sweep did not finish: {result}")
    return result["fit_s"]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=4)
    parser.add_argument("--steps", type=int, default=4000, help="env steps a trial")
    parser.add_argument("--concurrent", type=int, default=2)
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        started = time.perf_counter()
        sequential = run(Path(tmp), args.trials, args.steps, 1)
        concurrent = run(Path(tmp), args.trials, args.steps, args.concurrent)
        total = time.perf_counter() - started
    result = {
        "cpu": cpu_model(),
        "trials": args.trials,
        "steps_per_trial": args.steps,
        "sequential_s": round(sequential, 2),
        f"concurrent_{args.concurrent}_s": round(concurrent, 2),
        "speedup": round(sequential / concurrent, 3),
        "bench_s": round(total, 1),
    }
    print(
        f"{args.trials} trials of {args.steps} env steps on {result['cpu']}: one at a time "
        f"{sequential:.1f} s, {args.concurrent} at a time {concurrent:.1f} s: "
        f"{result['speedup']:.2f}x"
    )
    if args.json is not None:
        args.json.write_text(json.dumps(result, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
