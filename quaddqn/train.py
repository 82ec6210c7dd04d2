"""``quaddqn train``: Double DQN on a batch of drones, logged, checkpointed, resumable.

The loop reads top to bottom like CleanRL's ``dqn.py``: act epsilon-greedily on N drones, store
the transitions (true final observations included), and every ``train_freq`` env steps take
``gradient_steps`` Double DQN updates; sync the target every ``target_update_interval`` env
steps. Every interval counts env steps summed over all drones and is driven by absolute counters,
so a resumed run continues its schedules exactly.

The trainer is the loop and its state; beside it, :mod:`quaddqn.runconfig` is the config it
runs, :mod:`quaddqn.runfiles` writes what it logs (and locks its folder), and
:class:`quaddqn.selection.Selector` validates and picks ``best.pt``. A run folder holds:

- ``config.toml`` — the resolved configuration (``--config`` takes the same file);
- ``metrics.csv`` — one row per finished episode (:data:`quaddqn.runfiles.METRIC_COLUMNS`);
- ``tb/`` — TensorBoard scalars (``charts/episodic_return``, ``charts/SPS``,
  ``losses/td_loss``, ``losses/q_values``, ...);
- ``validation.csv`` — one row per validation: every ``validate_every`` episodes (and at the
  end) the greedy network flies the same ``validate_episodes`` episodes, drawn from validation
  seeds that neither training nor ``quaddqn eval`` uses (:mod:`quaddqn.seeds`);
  with several zones, a column ``success_<zone>`` each (:mod:`quaddqn.selection`);
- ``latest.pt``, ``best.pt`` — policies (network + config) that ``quaddqn eval`` loads alone;
  ``best.pt`` is the network of the best validation (``validation_score``: the weakest
  zone's success rate first), or with ``confirm_top = K`` the best of the K best-validated
  networks over a second set of episodes too (``candidates/``, ``confirmation.csv``), or with
  ``validate_every = 0`` of the best rolling training success rate; with ``stop_success``,
  the first network whose validation and fresh confirmation episodes both reach it, which ends
  the run (``stop_checks.csv`` lists every check);
- ``resume.pt`` — everything else ``--resume`` needs: target network, optimizer, replay memory,
  the simulator's state, counters and random states.
"""

from __future__ import annotations

import logging
import math
import time
from collections import deque
from pathlib import Path

import numpy as np
import torch

from quaddqn import files, machine
from quaddqn.agent import POLICY_KIND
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
from quaddqn.dqn import DQNLearner
from quaddqn.env import ACTION_SETS, NavVectorEnv
from quaddqn.episodes import EpisodeStats
from quaddqn.errors import QuaddqnError
from quaddqn.memory import ReplayMemory, bytes_needed
from quaddqn.runconfig import (
    TrainConfig,
    resolve_compute,
    save_config,
)
from quaddqn.runfiles import (
    METRIC_COLUMNS,
    RunFiles,
    RunLock,
    StopRequest,
    csv_header,
    truncate_rows,
)
from quaddqn.schedules import crossings, linear_decay
from quaddqn.selection import STOP_CHECK_COLUMNS, Selector

logger = logging.getLogger(__name__)

