"""``quaddqn bench train``: env steps per second while the Double DQN learns.

A :class:`~quaddqn.train.Trainer` with the default :class:`~quaddqn.train.TrainConfig` (its
drones, memory, batch, train frequency, and the learner the machine resolves: precision,
layout and threads, see :mod:`quaddqn.machine`), on the given arena
zone, in a temporary run folder. It collects untimed until learning starts, takes a few hundred
more env steps of learning untimed (oneDNN picks its kernels on first use), then times
:meth:`~quaddqn.train.Trainer.step` for the given number of env steps (summed over drones):
acting, stepping the drones, storing the transitions and the gradient steps they trigger.
The time is split between the parts by timing each call of the learner's ``act`` and ``update``,
the memory's ``sample`` and the env's ``step``; the rest is the loop's own bookkeeping.
Wall clock on a shared machine: compare figures only within one run.
"""

from __future__ import annotations

import os
import tempfile
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import torch

from quaddqn.bench import numba_threads
from quaddqn.errors import QuaddqnError
from quaddqn.runconfig import TrainConfig
from quaddqn.train import Trainer

WARMUP_STEPS = 400  # env steps of learning before the timing


class Timed:
    """A callable that adds the wall time of each call of ``fn`` to :attr:`seconds`."""

    def __init__(self, fn: Callable[..., Any]) -> None:
        self.fn, self.seconds, self.calls = fn, 0.0, 0

    def __call__(self, *args: Any, **kwargs: Any) -> Any:
        begin = time.perf_counter()
        try:
            return self.fn(*args, **kwargs)
        finally:
            self.seconds += time.perf_counter() - begin
            self.calls += 1


@contextmanager
def _timing(parts: dict[str, tuple[object, str]]) -> Iterator[dict[str, Timed]]:
    """Wrap the method ``name`` of each ``(owner, name)`` in a :class:`Timed` while inside."""
    timed = {key: Timed(getattr(owner, name)) for key, (owner, name) in parts.items()}
    for key, (owner, name) in parts.items():
        setattr(owner, name, timed[key])
    try:
        yield timed
    finally:
        for owner, name in parts.values():
            delattr(owner, name)  # back to the class's method


def prepare(
    run_dir: Path,
    arena: str = "wobbles",
    zone: str | None = "A",
    seed: int = 0,
    dqn: dict | None = None,
    warmup_steps: int = WARMUP_STEPS,
    run: dict | None = None,
) -> Trainer:
    """A default trainer on ``arena``'s ``zone`` in ``run_dir``, ``warmup_steps`` env steps past
    learning starts; ``dqn`` changes learner settings (e.g. ``{"precision": "fp32"}``), ``run``
    the run's (e.g. ``{"device": "cuda"}``)."""
    data = TrainConfig().to_dict()
    data["env"] = {**data["env"], "arena": arena}
    data["dqn"] = {**data["dqn"], **(dqn or {})}
    data["run"] = {**data["run"], **(run or {})}
    if zone is not None:
        data["env"]["zone"] = zone
    trainer = Trainer(TrainConfig.from_dict(data, source="bench train"), run_dir, seed=seed)
    trainer.start()
    while trainer.global_step <= trainer.config.dqn.learning_starts + warmup_steps:
        trainer.step()
    return trainer


def measure(trainer: Trainer, steps: int) -> dict:
    """Time ``trainer.step()`` for at least ``steps`` env steps; returns seconds and counts.

    ``seconds`` (wall), ``env_steps``, ``updates`` (gradient steps) and the seconds spent in
    ``act``, ``env``, ``sample`` and ``update``.
    """
    parts = {
        "act": (trainer.learner, "act"),
        "env": (trainer.env, "step"),
        "sample": (trainer.memory, "sample"),
        "update": (trainer.learner, "update"),
    }
    first = trainer.global_step
    with _timing(parts) as timed:
        begin = time.perf_counter()
        while trainer.global_step - first < steps:
            trainer.step()
        seconds = time.perf_counter() - begin
    out = {"seconds": seconds, "env_steps": trainer.global_step - first}
    out["updates"] = timed["update"].calls
    out.update({f"{key}_s": t.seconds for key, t in timed.items()})
    return out


def summarise(trainer: Trainer, m: dict) -> dict:
    """The figures of a :func:`measure` result (see :func:`run`)."""
    cfg, updates = trainer.config, max(m["updates"], 1)
    calls = m["env_steps"] / cfg.run.num_envs
    parts = ("act", "env", "sample", "update")
    return {
        "steps_per_s": m["env_steps"] / m["seconds"],
        "update_ms": 1e3 * m["update_s"] / updates,
        "sample_ms": 1e3 * m["sample_s"] / updates,
        "act_ms": 1e3 * m["act_s"] / calls,
        "env_step_ms": 1e3 * m["env_s"] / calls,
        **{f"{key}_pct": 100.0 * m[f"{key}_s"] / m["seconds"] for key in parts},
        "other_pct": 100.0 * (1.0 - sum(m[f"{key}_s"] for key in parts) / m["seconds"]),
        "updates": m["updates"],
        "env_steps": m["env_steps"],
    }


def run(arena: str = "wobbles", zone: str | None = "A", steps: int = 4000, seed: int = 0) -> dict:
    """Train with the default config and time ``steps`` env steps of it; returns the figures.

    ``steps_per_s`` (env steps, summed over drones, per wall-clock second of learning),
    ``threads`` (Numba's) and ``torch_threads``; ``update_ms`` and ``sample_ms`` (one gradient
    step and the memory sample feeding it), ``act_ms`` and ``env_step_ms`` (per step of all
    drones), each part's share of the time (``*_pct``), the settings that set the pace, and the
    1-minute load average before and after.
    """
    if steps < 1:
        raise QuaddqnError("bench train: --steps: must be >= 1")
    load_before = os.getloadavg()[0]
    with tempfile.TemporaryDirectory(prefix="quaddqn-bench-train-") as tmp:
        trainer = prepare(Path(tmp), arena, zone, seed)
        epsilon = trainer.epsilon()
        figures = summarise(trainer, measure(trainer, steps))
    cfg = trainer.config
    return {
        "arena": cfg.env.arena,
        "zone": cfg.env.zone,
        **figures,
        "threads": numba_threads(),
        "torch_threads": torch.get_num_threads(),
        "num_envs": cfg.run.num_envs,
        "batch_size": cfg.dqn.batch_size,
        "train_freq": cfg.dqn.train_freq,
        "gradient_steps": cfg.dqn.gradient_steps,
        "learning_starts": cfg.dqn.learning_starts,
        "precision": cfg.dqn.precision,
        "channels_last": cfg.dqn.channels_last,
        "precision_reason": trainer.compute.reason,
        "cpu": trainer.compute.cpu,
        "epsilon": epsilon,
        "load_avg_1min_before": load_before,
        "load_avg_1min_after": os.getloadavg()[0],
    }
