"""Faults: SIGKILL at random moments, failed writes, non-finite losses and weights in training.

A training run killed at any moment (inside a checkpoint write included) leaves checkpoints that
load, ``--resume`` continues from the latest, and at most one checkpoint interval of progress
(plus one step of the drones) is lost. A write that fails raises a one-line QuaddqnError naming
the file and leaves the previous checkpoint as it was. A non-finite loss or weight stops training
with a message saying where, and the checkpoint on disk stays the last good one.
"""

from __future__ import annotations

import csv
import errno
import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pytest
import torch
from click.testing import CliRunner
from conftest import TINY_ENV, TINY_FAULT_DQN, toml_text

import quaddqn.checkpoint as checkpoint
import quaddqn.files as files
from quaddqn.agent import load_policy
from quaddqn.checkpoint import load_checkpoint
from quaddqn.cli import main
from quaddqn.dqn import DQNLearner
from quaddqn.errors import QuaddqnError
from quaddqn.runconfig import RunConfig, TrainConfig
from quaddqn.train import Trainer, resume

NUM_ENVS = 2
INTERVAL = 24  # env steps between checkpoints (12 steps of the two drones)
TINY_DQN = TINY_FAULT_DQN
TINY_TOML = toml_text(
    TINY_ENV, TINY_DQN, num_envs=NUM_ENVS, threads=1, checkpoint_interval=INTERVAL
)
CHILD_ENV = {
    **os.environ,
    "OMP_NUM_THREADS": "1",
    "NUMBA_NUM_THREADS": "1",
    "PYTHONUNBUFFERED": "1",
}


def tiny(steps: int) -> TrainConfig:
    return TrainConfig(
        env=TINY_ENV,
        dqn=TINY_DQN,
        run=RunConfig(
            num_envs=NUM_ENVS, episodes=0, steps=steps, threads=1, checkpoint_interval=INTERVAL
        ),
    )


@pytest.fixture(scope="module")
def trained_run(tmp_path_factory) -> Path:
    """A run folder after 96 env steps (checkpoints at 24, 48, 72, 96); copy it before use."""
    run = tmp_path_factory.mktemp("faults") / "run"
    trainer = Trainer(tiny(96), run, seed=1)
    trainer.start()
    trainer.run(progress=False)
    return run


@pytest.fixture
def run_copy(trained_run, tmp_path) -> Path:
    return Path(shutil.copytree(trained_run, tmp_path / "run"))


def _step_of(path: Path) -> int:
    payload = load_checkpoint(path, required=("global_step",))
    return int(payload["global_step"])


def _resume_step(run: Path) -> int:
    return int(
        load_checkpoint(run / "resume.pt", required=("counters",))["counters"]["global_step"]
    )


def _temporaries(run: Path) -> list[str]:
    return sorted(p.name for p in run.glob(".*.tmp"))


# ---------------------------------------------------------------- failed writes


def _disk_full_after(limit_bytes: int):
    """An ``os.fdopen`` whose binary files accept ``limit_bytes`` then fail with ENOSPC."""
    real_fdopen = os.fdopen

    class Full:
        def __init__(self, handle) -> None:
            self.handle, self.written = handle, 0

        def write(self, data) -> int:
            self.written += len(data)
            if self.written > limit_bytes:
                raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
            return self.handle.write(data)

        def __getattr__(self, name):
            return getattr(self.handle, name)

        def __enter__(self):
            return self

        def __exit__(self, *exc) -> None:
            self.handle.close()

    return lambda fd, *args, **kwargs: Full(real_fdopen(fd, *args, **kwargs))


def _fail_replace(*args, **kwargs):
    raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))


def _fail_mkstemp(*args, **kwargs):
    raise OSError(errno.EROFS, os.strerror(errno.EROFS))