RESUME_KIND = "quaddqn-resume"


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
            priority_alpha=cfg.dqn.priority_alpha,
            priority_beta=cfg.dqn.priority_beta,
        )
        if cfg.dqn.balance_zones and len(self.env.sim.zone_names) > 256:
            raise QuaddqnError(
                "config: dqn.balance_zones: the replay weighs at most 256 zone entries, this "
                f"run has {len(self.env.sim.zone_names)}"
            )
        self.rng = np.random.default_rng(seed)
        self.global_step = 0
        self.episodes = 0
        self.zone_names = list(self.env.sim.zone_names)

        def has_goal() -> bool:
            return bool(self.env.sim.routes.has_goal(np.arange(cfg.run.num_envs)).any())

        self.selector = Selector(
            self.run_dir, cfg.env.for_evaluation(), cfg.run, self.zone_names, has_goal
        )
        self.recent_success: deque[float] = deque(maxlen=cfg.run.best_window)
        self.recent_return: deque[float] = deque(maxlen=cfg.run.best_window)
        self.stats = EpisodeStats(cfg.run.num_envs, self.env.sim.actions.values_deg)
        self.wall_s = 0.0
        self.last_losses = {"td_loss": float("nan"), "q_values": float("nan")}
        self.obs: dict[str, np.ndarray] | None = None
        self._lock: RunLock | None = None
        #: Called with every validation's summary (a sweep's trial reports them to Ray Tune).
        self.on_validation = None
        # Demonstrations: which drones' episodes the planner flies, drawn per episode from a
        # generator of their own (a run without them draws nothing and trains as before).
        self.demo = np.zeros(cfg.run.num_envs, dtype=bool)
        self.demo_rng = np.random.default_rng([seed, 0xDE30])
        self.planner = None
        if cfg.dqn.demo_share > 0:
            from quaddqn.planner import PlannerPolicy

            self.planner = PlannerPolicy(cfg.env, context="dqn.demo_share")
            self.planner.bind(self.env.sim)
        self.demo_zone = self._demo_zones(cfg.dqn.demo_zones)

    # ------------------------------------------------------------ setup
    def _init_from(self, path: Path) -> None:
        payload = load_checkpoint(path, required=("model", "config"))
        try:
            self.learner.online.load_state_dict(self._fitted_head(path, payload))
        except (RuntimeError, KeyError, TypeError, AttributeError, ValueError) as exc:
            raise QuaddqnError(
                f"{path}: model: does not fit this network ({first_line(exc)})"
            ) from None
        if not _finite_weights(self.learner.online):
            raise QuaddqnError(f"{path}: model: holds non-finite weights")
        self.learner.sync_target(1.0)
        self.learner.reset_average()
        logger.info("initialised the network from %s", path)

    def _fitted_head(self, path: Path, payload: dict) -> dict:
        """The start network's weights, its output layer's rows handed on to this run's actions
        when it was trained on another action set of the same mode (each action starts from
        the Q-values of the same command: ``ActionSet.init_map``)."""
        model = payload["model"]
        env = payload["config"].get("env", {}) if isinstance(payload["config"], dict) else {}
        theirs, ours = env.get("action_set", self.config.env.action_set), self.config.env.action_set
        if theirs == ours:
            return model
        if (
            theirs not in ACTION_SETS
            or (rows := ACTION_SETS[ours].init_map(ACTION_SETS[theirs])) is None
        ):
            raise QuaddqnError(
                f"{path}: config: env.action_set {theirs!r} does not hand on to {ours!r}"
            )
        fitted = dict(model)
        for key in ("head.weight", "head.bias"):
            if key in fitted:
                fitted[key] = fitted[key][rows].clone()
        logger.info("handed the %s network's Q-values on to the %s actions", theirs, ours)
        return fitted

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
        columns = self.selector.columns
        files.write_text(self.run_dir / "validation.csv", files.csv_text(columns, []))
        self.obs, _ = self.env.reset(seed=self.seed * 1000)
        self.memory.start(self.obs["depth"], self.obs["goal"], group=self._groups(None))
        self._draw_demos(np.arange(self.config.run.num_envs))

    def _demo_zones(self, names: str) -> np.ndarray:
        """Which of the run's zones (``sim.zone_names``) may have demonstrations."""
        zones = self.env.sim.zone_names
        if not names.strip():
            return np.ones(len(zones), dtype=bool)
        wanted = [name.strip() for name in names.split(",")]
        for name in wanted:
            if name not in zones:
                raise QuaddqnError(
                    f"dqn: demo_zones: {name!r} is not a zone of this run "
                    f"(its zones: {', '.join(dict.fromkeys(zones))})"
                )
        return np.array([zone in wanted for zone in zones], dtype=bool)

    def _draw_demos(self, envs: np.ndarray) -> None:
        """Whether the planner flies the episodes drones ``envs`` start now: a share
        ``dqn.demo_share`` of those in ``dqn.demo_zones``."""
        if self.planner is not None:
            drawn = self.demo_rng.random(len(envs)) < self.config.dqn.demo_share
            self.demo[envs] = drawn & self.demo_zone[self.env.sim.zone_of[envs]]

    # ------------------------------------------------------------ the loop
    def epsilon(self) -> float:
        """Exploration rate now (a function of the absolute step counter)."""
        cfg = self.config.dqn
        total = self.config.run.steps or None
        return linear_decay(
            self.global_step, cfg.eps_start, cfg.eps_end, cfg.epsilon_decay_steps(total)
        )

    def done(self) -> bool:
        """Whether the budget is spent, or a network met ``stop_success`` (:class:`Selector`)."""
        run = self.config.run
        return (
            (run.episodes > 0 and self.episodes >= run.episodes)
            or (run.steps > 0 and self.global_step >= run.steps)
            or self.selector.stopped
        )

    def step(self) -> list[dict]:
        """One step of every drone, the updates it triggers; returns finished episodes' rows."""
        cfg, n = self.config.dqn, self.config.run.num_envs
        epsilon = self.epsilon()
        actions = self.learner.act(self.obs, epsilon, self.rng)
        for i in np.flatnonzero(self.demo):
            actions[i] = self.planner.action(int(i))
        next_obs, reward, terminated, truncated, info = self.env.step(actions)
        done = terminated | truncated
        # TRY NOT TO MODIFY: store the true final observation of episodes that ended, so that
        # truncated transitions bootstrap from where the drone really was.
        real_next = {k: v.copy() for k, v in next_obs.items()}
        if done.any():
            for key in real_next:
                real_next[key][done] = info["final_obs"][key][done]
        self.memory.add(
            actions,
            reward,
            terminated,
            truncated,
            real_next["depth"],
            real_next["goal"],
            demo=self.demo,
        )
        if done.any():
            envs = np.flatnonzero(done)
            self.memory.start(
                next_obs["depth"][envs], next_obs["goal"][envs], envs, self._groups(envs)
            )
        self.stats.add(info, actions)
        rows = [self._finish(int(i), info, epsilon) for i in np.flatnonzero(done)]
        if done.any():
            self._draw_demos(np.flatnonzero(done))
        self.obs = next_obs

        before = self.global_step
        self.global_step += n
        if self.global_step > cfg.learning_starts:
            if cfg.lr_end is not None:
                self.learner.set_learning_rate(cfg.learning_rate(self.global_step))
            for _ in range(crossings(before, self.global_step, cfg.train_freq)):
                for _ in range(cfg.gradient_steps):
                    batch = self.memory.sample(cfg.batch_size, self.rng, self.replay_shares())
                    losses = self.learner.update(batch)
                    if self.memory.prioritized:
                        self.memory.update_priorities(batch["index"], self.learner.td_errors)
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

    def _groups(self, envs: np.ndarray | None) -> np.ndarray | None:
        """The replay groups of the episodes ``envs`` (None: all) start: their zone entries,
        with ``dqn.balance_zones`` (else None, every slot in one group)."""
        if not self.config.dqn.balance_zones:
            return None
        zone_of = self.env.sim.zone_of
        return zone_of if envs is None else zone_of[envs]

    def replay_shares(self) -> np.ndarray | None:
        """With ``dqn.balance_zones``, the share of the replay's draws each zone entry gets: the
        chance of its episodes (None: draws in proportion to the stored steps)."""
        if not self.config.dqn.balance_zones:
            return None
        sim = self.env.sim
        if sim.zone_weights is not None:
            return sim.zone_weights
        return np.full(len(sim.zone_names), 1.0 / len(sim.zone_names))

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
            "demo": int(self.demo[i]),
            "wall_s": self.wall_s,
        }
        self.stats.clear(i)
        self.episodes += 1
        if not self.demo[i]:  # the network's own episodes rank it, not the planner's
            self.recent_success.append(float(row["success"]))
            self.recent_return.append(row["return"])
        return row

    def score(self) -> float | None:
        """The rolling score that picks ``best.pt``: success rate, or mean return without goals."""
        if len(self.recent_success) < self.recent_success.maxlen:
            return None
        if not self.selector.has_goal:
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
                **self.selector.counters(),
                "wall_s": self.wall_s,
            },
            "candidates": self.selector.candidates.state_dict(),
            "recent_success": list(self.recent_success),
            "recent_return": list(self.recent_return),
            "stats": self.stats.values.copy(),
            "rng": numpy_rng_state(self.rng),
            "torch_rng": torch_rng_state(),
            "last_losses": dict(self.last_losses),
            "demo": self.demo.copy(),
            "demo_rng": numpy_rng_state(self.demo_rng),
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
        truncate_rows(self.run_dir / "metrics.csv", METRIC_COLUMNS, self.episodes - 1)
        path = self.run_dir / "validation.csv"
        truncate_rows(path, csv_header(path) or self.selector.columns, self.episodes)
        if (self.run_dir / "stop_checks.csv").is_file():
            truncate_rows(self.run_dir / "stop_checks.csv", STOP_CHECK_COLUMNS, self.episodes)

    def _load(self, payload: dict) -> None:
        self.learner.load_state_dict(payload["learner"])
        self.memory.load_state_dict(payload["memory"])
        self.env.sim.load_state_dict(payload["sim"])
        self.obs = {k: np.asarray(v) for k, v in payload["obs"].items()}
        counters = payload["counters"]
        self.global_step = int(counters["global_step"])
        self.episodes = int(counters["episodes"])
        self.selector.load_counters(counters, payload.get("candidates", []))
        self.wall_s = float(counters["wall_s"])
        self.recent_success.extend(payload["recent_success"])
        self.recent_return.extend(payload["recent_return"])
        self.stats.values[:] = np.asarray(payload["stats"])
        set_numpy_rng_state(self.rng, payload["rng"])
        set_torch_rng_state(payload["torch_rng"])
        self.last_losses = dict(payload["last_losses"])
        if "demo" in payload:  # resume files written before demonstrations have none
            self.demo[:] = np.asarray(payload["demo"], dtype=bool)
            set_numpy_rng_state(self.demo_rng, payload["demo_rng"])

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
        total = self.config.run.episodes or None
        out = RunFiles(self.run_dir, self.global_step, self.episodes, total, progress)
        stop, interrupted = StopRequest(), False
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
                    out.episode(row)
                if rows:
                    out.episodes_done(len(rows))
                    every = self.config.run.validate_every
                    if every == 0:
                        self._check_finite()
                        self.selector.offer_rolling(self.score(), self.policy_payload)
                    elif crossings(episodes_before, self.episodes, every):
                        self.focus(self.validate(out))
                now = time.perf_counter()
                if now - sps_clock >= 5.0:
                    sps = (self.global_step - sps_steps) / (now - sps_clock)
                    success = np.mean(self.recent_success) if self.recent_success else 0.0
                    out.scalars(self.global_step, sps, self.epsilon(), self.last_losses, success)
                    sps_clock, sps_steps = now, self.global_step
                if crossings(before, self.global_step, self.config.run.checkpoint_interval):
                    self.save()
        except KeyboardInterrupt:
            interrupted = True
        except OSError as exc:  # the metrics file: the loop does no other I/O
            raise QuaddqnError(
                f"{exc.filename or out.metrics_path}: cannot write: {exc.strerror}; "
                f"the last checkpoint in {self.run_dir} is kept"
            ) from None
        finally:
            stop.restore()
            out.close_rows()
        try:
            validate, confirm = self.selector.pending(self.episodes)
            if self.done() and validate:
                self.validate(out)  # the last network is a candidate for best.pt too
            if self.done() and confirm:
                self.confirm()
        finally:
            out.close()
        self.save()
        recent = float(np.mean(self.recent_success)) if self.recent_success else None
        return {
            "episodes": self.episodes,
            "global_step": self.global_step,
            "wall_s": self.wall_s,
            "interrupted": interrupted,
            "recent_success_rate": recent,
        }

    def validate(self, out: RunFiles | None = None) -> dict:
        """Fly the greedy network over the validation episodes (:class:`Selector`)."""
        started = time.perf_counter()
        learner = self.learner

        def greedy(obs: dict[str, np.ndarray]) -> np.ndarray:
            return learner.policy_q_values(obs).argmax(axis=1).astype(np.int64)

        self._check_finite()
        summary = self.selector.validate(
            greedy, self.policy_payload(), self.episodes, self.global_step
        )
        if out is not None:
            out.validation(self.global_step, summary)
        elapsed = time.perf_counter() - started
        self.wall_s += elapsed  # validation is part of what a run costs
        logger.info(
            "validation at episode %d: success %.1f%%, collisions %.1f%%%s%s (%.1f s)",
            self.episodes,
            100 * summary["success_rate"],
            100 * summary["collision_rate"],
            ", best so far" if summary["best"] else "",
            ", confirmed: the run stops here" if summary["stopped"] else "",
            elapsed,
        )
        if self.on_validation is not None:
            self.on_validation(
                {**summary, "episodes": self.episodes, "global_step": self.global_step}
            )
        return summary

    def focus(self, summary: dict) -> None:
        """With ``[run] focus_failures``, draw the zones of the episodes to come by the failure
        rates of validation ``summary`` (:func:`failure_shares`). The validation at a run's end
        changes nothing: a run resumed with a longer budget trains as one that had it."""
        focus = self.config.run.focus_failures
        if focus == 0 or "by_zone" not in summary:
            return
        sim = self.env.sim
        sim.zone_weights = failure_shares(sim.zone_names, summary["by_zone"], focus)
        shares: dict[str, float] = {}
        for zone, p in zip(sim.zone_names, sim.zone_weights, strict=True):
            shares[zone] = shares.get(zone, 0.0) + float(p)
        logger.info(
            "training zones from now: %s",
            ", ".join(f"{z} {100 * p:.0f}%" for z, p in shares.items()),
        )

    def confirm(self) -> None:
        """Re-fly the kept candidates; ``best.pt`` becomes the best over both sets."""
        started = time.perf_counter()
        best = self.selector.confirm(self.episodes)
        elapsed = time.perf_counter() - started
        self.wall_s += elapsed
        if best is not None:
            logger.info(
                "confirmation of %d networks: best.pt is the one of episode %d, success %.1f%% "
                "over %d episodes (%.1f s)",
                len(self.selector.candidates.entries),
                best["episodes"],
                100 * best["pooled"]["success_rate"],
                best["pooled"]["episodes"],
                elapsed,
            )


