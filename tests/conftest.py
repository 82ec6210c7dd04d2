"""The tiny configurations the tests train with, in one place: a few dozen env steps on small
networks, in fp32 on one thread so that the numbers do not depend on the machine's choices.

Test modules import them (``from conftest import tiny_config``): pytest puts this folder on the
import path."""

from __future__ import annotations

import csv
from dataclasses import asdict, replace
from pathlib import Path

import tomli_w

from quaddqn.dqn import DQNConfig
from quaddqn.env import NavConfig
from quaddqn.runconfig import RunConfig, TrainConfig

#: The learner of the training tests: learning after 64 env steps, batches of 8.
TINY_DQN = DQNConfig(
    buffer_size=2000,
    learning_starts=64,
    train_freq=4,
    batch_size=8,
    target_update_interval=50,
    eps_decay_steps=300,
    hidden=32,
    precision="fp32",
)
#: The env of the fault tests: 52x52 frames, 240 Hz physics, episodes of at most 30 steps.
TINY_ENV = NavConfig(zone="A", max_steps=30, width=52, height=52, physics_hz=240.0)
#: ... and their learner: few updates (one per 16 env steps), a small memory.
TINY_FAULT_DQN = replace(TINY_DQN, buffer_size=500, learning_starts=32, train_freq=16)


def tiny_config(steps: int, zone: str = "A", policy_average: float = 0.0) -> TrainConfig:
    """A run of ``steps`` env steps on two drones, episodes of at most 40 steps."""
    return TrainConfig(
        env=NavConfig(zone=zone, max_steps=40),
        dqn=replace(TINY_DQN, policy_average=policy_average),
        run=RunConfig(
            num_envs=2,
            episodes=0,
            steps=steps,
            threads=1,
            checkpoint_interval=10_000,
            best_window=5,
        ),
    )


def with_run(config: TrainConfig, **run) -> TrainConfig:
    """``config`` with ``[run]`` keys replaced."""
    return replace(config, run=replace(config.run, **run))


def toml_text(env: NavConfig, dqn: DQNConfig, **run) -> str:
    """A ``--config`` file of these settings (only the keys that differ from the defaults)."""
    tables = {"env": _changed(env, NavConfig()), "dqn": _changed(dqn, DQNConfig()), "run": run}
    return tomli_w.dumps({k: v for k, v in tables.items() if v})


def _changed(config, default) -> dict:
    mine, base = asdict(config), asdict(default)
    return {k: v for k, v in mine.items() if v != base[k] and v is not None}


def metric_rows(path: Path) -> list[dict]:
    """A run's ``metrics.csv`` rows as read back, without the wall-clock column."""
    with open(path, newline="") as handle:
        rows = list(csv.DictReader(handle))
    for row in rows:
        row.pop("wall_s")
    return rows


def assert_resumes_exactly(make_config, steps: int, tmp_path: Path, seed: int):
    """Train ``make_config(steps)`` straight, and ``make_config(steps // 2)`` then resumed to
    ``steps``: the same weights to the bit and the same metrics rows. Returns the resumed
    trainer."""
    import torch

    from quaddqn.train import Trainer, resume

    straight = Trainer(make_config(steps), tmp_path / "straight", seed=seed)
    straight.start()
    straight.run(progress=False)
    first = Trainer(make_config(steps // 2), tmp_path / "split", seed=seed)
    first.start()
    first.run(progress=False)
    second = resume(tmp_path / "split", steps=steps)
    second.run(progress=False)
    a, b = straight.learner.online.state_dict(), second.learner.online.state_dict()
    for key in a:
        torch.testing.assert_close(a[key], b[key], rtol=0, atol=0)
    rows = metric_rows(tmp_path / "split" / "metrics.csv")
    assert metric_rows(tmp_path / "straight" / "metrics.csv") == rows
    return second