@pytest.mark.parametrize(
    ("target", "name", "fake", "reason"),
    [
        (checkpoint.os, "fdopen", _disk_full_after(4096), "No space left on device"),
        (checkpoint.os, "replace", _fail_replace, "No space left on device"),
        (files.tempfile, "mkstemp", _fail_mkstemp, "Read-only file system"),
    ],
    ids=["disk-full-mid-write", "disk-full-at-rename", "read-only-folder"],
)
def test_a_failed_checkpoint_write_is_one_line_and_keeps_the_previous(
    run_copy, monkeypatch, target, name, fake, reason
):
    before_bytes = (run_copy / "resume.pt").read_bytes()
    trainer = resume(run_copy, steps=200)
    trainer.global_step += 1  # anything that would tell the files apart
    monkeypatch.setattr(target, name, fake)
    with pytest.raises(QuaddqnError) as info:
        trainer.save()
    monkeypatch.undo()
    message = str(info.value)
    assert message == f"{run_copy / 'resume.pt'}: cannot write the checkpoint: {reason}"
    assert (run_copy / "resume.pt").read_bytes() == before_bytes
    assert _resume_step(run_copy) == 96
    assert _temporaries(run_copy) == []


def test_a_failed_write_from_the_cli_is_one_line_exit_2(run_copy, monkeypatch):
    monkeypatch.setattr(checkpoint.os, "fdopen", _disk_full_after(4096))
    result = CliRunner().invoke(main, ["train", "--resume", str(run_copy), "--steps", "200"])
    assert result.exit_code == 2, result.output
    last = result.output.strip().splitlines()[-1]
    assert last == (
        f"quaddqn: error: {run_copy / 'resume.pt'}: cannot write the checkpoint: "
        "No space left on device"
    )
    assert "Traceback" not in result.output
    assert _resume_step(run_copy) == 96


def test_a_read_only_run_folder_is_one_line_and_keeps_the_checkpoint(run_copy, monkeypatch):
    trainer = resume(run_copy, steps=200)
    if os.geteuid() == 0:
        # Root writes into a folder without write bits: refuse at the OS call instead, as the
        # kernel refuses anyone else (EACCES on creating the temporary file in the folder).
        real = files.tempfile.mkstemp

        def refuse(*args, dir=None, **kwargs):
            if dir is not None and Path(dir) == run_copy:
                raise PermissionError(errno.EACCES, os.strerror(errno.EACCES))
            return real(*args, dir=dir, **kwargs)

        monkeypatch.setattr(files.tempfile, "mkstemp", refuse)
    else:
        os.chmod(run_copy, 0o555)
    try:
        with pytest.raises(
            QuaddqnError, match=r"resume\.pt: cannot write the checkpoint: Permission denied"
        ):
            trainer.save()
    finally:
        os.chmod(run_copy, 0o755)
        monkeypatch.undo()
    assert _resume_step(run_copy) == 96


def test_a_failed_metrics_write_stops_with_the_file_named(run_copy, monkeypatch):
    trainer = resume(run_copy, steps=400)

    def full(self, row):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(csv.DictWriter, "writerow", full)
    with pytest.raises(QuaddqnError) as info:
        trainer.run(progress=False)
    assert str(info.value).startswith(f"{run_copy / 'metrics.csv'}: cannot write: No space left")
    assert _resume_step(run_copy) >= 96


