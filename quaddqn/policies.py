"""Policies that do not learn: the bar a learned policy must clear.

- ``random``: a uniformly random action every step;
- ``straight``: always the action closest to "no turn";
- ``reactive``: steer toward the deepest free gap in the depth image, biased toward the goal's
  bearing (a classic "follow the gap" controller);
- ``planner``: not a policy of the camera but one that sees the map (:mod:`quaddqn.planner`):
  what the drone can fly at all.

Every policy maps a batch of observations (the env's Dict, with a leading batch axis) to actions
``(N,)``; one with a ``bind(sim)`` method is handed the simulator first (the runner's job).
"""

from __future__ import annotations

import math

import numpy as np

from quaddqn.env import ACTION_SETS, NavConfig, decode_depth

POLICIES = ("random", "straight", "reactive", "planner")


class RandomPolicy:
    """Uniformly random actions from the caller's generator."""

    def __init__(self, config: NavConfig, rng: np.random.Generator) -> None:
        self.n_actions = len(ACTION_SETS[config.action_set].values_deg)
        self.rng = rng

    def __call__(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        return self.rng.integers(self.n_actions, size=len(obs["goal"]))


class StraightPolicy:
    """Always the command closest to zero: fly straight ahead."""

    def __init__(self, config: NavConfig) -> None:
        actions = ACTION_SETS[config.action_set]
        full = actions.full_speed
        self.action = int(full[np.argmin(np.abs(np.array(actions.values_deg)[full]))])

    def __call__(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        return np.full(len(obs["goal"]), self.action, dtype=np.int64)


class ReactivePolicy:
    """Follow the gap: head for the free direction of the depth image nearest the goal.

    Each column's depth is the nearest in a band around the horizon. A direction is as free as
    the nearest obstacle the drone's body would sweep flying that way (a column at depth ``d``
    blocks every direction within ``atan(half width / d)`` of it). Among directions free for at
    least ``safe_m`` it takes the one nearest the goal's bearing; when none is, the one that
    maximises free distance minus ``goal_bias`` (m/rad) times its angle from the goal. The
    command is the action nearest ``gain_per_s * angle``.
    """

    def __init__(
        self,
        config: NavConfig,
        safe_m: float = 8.0,
        goal_bias: float = 4.0,
        gain_per_s: float = 3.0,
        band: float = 0.15,
        drone_width_m: float = 1.5,
    ) -> None:
        self.config = config
        actions = ACTION_SETS[config.action_set]
        self.choices = actions.full_speed  # it never slows down
        self.values = np.radians(np.array(actions.values_deg))[self.choices]
        self.yaw_mode = actions.unit == "deg/s"
        self.safe_m, self.goal_bias, self.gain, self.band = safe_m, goal_bias, gain_per_s, band
        width = config.width
        focal = (width / 2) / math.tan(math.radians(config.hfov_deg) / 2)
        self.angles = np.arctan((width / 2 - 0.5 - np.arange(width)) / focal)  # left positive
        self.half_width_m = drone_width_m / 2

    def __call__(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        depth = decode_depth(obs["depth"][:, -1], self.config.encoding, self.config.max_range_m)
        depth = depth[:, :, : self.config.width]  # a wide rig's front camera comes first
        h = depth.shape[1]
        lo, hi = int(h * (0.5 - self.band)), int(math.ceil(h * (0.5 + self.band)))
        free = depth[:, lo:hi].min(axis=1)  # (N, W)
        reach = np.arctan(self.half_width_m / np.maximum(free, 1e-3))  # (N, W)
        sweeps = np.abs(self.angles[None, :, None] - self.angles[None, None, :]) <= reach[:, None]
        swept = np.where(sweeps, free[:, None, :], np.inf).min(axis=2)  # (N, W)
        goal = obs["goal"]
        has_goal = goal[:, 0] > 0
        bearing = np.where(has_goal, np.arctan2(goal[:, 2], goal[:, 1]), 0.0)
        off_goal = np.abs(self.angles[None, :] - bearing[:, None])
        free_enough = swept >= self.safe_m
        nearest = np.argmin(np.where(free_enough, off_goal, np.inf), axis=1)
        freest = np.argmax(swept - self.goal_bias * off_goal, axis=1)
        choice = np.where(free_enough.any(axis=1), nearest, freest)
        best = self.angles[choice]
        want = self.gain * best if self.yaw_mode else best
        nearest = np.argmin(np.abs(self.values[None, :] - want[:, None]), axis=1)
        return self.choices[nearest].astype(np.int64)


def make_policy(name: str, config: NavConfig, rng: np.random.Generator):
    """A baseline policy by name (:data:`POLICIES`)."""
    if name == "random":
        return RandomPolicy(config, rng)
    if name == "straight":
        return StraightPolicy(config)
    if name == "reactive":
        return ReactivePolicy(config)
    if name == "planner":
        from quaddqn.planner import PlannerPolicy

        return PlannerPolicy(config)
    raise ValueError(f"unknown policy {name!r}")
