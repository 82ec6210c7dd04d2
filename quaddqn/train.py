"""``quaddqn train``: Double DQN on a batch of drones, logged, checkpointed, resumable.

The loop reads top to bottom like CleanRL's ``dqn.py``: act epsilon-greedily on N drones, store
the transitions (true final observations included), and every ``train_freq`` env steps take
``gradient_steps`` Double DQN updates; sync the target every ``target_update_interval`` env
steps. Every interval counts env steps summed over all drones and is driven by absolute counters,
so a resumed run continues its schedules exactly.

A run folder holds:

- ``config.toml`` — the resolved configuration (``--config`` takes the same file);
- ``metrics.csv`` — one row per finished episode (:data:`METRIC_COLUMNS`);
- ``tb/`` — TensorBoard scalars (``charts/episodic_return``, ``charts/SPS``,
  ``losses/td_loss``, ``losses/q_values``, ...);
- ``validation.csv`` — one row per validation: every ``validate_every`` episodes (and at the
  end) the greedy network flies the same ``validate_episodes`` episodes, drawn from validation
  seeds that neither training nor ``quaddqn eval`` uses (:mod:`quaddqn.seeds`);
  with several zones, a column ``success_<zone>`` each (:mod:`quaddqn.selection`);
- ``latest.pt``, ``best.pt`` — policies (network + config) that ``quaddqn eval`` loads alone;
  ``best.pt`` is the network of the best validation (:func:`validation_score`: the weakest
  zone's success rate first), or with ``confirm_top = K`` the best of the K best-validated
  networks over a second set of episodes too (``candidates/``, ``confirmation.csv``), or with
  ``validate_every = 0`` of the best rolling training success rate;
- ``resume.pt`` — everything else ``--resume`` needs: target network, optimizer, replay memory,
  the simulator's state, counters and random states.
"""

from __future__ import annotations

import csv
import logging
import math
import os
import signal
import time
from collections import deque
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch

try:
    import fcntl
except ImportError:  # not POSIX: run folders go unlocked
    fcntl = None

from quaddqn import config as configs
from quaddqn import files, machine
from quaddqn.agent import POLICY_KIND, load_policy
from quaddqn.checkpoint import (
    first_line,
    load_checkpoint,
    numpy_rng_state,
    remove_stale_temporaries,
    save_checkpoint,
    set_numpy_rng_state,
    set_torch_rng_state,
    torch_rng_state,
)
from quaddqn.dqn import DQNConfig, DQNLearner
from quaddqn.env import NavConfig, NavVectorEnv
from quaddqn.episodes import COLUMNS as EPISODE_COLUMNS
from quaddqn.episodes import EpisodeStats
from quaddqn.errors import QuaddqnError
from quaddqn.evaluate import summarise
from quaddqn.machine import Compute
from quaddqn.memory import ReplayMemory, bytes_needed
from quaddqn.schedules import crossings, linear_epsilon
from quaddqn.seeds import VALIDATION_SET_SIZE, confirmation_seed, validation_seed
from quaddqn.selection import (
    Candidates,
    fly_validation,
    plain_numbers,
    validation_score,
    zone_columns,
    zone_success,
)

logger = logging.getLogger(__name__)

RESUME_KIND = "quaddqn-resume"
METRIC_COLUMNS = (
    "episode",
    "global_step",
    "zone",
    "return",
    "length",
    "success",
    "collision",
    "end_reason",
    "checkpoints",
    "path_length_m",
    "min_clearance_m",
    *EPISODE_COLUMNS,  # roll, pitch, yaw, sharp commands (quaddqn.episodes)
    "epsilon",
    "wall_s",
)
VALIDATION_COLUMNS = (
    "episode",
    "global_step",
    "success_rate",
    "collision_rate",
    "timeout_rate",
    "mean_return",
    "mean_length",
    "score",
    "best",
)


