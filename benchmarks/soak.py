"""Soak: train for a long time and sample the trainer's resident memory (VmRSS).

Runs ``quaddqn train`` as a child process (the real CLI: run loop, metrics, TensorBoard,
checkpoints every ``--checkpoint-interval`` env steps) for ``--minutes``, reads the child's
``VmRSS`` from ``/proc/PID/status`` every ``--sample-s`` seconds, then stops it with SIGTERM (the
way a scheduler would) and checks it exits 130 with its checkpoint saved.

The replay memory is allocated up front and its pages become resident as it fills, so RSS climbs
until ``global_step`` reaches ``--buffer-size`` and should be flat after. The report gives RSS
when the memory filled, at the end, the least-squares slope after filling (MB/hour) and the
spread after filling::

    .venv/bin/python benchmarks/soak.py --minutes 60 --json runs/soak.json

Linux only (``/proc``). ``global_step`` is read from the run's ``metrics.csv`` (the step of the
last finished episode), so it lags the trainer by at most one episode.
"""

from __future__ import annotations

import argparse
import csv
import json
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


def rss_mb(pid: int) -> float | None:
    """Resident memory (MB) of process ``pid`` from ``/proc/PID/status``; None once it is gone."""
    try:
        with open(f"/proc/{pid}/status") as handle:
            for line in handle:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) / 1024.0  # kB
    except FileNotFoundError:
        return None
    return None


def last_global_step(metrics: Path) -> int:
    """The global step of the last complete row of ``metrics.csv`` (0 before any)."""
    try:
        lines = metrics.read_text().splitlines()
    except FileNotFoundError:
        return 0
    steps = [r["global_step"] for r in csv.DictReader(lines) if (r.get("global_step") or "")]
    return int(steps[-1]) if steps and steps[-1].isdigit() else 0


def config_text(args: argparse.Namespace) -> str:
    """The run's ``--config`` file: the defaults but for the memory size and the intervals."""
    return (
        f'[env]\narena = "{args.arena}"\nzone = "{args.zone}"\n'
        f"[dqn]\nbuffer_size = {args.buffer_size}\nlearning_starts = {args.learning_starts}\n"
        f"[run]\nnum_envs = {args.num_envs}\ncheckpoint_interval = {args.checkpoint_interval}\n"
        f"threads = {args.threads}\n"
    )


def summarise(samples: list[dict], buffer_size: int) -> dict:
    """RSS figures before and after the replay memory filled (MB, MB/hour)."""
    full = [s for s in samples if s["global_step"] >= buffer_size]
    out = {
        "samples": len(samples),
        "rss_start_mb": samples[0]["rss_mb"] if samples else None,
        "rss_max_mb": max(s["rss_mb"] for s in samples) if samples else None,
        "rss_end_mb": samples[-1]["rss_mb"] if samples else None,
        "memory_full_at_s": full[0]["t_s"] if full else None,
        "rss_at_full_mb": full[0]["rss_mb"] if full else None,
    }
    if len(full) >= 3:
        t_h = np.array([s["t_s"] for s in full]) / 3600.0
        rss = np.array([s["rss_mb"] for s in full])
        out["slope_after_full_mb_per_h"] = float(np.polyfit(t_h, rss, 1)[0])
        out["spread_after_full_mb"] = float(rss.max() - rss.min())
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--minutes", type=float, default=60.0)
    parser.add_argument("--sample-s", type=float, default=10.0)
    parser.add_argument("--arena", default="wobbles")
    parser.add_argument("--zone", default="D")
    parser.add_argument("--buffer-size", type=int, default=20_000)
    parser.add_argument("--learning-starts", type=int, default=2_000)
    parser.add_argument("--num-envs", type=int, default=4)
    parser.add_argument("--checkpoint-interval", type=int, default=2_000)
    parser.add_argument("--threads", type=int, default=0, help="torch threads (0: default)")
    parser.add_argument("--run-dir", type=Path, default=None, help="default: a temporary folder")
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args()

    with tempfile.TemporaryDirectory() as tmp:
        run_dir = args.run_dir or Path(tmp) / "run"
        config = Path(tmp) / "soak.toml"
        config.write_text(config_text(args))
        command = [sys.executable, "-m", "quaddqn.cli", "train", "--config", str(config)]
        command += ["--steps", "1000000000", "--run-dir", str(run_dir), "--quiet"]
        child = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        samples: list[dict] = []
        begin = time.monotonic()
        while time.monotonic() - begin < 60.0 * args.minutes and child.poll() is None:
            rss = rss_mb(child.pid)
            if rss is not None:
                sample = {
                    "t_s": round(time.monotonic() - begin, 1),
                    "global_step": last_global_step(run_dir / "metrics.csv"),
                    "rss_mb": round(rss, 1),
                }
                samples.append(sample)
                print(json.dumps(sample), flush=True)
            time.sleep(args.sample_s)
        crashed = child.poll() is not None
        if not crashed:
            child.send_signal(signal.SIGTERM)
        out, err = child.communicate(timeout=600)
        result = {
            "minutes": args.minutes,
            "config": config_text(args),
            "exit_code": child.returncode,
            "stopped_cleanly": not crashed and child.returncode == 130,
            "last_line": (out.strip().splitlines() or [""])[-1],
            "stderr_tail": err.strip().splitlines()[-3:],
            **summarise(samples, args.buffer_size),
            "rows": samples,
        }
    for key, value in result.items():
        if key not in ("rows", "config"):
            print(f"{key}: {value}")
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(result, indent=2) + "\n")
    return 0 if result["stopped_cleanly"] else 1


if __name__ == "__main__":
    sys.exit(main())
