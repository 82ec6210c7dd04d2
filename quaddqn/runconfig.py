"""A run's configuration: the ``[env]``, ``[dqn]`` and ``[run]`` tables of ``config.toml``, how
they are layered from the defaults, config files and flags (:meth:`TrainConfig.layer`), and
the compute choices a machine makes for them (:func:`resolve_compute`)."""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from quaddqn import config as configs
from quaddqn import files, machine
from quaddqn.dqn import DQNConfig
from quaddqn.env import NavConfig
from quaddqn.errors import QuaddqnError
from quaddqn.machine import Compute
from quaddqn.seeds import VALIDATION_SET_SIZE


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
    # > 0: a validation whose success (of the weakest zone) reaches stop_check (0: this) is
    # flown again at once on confirm_episodes fresh episodes (validate_episodes if 0); if
    # those reach this, the run ends there with that network as best.pt, and episodes /
    # steps are only a cap
    stop_success: float = 0.0
    stop_check: float = 0.0
    best_window: int = 50
    # > 0, with several zones: after each validation, this share of the training episodes
    # goes to the zones in proportion to their validation failure rate (the rest keeps the
    # zones' listed shares); 0: every zone keeps its listed share all run
    focus_failures: float = 0.0
    device: str = "cpu"
    threads: int = 0  # torch and Numba threads; 0: every core this process may use (the env
    # and the learner take turns, so each uses them all while the other waits)

    def __post_init__(self) -> None:
        n = VALIDATION_SET_SIZE
        configs.check(
            "run",
            self,
            [
                (self.num_envs >= 1, "num_envs", ">= 1"),
                (self.episodes >= 0, "episodes", ">= 0"),
                (self.steps >= 0, "steps", ">= 0"),
                (self.episodes > 0 or self.steps > 0, "episodes", "> 0, or steps > 0 (a budget)"),
                (self.checkpoint_interval >= 1, "checkpoint_interval", ">= 1"),
                (self.validate_every >= 0, "validate_every", ">= 0"),
                (self.best_window >= 0, "best_window", ">= 0"),
                (
                    self.validate_every == 0 or 1 <= self.validate_episodes < n,
                    "validate_episodes",
                    f"in [1, {n})",
                ),
                (self.confirm_top >= 0, "confirm_top", ">= 0"),
                (0 <= self.confirm_episodes < n, "confirm_episodes", f"in [0, {n})"),
                (
                    self.confirm_top == 0 or self.validate_every > 0,
                    "confirm_top",
                    "0 without validation (it confirms validated networks: validate_every > 0)",
                ),
                (0.0 <= self.stop_success <= 1.0, "stop_success", "in [0, 1] (0: off)"),
                (
                    self.stop_success == 0.0 or self.validate_every > 0,
                    "stop_success",
                    "0 without validation (it stops on a validated network: validate_every > 0)",
                ),
                (0.0 <= self.stop_check <= 1.0, "stop_check", "in [0, 1] (0: stop_success)"),
                (0.0 <= self.focus_failures <= 1.0, "focus_failures", "in [0, 1] (0: off)"),
                (
                    self.focus_failures == 0.0 or self.validate_every > 0,
                    "focus_failures",
                    "0 without validation (it follows the validations: validate_every > 0)",
                ),
                (self.threads >= 0, "threads", ">= 0 (0: every usable core)"),
            ],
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
        dqn = DQNConfig.from_dict(data.get("dqn", {}), source=source, path="dqn")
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


def load_config_file(path: Path) -> dict:
    """A ``--config`` TOML file as a dict (checked when combined with the defaults)."""
    return configs.read_toml(path)