@dataclass(frozen=True)
class RunConfig:
    """The budget and bookkeeping of a run (the env and learner have their own configs)."""

    num_envs: int = 4  # drones collecting in parallel
    episodes: int = 1000  # stop after this many finished episodes (0: no episode limit) ...
    steps: int = 0  # ... or this many env steps summed over drones (0: none), whichever first
    checkpoint_interval: int = 20_000  # env steps between latest.pt/resume.pt writes
    validate_every: int = 50  # training episodes between validations (0: none; best.pt then
    # by the rolling training success rate of the last best_window episodes)
    validate_episodes: int = 50  # greedy episodes of a validation (the same seeds every time,
    # split evenly over the zones)
    confirm_top: int = 0  # at the end, re-fly the K best-validated networks on fresh
    # episodes; best.pt: the best over both sets (0: best.pt is the best validation)
    confirm_episodes: int = 0  # episodes each candidate flies then (0: validate_episodes)
    best_window: int = 50
    device: str = "cpu"
    threads: int = 0  # torch and Numba threads; 0: every core this process may use (the env
    # and the learner take turns, so each uses them all while the other waits)

    def __post_init__(self) -> None:
        if self.num_envs < 1:
            raise QuaddqnError(f"run config: num_envs: must be >= 1, got {self.num_envs}")
        if self.episodes <= 0 and self.steps <= 0:
            raise QuaddqnError("run config: episodes or steps: give at least one budget")
        for key in ("episodes", "steps"):
            if getattr(self, key) < 0:
                raise QuaddqnError(f"run config: {key}: must be >= 0, got {getattr(self, key)}")
        if self.checkpoint_interval < 1:
            raise QuaddqnError("run config: checkpoint_interval: must be >= 1")
        for key in ("validate_every", "best_window"):
            if getattr(self, key) < 0:
                raise QuaddqnError(f"run config: {key}: must be >= 0, got {getattr(self, key)}")
        if self.validate_every > 0 and not 1 <= self.validate_episodes < VALIDATION_SET_SIZE:
            raise QuaddqnError(
                f"run config: validate_episodes: must be in [1, {VALIDATION_SET_SIZE}), "
                f"got {self.validate_episodes}"
            )
        for key in ("confirm_top", "confirm_episodes"):
            if getattr(self, key) < 0:
                raise QuaddqnError(f"run config: {key}: must be >= 0, got {getattr(self, key)}")
        if self.confirm_episodes >= VALIDATION_SET_SIZE:
            raise QuaddqnError(
                f"run config: confirm_episodes: must be below {VALIDATION_SET_SIZE}, "
                f"got {self.confirm_episodes}"
            )
        if self.confirm_top > 0 and self.validate_every == 0:
            raise QuaddqnError(
                "run config: confirm_top: confirms validated networks; set validate_every > 0"
            )


@dataclass(frozen=True)
class TrainConfig:
    """Everything a run needs: ``[env]``, ``[dqn]`` and ``[run]`` tables of ``config.toml``."""

    env: NavConfig = field(default_factory=NavConfig)
    dqn: DQNConfig = field(default_factory=DQNConfig)
    run: RunConfig = field(default_factory=RunConfig)

    def to_dict(self) -> dict:
        """Plain types, ``None`` values left out (TOML has no null)."""
        return _drop_none(
            {"env": self.env.to_dict(), "dqn": self.dqn.to_dict(), "run": configs.to_dict(self.run)}
        )

    @classmethod
    def from_dict(cls, data: dict, source: str = "config") -> TrainConfig:
        """Build from ``{"env": ..., "dqn": ..., "run": ...}``; unknown keys are errors."""
        if not isinstance(data, dict):
            raise QuaddqnError(f"{source}: must be a table")
        # [machine] records what a run's machine resolved (quaddqn.machine); it is not a setting.
        unknown = sorted(set(data) - {"env", "dqn", "run", "machine"})
        if unknown:
            raise QuaddqnError(f"{source}: {unknown[0]}: unknown table (use env, dqn, run)")
        data = _frame_stack_in_env(data, source)
        env = configs.from_dict(NavConfig, data.get("env", {}), source, "env")
        dqn = DQNConfig.from_dict(data.get("dqn", {}), source=source)
        run = configs.from_dict(RunConfig, data.get("run", {}), source, "run")
        return cls(env=env, dqn=dqn, run=run)

    @classmethod
    def layer(
        cls,
        layers: list[tuple[str, dict]] = (),
        overrides: dict | None = None,
        pretrained: bool = False,
    ) -> dict:
        """The defaults with each ``(source, table)`` layer in order, then ``overrides`` (later
        keys win), as plain data. Each layer is checked over the defaults on its own, so that an
        error names the file with the bad key. ``pretrained`` (a run from another's network):
        epsilon starts at :data:`INIT_EPS_START` unless a layer sets ``dqn.eps_start``."""
        data = cls().to_dict()
        explored = False
        for source, table in layers:
            table = _frame_stack_in_env(table, source)
            cls.from_dict(configs.merge(cls().to_dict(), table), source=source)
            data = configs.merge(data, table)
            explored = explored or "eps_start" in table.get("dqn", {})
        if pretrained and not explored:
            data["dqn"]["eps_start"] = INIT_EPS_START
        return configs.merge(data, overrides or {})

    @classmethod
    def layered(cls, layers=(), overrides=None, pretrained=False, source="config") -> TrainConfig:
        """:meth:`layer`'s data as a config."""
        return cls.from_dict(cls.layer(layers, overrides, pretrained), source=source)