def failure_shares(zones: list[str], by_zone: dict[str, dict], focus: float) -> np.ndarray:
    """The chance of each of ``zones`` (a run's zone list, repeats included) at a reset after
    a validation whose per-zone summaries are ``by_zone``: a share ``1 - focus`` as listed (each
    entry alike) and ``focus`` in proportion to the listed share times the zone's failure rate,
    ``(failures + 1) / (episodes + 2)`` (a zone that failed nothing of few episodes keeps a
    little). A zone the validation did not fly counts as failing every time."""
    listed = np.full(len(zones), 1.0 / len(zones))
    failing = np.ones(len(zones))
    for k, zone in enumerate(zones):
        if zone in by_zone:
            n = by_zone[zone]["episodes"]
            failing[k] = (n * (1.0 - by_zone[zone]["success_rate"]) + 1.0) / (n + 2.0)
    weighted = listed * failing
    return (1.0 - focus) * listed + focus * weighted / weighted.sum()


def set_threads(torch_threads: int, numba_threads: int | None = None) -> None:
    """Run torch on ``torch_threads`` threads, for good, and Numba's kernels on
    ``numba_threads`` (at most Numba's own limit). Numba's OpenMP threading layer, when it
    starts (at the first parallel kernel), resets OpenMP's thread count, torch's included, to
    the number of cores: without starting it first, a fresh process trained on 2 torch threads
    whatever it asked for, and its numbers differed in the last bits from a second run in the
    same process."""
    import numba
    from numba.np.ufunc import parallel

    parallel._launch_threads()
    torch.set_num_threads(torch_threads)
    if numba_threads is not None:
        numba.set_num_threads(min(numba_threads, numba.config.NUMBA_NUM_THREADS))


def _finite_weights(network: torch.nn.Module) -> bool:
    return all(bool(torch.isfinite(p).all()) for p in network.state_dict().values())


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