def test_an_unwritable_run_folder_is_one_line_exit_2(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    config = tmp_path / "tiny.toml"
    config.write_text(TINY_TOML)
    result = CliRunner().invoke(
        main, ["train", "--config", str(config), "--run-dir", str(blocker / "run"), "--quiet"]
    )
    assert result.exit_code == 2
    assert result.output.strip().splitlines() == [
        f"quaddqn: error: {blocker / 'run'}: cannot create the run folder: Not a directory"
    ]


# ---------------------------------------------------------------- non-finite training


def _poison_update(monkeypatch, on_call: int, after: bool = False):
    """Make the ``on_call``-th learner update blow a weight up to NaN (before or after it)."""
    real = DQNLearner.update
    calls = {"n": 0}

    def update(self, batch):
        calls["n"] += 1
        if calls["n"] == on_call and not after:
            with torch.no_grad():
                next(self.online.parameters()).view(-1)[0] = float("nan")
        losses = real(self, batch)
        if calls["n"] == on_call and after:
            with torch.no_grad():
                next(self.online.parameters()).view(-1)[0] = float("nan")
        return losses

    monkeypatch.setattr(DQNLearner, "update", update)


@pytest.mark.parametrize(
    ("on_call", "after", "expected"),
    [
        (2, False, "training stopped at step 128: non-finite loss"),
        (3, True, "training stopped at step 144: the network's weights are non-finite"),
    ],
    ids=["nan-loss", "nan-weights-at-a-checkpoint"],
)
def test_non_finite_training_stops_and_keeps_the_last_good_checkpoint(
    run_copy, monkeypatch, on_call, after, expected
):
    good = (run_copy / "latest.pt").read_bytes()
    trainer = resume(run_copy, steps=400)
    # From step 96, updates come at 112, 128, 144 (every 16 env steps) and checkpoints at 120,
    # 144 (every 24): the checkpoint at 120 is the last good one either way.
    _poison_update(monkeypatch, on_call=on_call, after=after)
    with pytest.raises(QuaddqnError) as info:
        trainer.run(progress=False)
    message = str(info.value)
    assert message.startswith(expected), message
    assert message.endswith(f"the last checkpoint in {run_copy} is kept")
    assert _resume_step(run_copy) == 120
    assert (run_copy / "latest.pt").read_bytes() != good
    config, act = load_policy(run_copy / "latest.pt")
    payload = load_checkpoint(run_copy / "latest.pt", required=("model",))
    assert all(torch.isfinite(t).all() for t in payload["model"].values())


def test_non_finite_loss_from_the_cli_is_one_line_exit_2(run_copy, monkeypatch):
    _poison_update(monkeypatch, on_call=2)
    result = CliRunner().invoke(main, ["train", "--resume", str(run_copy), "--steps", "400"])
    assert result.exit_code == 2
    lines = result.output.strip().splitlines()
    assert lines[-1].startswith("quaddqn: error: training stopped at step 1")
    assert "non-finite loss" in lines[-1]
    assert _resume_step(run_copy) == 120


# ---------------------------------------------------------------- SIGKILL at random moments


def _launch(args: list[str]) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "quaddqn.cli", "train", *args, "--quiet"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=CHILD_ENV,
    )


def _observed_step(run: Path) -> int:
    """The largest global step in the complete rows of ``metrics.csv`` (0 if none)."""
    path = run / "metrics.csv"
    if not path.is_file():
        return 0
    lines = path.read_text().splitlines()
    header = lines[0].split(",") if lines else []
    steps = [
        int(row["global_step"])
        for row in csv.DictReader(lines)
        if None not in row.values() and len(row) == len(header) and row["global_step"].isdigit()
    ]
    return max(steps, default=0)