#: Epsilon a run from a pretrained network (``--init``, a curriculum's later phases) explores
#: from, unless a config sets it: restarting at 1 throws away what pretraining learned
#: (measured on zone D after A,B: 90% vs 6% success in episodes 200-300).
INIT_EPS_START = 0.3


def _frame_stack_in_env(data: Any, source: str) -> Any:
    """``data`` with a ``[dqn] frame_stack`` (configs written before the frame stack lived in
    ``[env]`` alone) moved to ``[env]``; given in both, they must agree."""
    if not isinstance(data, dict) or not isinstance(data.get("dqn"), dict):
        return data
    if "frame_stack" not in data["dqn"]:
        return data
    dqn = dict(data["dqn"])
    stack = dqn.pop("frame_stack")
    env = dict(data.get("env", {})) if isinstance(data.get("env", {}), dict) else data["env"]
    if isinstance(env, dict):
        if "frame_stack" in env and env["frame_stack"] != stack:
            raise QuaddqnError(
                f"{source}: dqn.frame_stack: {stack!r} disagrees with env.frame_stack "
                f"{env['frame_stack']!r} (the frame stack is set in [env] alone)"
            )
        env.setdefault("frame_stack", stack)
    return {**data, "env": env, "dqn": dqn}


def _drop_none(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: _drop_none(v) for k, v in value.items() if v is not None}
    return value


def save_config(config: TrainConfig, path: Path, compute: Compute | None = None) -> None:
    """Write the resolved configuration as TOML, with the machine's choices as ``[machine]``."""
    import tomli_w

    data = config.to_dict()
    if compute is not None:
        data["machine"] = compute.to_dict()
    files.write_text(path, tomli_w.dumps(data))


def resolve_compute(config: TrainConfig) -> tuple[TrainConfig, Compute]:
    """``config`` with the learner's ``auto`` settings decided for this machine, and the choice.

    A run resumed on another kind of machine keeps the precision and layout its config
    recorded (they set its numerics); only the thread counts follow the new machine."""
    compute = machine.resolve(
        config.dqn.precision, config.dqn.channels_last, config.run.threads, config.run.device
    )
    dqn = replace(config.dqn, precision=compute.precision, channels_last=compute.channels_last)
    return replace(config, dqn=dqn), compute


class Trainer:
    """One training run in ``run_dir`` (see the module docstring for what it writes)."""

    def __init__(
        self, config: TrainConfig, run_dir: Path, seed: int = 0, init_checkpoint: Path | None = None
    ) -> None:
        config, self.compute = resolve_compute(config)
        self.config = config
        self.run_dir = Path(run_dir)
        self.seed = seed
        cfg = config
        set_threads(self.compute.torch_threads, self.compute.numba_threads)
        if cfg.dqn.bf16 and machine.detect().native_bf16 is False and cfg.run.device == "cpu":
            logger.warning(
                "this run computes in bf16 (its config says so), which this CPU emulates in "
                "software: expect it several times slower than fp32"
            )
        self.env = NavVectorEnv(cfg.run.num_envs, cfg.env)
        n_actions = int(self.env.single_action_space.n)
        # The network's input is the observation's shape, as CleanRL reads it.
        frames, *image_hw = self.env.single_observation_space["depth"].shape
        image_hw = tuple(image_hw)
        if not cfg.env.encoding.startswith("uint8"):
            raise QuaddqnError(
                f"config: env.encoding: training stores uint8 frames; use uint8 or "
                f"uint8_inverse, got {cfg.env.encoding!r}"
            )
        self.learner = DQNLearner(
            n_actions, cfg.dqn, image_hw, goal_dim=3, device=cfg.run.device, in_frames=frames
        )
        if init_checkpoint is not None:
            self._init_from(init_checkpoint)
        need = bytes_needed(cfg.dqn.buffer_size, image_hw, 3)
        logger.info("replay memory: %d transitions, %.2f GB", cfg.dqn.buffer_size, need / 1e9)
        self.memory = ReplayMemory(
            cfg.dqn.buffer_size,
            cfg.run.num_envs,
            frames,
            image_hw,
            goal_dim=3,
            gamma=cfg.dqn.gamma,
            n_step=cfg.dqn.n_step,
        )
        self.rng = np.random.default_rng(seed)
        self.global_step = 0
        self.episodes = 0
        self.best_score = -math.inf
        self.validated_at = -1  # the episode count of the last validation
        self.confirmed_at = -1  # ... and of the last confirmation
        self.zone_names = list(self.env.sim.zone_names)
        self.candidates = Candidates(self.run_dir / "candidates", cfg.run.confirm_top)
        self.recent_success: deque[float] = deque(maxlen=cfg.run.best_window)
        self.recent_return: deque[float] = deque(maxlen=cfg.run.best_window)
        self.stats = EpisodeStats(cfg.run.num_envs, self.env.sim.actions.values_deg)
        self.wall_s = 0.0
        self.last_losses = {"td_loss": float("nan"), "q_values": float("nan")}
        self.obs: dict[str, np.ndarray] | None = None
        self._lock: RunLock | None = None

    # ------------------------------------------------------------ setup
    def _init_from(self, path: Path) -> None:
        payload = load_checkpoint(path, required=("model", "config"))
        try:
            self.learner.online.load_state_dict(payload["model"])
        except (RuntimeError, KeyError, TypeError, AttributeError, ValueError) as exc:
            raise QuaddqnError(
                f"{path}: model: does not fit this network ({first_line(exc)})"
            ) from None
        if not _finite_weights(self.learner.online):
            raise QuaddqnError(f"{path}: model: holds non-finite weights")
        self.learner.sync_target(1.0)
        self.learner.reset_average()
        logger.info("initialised the network from %s", path)

    def start(self) -> None:
        """Begin a fresh run: reset the drones and record their first observations."""
        try:
            self.run_dir.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise QuaddqnError(
                f"{self.run_dir}: cannot create the run folder: {exc.strerror}"
            ) from None
        self.lock()
        save_config(self.config, self.run_dir / "config.toml", self.compute)
        files.write_text(self.run_dir / "metrics.csv", files.csv_text(METRIC_COLUMNS, []))
        columns = self._validation_columns()
        files.write_text(self.run_dir / "validation.csv", files.csv_text(columns, []))
        self.obs, _ = self.env.reset(seed=self.seed * 1000)
        self.memory.start(self.obs["depth"], self.obs["goal"])

    # ------------------------------------------------------------ the loop
    def epsilon(self) -> float:
        """Exploration rate now (a function of the absolute step counter)."""
        cfg = self.config.dqn
        total = self.config.run.steps or None
        return linear_epsilon(
            self.global_step, cfg.eps_start, cfg.eps_end, cfg.epsilon_decay_steps(total)
        )

    def done(self) -> bool:
        """Whether the budget is spent."""
        run = self.config.run
        return (run.episodes > 0 and self.episodes >= run.episodes) or (
            run.steps > 0 and self.global_step >= run.steps
        )

    def step(self) -> list[dict]:
        """One step of every drone, the updates it triggers; returns finished episodes' rows."""
        cfg, n = self.config.dqn, self.config.run.num_envs
        epsilon = self.epsilon()
        actions = self.learner.act(self.obs, epsilon, self.rng)
        next_obs, reward, terminated, truncated, info = self.env.step(actions)
        done = terminated | truncated
        # TRY NOT TO MODIFY: store the true final observation of episodes that ended, so that
        # truncated transitions bootstrap from where the drone really was.
        real_next = {k: v.copy() for k, v in next_obs.items()}
        if done.any():
            for key in real_next:
                real_next[key][done] = info["final_obs"][key][done]
        self.memory.add(
            actions, reward, terminated, truncated, real_next["depth"], real_next["goal"]
        )
        if done.any():
            envs = np.flatnonzero(done)
            self.memory.start(next_obs["depth"][envs], next_obs["goal"][envs], envs)
        self.stats.add(info, actions)
        rows = [self._finish(int(i), info, epsilon) for i in np.flatnonzero(done)]
        self.obs = next_obs

        before = self.global_step
        self.global_step += n
        if self.global_step > cfg.learning_starts:
            for _ in range(crossings(before, self.global_step, cfg.train_freq)):
                for _ in range(cfg.gradient_steps):
                    losses = self.learner.update(self.memory.sample(cfg.batch_size, self.rng))
                    if not all(math.isfinite(v) for v in losses.values()):
                        raise QuaddqnError(
                            f"training stopped at step {self.global_step}: "
                            f"non-finite loss {losses}; the last checkpoint in "
                            f"{self.run_dir} is kept"
                        )
                    self.last_losses = losses
            for _ in range(crossings(before, self.global_step, cfg.target_update_interval)):
                self.learner.sync_target()
        return rows

    def _finish(self, i: int, info: dict, epsilon: float) -> dict:
        row = {
            "episode": self.episodes,
            "global_step": self.global_step + i + 1,
            "zone": str(info["zone"][i]),
            "return": float(info["episode"]["r"][i]),
            "length": int(info["episode"]["l"][i]),
            "success": int(info["is_success"][i]),
            "collision": int(info["collision"][i]),
            "end_reason": str(info["end_reason"][i]),
            "checkpoints": int(info["checkpoints_reached"][i]),
            "path_length_m": float(info["path_length_m"][i]),
            "min_clearance_m": float(info["min_clearance_m"][i]),
            **self.stats.row(i),
            "epsilon": epsilon,
            "wall_s": self.wall_s,
        }
        self.stats.clear(i)
        self.episodes += 1
        self.recent_success.append(float(row["success"]))
        self.recent_return.append(row["return"])
        return row

    def score(self) -> float | None:
        """The rolling score that picks ``best.pt``: success rate, or mean return without goals."""
        if len(self.recent_success) < self.recent_success.maxlen:
            return None
        if not self._has_goal():
            return float(np.mean(self.recent_return))
        return float(np.mean(self.recent_success)) + 1e-6 * float(np.mean(self.recent_return))

    # ------------------------------------------------------------ checkpoints
    def policy_payload(self) -> dict:
        """What ``quaddqn eval`` needs: the greedy policy's network and the config."""
        return {
            "kind": POLICY_KIND,
            "config": self.config.to_dict(),
            "model": self.learner.policy_state_dict(),
            "global_step": self.global_step,
            "episodes": self.episodes,
            "seed": self.seed,
        }

    def resume_payload(self) -> dict:
        """Everything else an exact resume needs."""
        return {
            "kind": RESUME_KIND,
            "config": self.config.to_dict(),
            "seed": self.seed,
            "learner": self.learner.state_dict(),
            "memory": self.memory.state_dict(),
            "sim": self.env.sim.state_dict(),
            "obs": self.obs,
            "counters": {
                "global_step": self.global_step,
                "episodes": self.episodes,
                "best_score": self.best_score,
                "validated_at": self.validated_at,
                "confirmed_at": self.confirmed_at,
                "wall_s": self.wall_s,
            },
            "candidates": self.candidates.state_dict(),
            "recent_success": list(self.recent_success),
            "recent_return": list(self.recent_return),
            "stats": self.stats.values.copy(),
            "rng": numpy_rng_state(self.rng),
            "torch_rng": torch_rng_state(),
            "last_losses": dict(self.last_losses),
        }

    def save(self) -> None:
        """Write ``resume.pt`` then ``latest.pt`` (each atomically).

        Raises :class:`QuaddqnError` naming the file if a write fails, and refuses to write a
        network with non-finite weights; either way the checkpoints on disk stay as they were.
        """
        self._check_finite()
        save_checkpoint(self.run_dir / "resume.pt", self.resume_payload())
        save_checkpoint(self.run_dir / "latest.pt", self.policy_payload())

    def _check_finite(self) -> None:
        if not _finite_weights(self.learner.online):
            raise QuaddqnError(
                f"training stopped at step {self.global_step}: the network's weights are "
                f"non-finite; the last checkpoint in {self.run_dir} is kept"
            )

    def load(self, payload: dict) -> None:
        """Restore a ``resume.pt`` payload into this (freshly built) trainer."""
        try:
            self._load(payload)
        except (RuntimeError, KeyError, TypeError, AttributeError, ValueError, IndexError) as exc:
            raise QuaddqnError(
                f"{self.run_dir / 'resume.pt'}: does not fit the run its config describes "
                f"({first_line(exc)})"
            ) from None
        if not _finite_weights(self.learner.online):
            raise QuaddqnError(f"{self.run_dir / 'resume.pt'}: learner: non-finite weights")
        # metrics.csv numbers episodes from 0; validation.csv by the episodes finished before it.
        _truncate_csv(self.run_dir / "metrics.csv", METRIC_COLUMNS, self.episodes - 1)
        path = self.run_dir / "validation.csv"
        columns = _csv_header(path) or self._validation_columns()
        _truncate_csv(path, columns, self.episodes)

    def _load(self, payload: dict) -> None:
        self.learner.load_state_dict(payload["learner"])
        self.memory.load_state_dict(payload["memory"])
        self.env.sim.load_state_dict(payload["sim"])
        self.obs = {k: np.asarray(v) for k, v in payload["obs"].items()}
        counters = payload["counters"]
        self.global_step = int(counters["global_step"])
        self.episodes = int(counters["episodes"])
        self.best_score = float(counters["best_score"])
        self.validated_at = int(counters.get("validated_at", -1))
        self.confirmed_at = int(counters.get("confirmed_at", -1))
        self.candidates.load_state_dict(payload.get("candidates", []))
        self.wall_s = float(counters["wall_s"])
        self.recent_success.extend(payload["recent_success"])
        self.recent_return.extend(payload["recent_return"])
        self.stats.values[:] = np.asarray(payload["stats"])
        set_numpy_rng_state(self.rng, payload["rng"])
        set_torch_rng_state(payload["torch_rng"])
        self.last_losses = dict(payload["last_losses"])

    # ------------------------------------------------------------ driver
    def lock(self) -> None:
        """Take the run folder's lock (once); see :class:`RunLock`."""
        if self._lock is None:
            self._lock = RunLock(self.run_dir)

    def run(self, progress: bool = True) -> dict:
        """Train until the budget is spent; Ctrl-C (or SIGTERM) saves and stops cleanly.

        The run folder stays locked against other trainers until this returns or raises.
        """
        self.lock()
        try:
            return self._run(progress)
        finally:
            self._lock.release()
            self._lock = None

    def _run(self, progress: bool) -> dict:
        from torch.utils.tensorboard import SummaryWriter
        from tqdm import tqdm

        writer = SummaryWriter(str(self.run_dir / "tb"), purge_step=self.global_step or None)
        metrics_path = self.run_dir / "metrics.csv"
        try:
            # Line-buffered: a failed write (a full disk) surfaces at the row that failed.
            metrics = open(metrics_path, "a", newline="", buffering=1)  # noqa: SIM115
        except OSError as exc:
            writer.close()
            raise QuaddqnError(f"{metrics_path}: cannot write: {exc.strerror}") from None
        table = files.csv_writer(metrics, METRIC_COLUMNS)
        total = self.config.run.episodes or None
        bar = tqdm(
            total=total, initial=self.episodes, disable=not progress, unit="ep", dynamic_ncols=True
        )
        stop = _StopRequest()
        interrupted = False
        sps_clock, sps_steps = time.perf_counter(), self.global_step
        try:
            while not self.done():
                if stop.requested:
                    interrupted = True
                    break
                started = time.perf_counter()
                before, episodes_before = self.global_step, self.episodes
                rows = self.step()
                self.wall_s += time.perf_counter() - started
                for row in rows:
                    table.writerow(row)
                    self._log_episode(writer, row)
                if rows:
                    metrics.flush()
                    bar.update(len(rows))
                    every = self.config.run.validate_every
                    if every == 0:
                        self._maybe_best()
                    elif crossings(episodes_before, self.episodes, every):
                        self.validate(writer)
                now = time.perf_counter()
                if now - sps_clock >= 5.0:
                    sps = (self.global_step - sps_steps) / (now - sps_clock)
                    writer.add_scalar("charts/SPS", sps, self.global_step)
                    writer.add_scalar("charts/epsilon", self.epsilon(), self.global_step)
                    writer.add_scalar(
                        "losses/td_loss", self.last_losses["td_loss"], self.global_step
                    )
                    writer.add_scalar(
                        "losses/q_values", self.last_losses["q_values"], self.global_step
                    )
                    success = np.mean(self.recent_success) if self.recent_success else 0.0
                    bar.set_postfix(
                        success=f"{success:.2f}",
                        eps=f"{self.epsilon():.2f}",
                        sps=f"{sps:.0f}",
                        step=self.global_step,
                    )
                    sps_clock, sps_steps = now, self.global_step
                if crossings(before, self.global_step, self.config.run.checkpoint_interval):
                    self.save()
        except KeyboardInterrupt:
            interrupted = True
        except OSError as exc:  # the metrics file: the loop does no other I/O
            raise QuaddqnError(
                f"{exc.filename or metrics_path}: cannot write: {exc.strerror}; "
                f"the last checkpoint in {self.run_dir} is kept"
            ) from None
        finally:
            stop.restore()
            bar.close()
            metrics.close()
        try:
            if (
                self.done()
                and self.config.run.validate_every > 0
                and self.validated_at != self.episodes
            ):
                self.validate(writer)  # the last network is a candidate for best.pt too
            if self.done() and self.candidates.keep > 0 and self.confirmed_at != self.episodes:
                self.confirm()
        finally:
            writer.flush()
            writer.close()
        self.save()
        summary = {
            "episodes": self.episodes,
            "global_step": self.global_step,
            "wall_s": self.wall_s,
            "interrupted": interrupted,
            "recent_success_rate": float(np.mean(self.recent_success))
            if self.recent_success
            else None,
        }
        return summary

    def _log_episode(self, writer, row: dict) -> None:
        step = row["global_step"]
        writer.add_scalar("charts/episodic_return", row["return"], step)
        writer.add_scalar("charts/episodic_length", row["length"], step)
        writer.add_scalar("charts/success", row["success"], step)
        writer.add_scalar("charts/roll_max_abs_deg", row["roll_max_abs_deg"], step)
        writer.add_scalar("charts/sharp_share", row["sharp_share"], step)

    def validate(self, writer=None) -> dict:
        """Fly the greedy network over the validation episodes; save ``best.pt`` if it scores
        best so far; append a row to ``validation.csv``. Touches no state training uses (its
        env, random streams and memory), so a run with validation trains exactly as one
        without."""
        started = time.perf_counter()
        run = self.config.run
        learner = self.learner

        def greedy(obs: dict[str, np.ndarray]) -> np.ndarray:
            return learner.policy_q_values(obs).argmax(axis=1).astype(np.int64)

        rows = fly_validation(
            self.config.env, self.zone_names, greedy, run.validate_episodes, validation_seed
        )
        summary = summarise(rows)
        score = validation_score(summary, self._has_goal())
        best = score >= self.best_score  # ties go to the later, longer-trained network
        self._check_finite()
        payload = {**self.policy_payload(), "score": score, "validation": plain_numbers(summary)}
        if best:
            self.best_score = score
            save_checkpoint(self.run_dir / "best.pt", payload)
        self.candidates.offer(self.episodes, score, payload, rows)
        self.validated_at = self.episodes
        row = {
            "episode": self.episodes,
            "global_step": self.global_step,
            **{k: summary[k] for k in VALIDATION_COLUMNS[2:7]},
            "score": score,
            "best": int(best),
            **zone_success(summary, self.zone_names),
        }
        path = self.run_dir / "validation.csv"
        columns = _csv_header(path) or VALIDATION_COLUMNS  # an older run's file: its own header
        files.append_csv_row(path, columns, row)
        if writer is not None:
            for key in ("success_rate", "collision_rate", "mean_return"):
                writer.add_scalar(f"validation/{key}", summary[key], self.global_step)
        elapsed = time.perf_counter() - started
        self.wall_s += elapsed  # validation is part of what a run costs
        logger.info(
            "validation at episode %d: success %.1f%%, collisions %.1f%%%s (%.1f s)",
            self.episodes,
            100 * summary["success_rate"],
            100 * summary["collision_rate"],
            ", best so far" if best else "",
            elapsed,
        )
        return summary

    def _validation_columns(self) -> tuple[str, ...]:
        return (*VALIDATION_COLUMNS, *zone_columns(self.zone_names))

    def _has_goal(self) -> bool:
        return bool(self.env.sim.routes.has_goal(np.arange(self.config.run.num_envs)).any())

    def confirm(self) -> None:
        """Re-fly the kept candidates on the confirmation episodes; ``best.pt`` becomes the one
        that scores best over its validation and confirmation episodes together, and
        ``confirmation.csv`` lists them all (see :mod:`quaddqn.selection`)."""
        started = time.perf_counter()
        episodes = self.config.run.confirm_episodes or self.config.run.validate_episodes

        def fly(path: Path) -> list[dict]:
            config, act = load_policy(path)
            return fly_validation(config, self.zone_names, act, episodes, confirmation_seed)

        best, table = self.candidates.confirm(fly, self._has_goal(), self.zone_names)
        if best is not None:
            files.write_text(self.run_dir / "confirmation.csv", table)
            save_checkpoint(self.run_dir / "best.pt", best)
        self.confirmed_at = self.episodes
        elapsed = time.perf_counter() - started
        self.wall_s += elapsed
        if best is not None:
            logger.info(
                "confirmation of %d networks: best.pt is the one of episode %d, success %.1f%% "
                "over %d episodes (%.1f s)",
                len(self.candidates.entries),
                best["episodes"],
                100 * best["pooled"]["success_rate"],
                best["pooled"]["episodes"],
                elapsed,
            )

    def _maybe_best(self) -> None:
        score = self.score()
        if score is not None and score > self.best_score:
            self.best_score = score
            self._check_finite()
            save_checkpoint(self.run_dir / "best.pt", {**self.policy_payload(), "score": score})