def _wait_for_temporary(run: Path, proc: subprocess.Popen, timeout_s: float) -> bool:
    """Poll until a checkpoint is being written (its temporary file exists)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and proc.poll() is None:
        try:
            if any(name.endswith(".tmp") and ".pt." in name for name in os.listdir(run)):
                return True
        except FileNotFoundError:
            pass
        time.sleep(0.0005)
    return False


def _kill_cycles(tmp_path: Path, kills: int, seed: int) -> dict:
    """Start, SIGKILL and resume a tiny run ``kills`` times; check the invariants each time."""
    rng = np.random.default_rng(seed)
    run = tmp_path / "run"
    config = tmp_path / "tiny.toml"
    config.write_text(TINY_TOML)
    fresh = ["--config", str(config), "--run-dir", str(run), "--steps", "1000000"]
    last_step, torn_writes, resumed = 0, 0, 0
    for cycle in range(kills):
        has_checkpoint = (run / "resume.pt").is_file()
        args = ["--resume", str(run), "--steps", "1000000"] if has_checkpoint else fresh
        proc = _launch(args)
        torn = False
        if cycle % 3 == 1:  # inside a checkpoint write
            torn = _wait_for_temporary(run, proc, timeout_s=180)
        elif cycle % 6 == 5:  # anywhere from start-up on
            time.sleep(float(rng.uniform(0.0, 4.0)))
        else:  # anywhere in the training loop
            first_line = proc.stdout.readline()
            if (run / "resume.pt").is_file():  # the live run's folder is locked against others
                refused = CliRunner().invoke(main, ["train", "--resume", str(run)])
                assert refused.exit_code == 2 and f"(pid {proc.pid})" in refused.stderr
            time.sleep(float(rng.uniform(0.0, 3.0)))
        proc.send_signal(signal.SIGKILL)
        out, err = proc.communicate(timeout=60)
        out = (first_line if cycle % 3 != 1 and cycle % 6 != 5 else "") + out
        assert proc.returncode == -signal.SIGKILL, (out, err)
        assert "Traceback" not in err, err
        if has_checkpoint and "resuming" in out:
            resumed += 1
            started_at = int(re.search(r"step (\d+)", out).group(1))
            assert started_at == last_step, out
        observed = _observed_step(run)
        metrics = run / "metrics.csv"
        if metrics.is_file():  # rows are written whole (line-buffered): no torn last row
            assert metrics.read_text().endswith("\n"), "a torn row in metrics.csv"
        if torn and any(".pt." in name for name in _temporaries(run)):
            torn_writes += 1
        if not (run / "resume.pt").is_file():
            assert observed < INTERVAL + NUM_ENVS, "progress past a checkpoint was not saved"
            continue
        step = _resume_step(run)
        assert step >= last_step, "a checkpoint went back in time"
        assert step >= observed - INTERVAL - NUM_ENVS, (step, observed)
        latest = _step_of(run / "latest.pt")
        assert step - INTERVAL <= latest <= step
        load_policy(run / "latest.pt")
        last_step = step
    return {"run": run, "last_step": last_step, "torn_writes": torn_writes, "resumed": resumed}


def _finish(run: Path, last_step: int, complete: bool) -> None:
    """Resume once more, check the live run's folder is locked, interrupt with SIGTERM (nothing
    lost), then (``complete``) run to the budget."""
    proc = _launch(["--resume", str(run), "--steps", "1000000"])
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and _resume_step(run) <= last_step:
        time.sleep(0.1)
    refused = CliRunner().invoke(main, ["train", "--resume", str(run)])  # the live run's folder
    assert refused.exit_code == 2 and f"(pid {proc.pid})" in refused.stderr, refused.output
    proc.send_signal(signal.SIGTERM)
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    assert "Traceback" not in err
    stopped = int(re.search(r"interrupted: \d+ episodes, (\d+) steps", out).group(1))
    assert _resume_step(run) == stopped > last_step
    assert _temporaries(run) == []
    if not complete:
        return
    target = stopped + INTERVAL
    result = subprocess.run(
        [sys.executable, "-m", "quaddqn.cli", "train", "--resume", str(run)]
        + ["--steps", str(target), "--quiet"],
        capture_output=True,
        text=True,
        env=CHILD_ENV,
        timeout=300,
    )
    assert result.returncode == 0, result.stderr
    assert "finished: " in result.stdout
    assert _resume_step(run) >= target
    assert len(list(csv.DictReader((run / "metrics.csv").open()))) == int(
        load_checkpoint(run / "resume.pt", required=("counters",))["counters"]["episodes"]
    )


def test_sigkill_twice_then_resume_and_stop_with_sigterm(tmp_path):
    cycles = _kill_cycles(tmp_path, kills=2, seed=0)
    assert cycles["last_step"] > 0
    _finish(cycles["run"], cycles["last_step"], complete=False)


@pytest.mark.slow
def test_sigkill_twenty_times_at_random_moments(tmp_path):
    cycles = _kill_cycles(tmp_path, kills=21, seed=1)
    assert cycles["torn_writes"] >= 1, "no kill landed inside a checkpoint write"
    assert cycles["resumed"] >= 10
    _finish(cycles["run"], cycles["last_step"], complete=True)


def test_stale_temporaries_of_a_killed_save_are_removed_on_resume(run_copy):
    stale = run_copy / ".resume.pt.abc123.tmp"
    stale.write_bytes(b"half a checkpoint")
    resume(run_copy, steps=200)
    assert not stale.exists()
    assert _resume_step(run_copy) == 96


def test_tempfile_module_is_the_one_the_writes_use():
    # The read-only cases above patch files.tempfile.mkstemp; make sure that is the real module
    # and the one every atomic write goes through (a refactor to another API would make those
    # tests vacuous).
    import inspect

    assert files.tempfile is tempfile
    assert "atomic_write" in inspect.getsource(checkpoint.save_checkpoint)


# ---------------------------------------------------------------- non-finite physics

#: One column of each part of the state (quaddqn.sim.dynamics: POS, VEL, QUAT, RATE, MOTOR).
STATE_COLUMNS = {"position": 0, "velocity": 4, "quaternion": 7, "body_rate": 11, "motor": 14}


@pytest.mark.parametrize("value", [np.nan, np.inf])
@pytest.mark.parametrize("column", list(STATE_COLUMNS.values()), ids=list(STATE_COLUMNS))
def test_a_non_finite_physics_state_ends_the_episode_and_stays_contained(column, value):
    from quaddqn.env import NavVectorEnv

    poisoned, clean = NavVectorEnv(3, TINY_ENV), NavVectorEnv(3, TINY_ENV)
    for env in (poisoned, clean):
        env.reset(seed=5)
        env.step(np.array([2, 2, 2]))
    poisoned.sim.state[1, column] = value
    actions = np.array([0, 4, 1])
    obs, reward, terminated, truncated, info = poisoned.step(actions)
    clean_obs, clean_reward, *_ = clean.step(actions)
    assert terminated[1] and info["end_reason"][1] == "non_finite"
    assert info["collision"][1] and not truncated[1]
    assert reward[1] == pytest.approx(-TINY_ENV.rewards.collision, abs=0.5)
    for key in ("path_length_m", "min_clearance_m", "roll_deg", "pitch_deg", "yaw_deg"):
        assert np.all(np.isfinite(info[key])), key
    assert np.all(np.isfinite(info["final_obs"]["goal"]))
    assert np.all(np.isfinite(poisoned.sim.state)) and np.all(np.isfinite(obs["goal"]))
    # The other drones fly on exactly as if nothing had happened.
    for i in (0, 2):
        assert reward[i] == clean_reward[i]
        np.testing.assert_array_equal(obs["depth"][i], clean_obs["depth"][i])


def test_training_through_non_finite_physics_keeps_the_losses_finite(tmp_path):
    trainer = Trainer(tiny(10_000), tmp_path / "run", seed=2)
    trainer.start()
    reasons = []
    for step in range(60):
        if step % 7 == 3:
            trainer.env.sim.state[step % NUM_ENVS, 4] = np.nan
        reasons += [row["end_reason"] for row in trainer.step()]  # raises on a non-finite loss
    assert reasons.count("non_finite") >= 5
    assert trainer.learner.updates > 0
    assert all(np.isfinite(v) for v in trainer.last_losses.values())
    trainer.save()


# ---------------------------------------------------------------- one trainer a run folder


def test_a_second_trainer_in_a_live_run_folder_is_refused(run_copy):
    first = resume(run_copy, steps=200)
    with pytest.raises(QuaddqnError, match=rf"another quaddqn process \(pid {os.getpid()}\)"):
        resume(run_copy, steps=200)
    (run_copy / ".resume.pt.live.tmp").write_bytes(b"the first trainer's write in flight")
    with pytest.raises(QuaddqnError, match="another quaddqn process"):
        resume(run_copy, steps=200)
    assert (run_copy / ".resume.pt.live.tmp").exists(), "a live run's temporary was removed"
    first.run(progress=False)  # releases the lock when it returns
    assert resume(run_copy, steps=300).global_step == 200