class RunLock:
    """An exclusive ``flock`` on ``RUN_DIR/.lock`` (which holds the owner's pid), so that a
    second trainer in a live run folder is refused instead of interleaving two runs'
    checkpoints. The kernel drops the lock when its process dies, SIGKILL included."""

    def __init__(self, run_dir: Path) -> None:
        self.fd: int | None = None
        if fcntl is None:
            return
        path = run_dir / ".lock"
        try:
            fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        except OSError as exc:
            raise QuaddqnError(
                f"{path}: cannot create the run folder's lock: {exc.strerror}"
            ) from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            owner = os.pread(fd, 32, 0).decode(errors="replace").strip() or "?"
            os.close(fd)
            raise QuaddqnError(
                f"{run_dir}: another quaddqn process (pid {owner}) is training in this run folder"
            ) from None
        except OSError as exc:  # a file system without locks: go on unlocked
            logger.warning("%s: cannot lock the run folder: %s", run_dir, exc.strerror)
            os.close(fd)
            return
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        self.fd = fd

    def release(self) -> None:
        """Drop the lock (closing the file drops the ``flock``)."""
        if self.fd is not None:
            os.close(self.fd)
            self.fd = None


class _StopRequest:
    """SIGINT/SIGTERM set a flag the loop checks between steps, so a signal that lands inside
    native code (a Numba or torch call) is never lost; a second SIGINT interrupts at once."""

    def __init__(self) -> None:
        self.requested = False
        self._previous = {
            sig: signal.signal(sig, self._handle) for sig in (signal.SIGINT, signal.SIGTERM)
        }

    def _handle(self, signum, frame) -> None:
        if self.requested and signum == signal.SIGINT:
            raise KeyboardInterrupt
        self.requested = True

    def restore(self) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)


def set_threads(torch_threads: int, numba_threads: int | None = None) -> None:
    """Run torch on ``torch_threads`` threads, for good, and Numba's kernels on
    ``numba_threads``. Numba's OpenMP threading layer, when it starts (at the first parallel
    kernel), resets OpenMP's thread count, torch's included, to the number of cores: without
    starting it first, a fresh process trained on 2 torch threads whatever it asked for, and its
    numbers differed in the last bits from a second run in the same process."""
    import numba
    from numba.np.ufunc import parallel

    parallel._launch_threads()
    torch.set_num_threads(torch_threads)
    if numba_threads is not None:
        numba.set_num_threads(numba_threads)


def _finite_weights(network: torch.nn.Module) -> bool:
    return all(bool(torch.isfinite(p).all()) for p in network.state_dict().values())


def _csv_header(path: Path) -> tuple[str, ...] | None:
    """The column names of a CSV file's first line (``None`` if it has none)."""
    try:
        with open(path, newline="") as handle:
            header = next(csv.reader(handle), None)
    except OSError:
        return None
    return tuple(header) if header else None


def _truncate_csv(path: Path, columns: tuple[str, ...], last_episode: int) -> None:
    """Keep the header and the rows whose first column is at most ``last_episode`` (rows written
    after the checkpoint are redone by the resumed run)."""
    if not path.is_file():
        files.write_text(path, files.csv_text(columns, []))
        return
    lines = list(files.csv_lines(path))  # one line ending, whatever an older run wrote
    kept = lines[:1] + [line for line in lines[1:] if _row_through(line, columns, last_episode)]
    files.write_text(path, "".join(kept))


def _row_through(line: str, columns: tuple[str, ...], last_episode: int) -> bool:
    """Whether ``line`` is a whole row (a kill mid-write can leave a part of one) whose first
    column is at most ``last_episode``."""
    cells = line.rstrip("\r\n").split(",")
    return len(cells) == len(columns) and cells[0].isdigit() and int(cells[0]) <= last_episode


def resume(run_dir: Path, episodes: int | None = None, steps: int | None = None) -> Trainer:
    """A trainer restored from ``run_dir/resume.pt`` with its own recorded config; ``episodes``
    or ``steps`` replace its budget (a longer run, same dynamics)."""
    run_dir = Path(run_dir)
    # Lock first: a live run's checkpoint is neither read half-way nor its temporaries removed.
    lock = RunLock(run_dir) if (run_dir / "resume.pt").is_file() else None
    try:
        payload = load_checkpoint(
            run_dir / "resume.pt",
            required=("kind", "config", "learner", "memory", "sim", "counters"),
        )
        if payload.get("kind") != RESUME_KIND:
            raise QuaddqnError(f"{run_dir / 'resume.pt'}: kind: not a resume checkpoint")
        data, seed = payload["config"], payload.get("seed")
        if not isinstance(data, dict) or not isinstance(data.get("run", {}), dict):
            raise QuaddqnError(f"{run_dir / 'resume.pt'}: config: must be a table of tables")
        if isinstance(seed, bool) or not isinstance(seed, int):
            raise QuaddqnError(f"{run_dir / 'resume.pt'}: seed: must be an integer, got {seed!r}")
        if episodes is not None or steps is not None:
            data = {
                **data,
                "run": {**data.get("run", {}), "episodes": episodes or 0, "steps": steps or 0},
            }
        config = TrainConfig.from_dict(data, source=str(run_dir / "resume.pt"))
        trainer = Trainer(config, run_dir, seed=seed)
        trainer._lock = lock
        trainer.load(payload)
    except BaseException:
        if lock is not None:
            lock.release()
        raise
    remove_stale_temporaries(run_dir)  # left by a run killed while it saved
    return trainer


def load_config_file(path: Path) -> dict:
    """A ``--config`` TOML file as a dict (checked when combined with the defaults)."""
    return configs.read_toml(path)
