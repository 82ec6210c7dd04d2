"""Gymnasium environments: a quadcopter flying an arena zone from its depth camera.

Description
    The drone flies at a constant forward speed and altitude under its stochastic cascaded PID
    flight controller; each action picks a yaw rate (Blocks, the paper's default) or a roll
    (Wobbles), and in ``yaw5_slow`` the speed too. One step lasts ``control_period_s`` (default
    0.2 s): the action becomes setpoints, the physics runs ``physics_hz * control_period_s``
    substeps with a collision check at each, and the camera renders one depth frame.
    :class:`NavVectorEnv` steps N drones in one jitted pass; :class:`QuadNavEnv` is its N = 1
    Gymnasium view.

Action space
    ``Discrete(n)``: index into the action set. ``yaw5`` (default): yaw rates
    (-40, -20, 0, 20, 40) deg/s; ``paper_yaw5``: the paper's (-10, -5, 0, 5, 10) deg/s; ``roll3``:
    rolls (-15, 0, 15) deg; ``yaw5_slow``: ``Discrete(10)``, yaw5's rates at the forward speed,
    then each at half of it (the drone can slow down). At 2 m/s, 40 deg/s turns on a 2.9 m
    radius and 15 deg of roll on a 1.5 m radius; the paper's 10 deg/s needs 11.5 m, too wide
    for its own arenas at this speed.

Observation space
    ``Dict``:

    ======== ============================== ============================================
    key      shape / dtype                  meaning
    ======== ============================== ============================================
    depth    (k, H, W) uint8 or float32     last k depth frames (k = ``frame_stack``)
    goal     (3,) float32                   log(1 + distance in m), cos and sin of the
                                            bearing of the next waypoint in the body
                                            frame; zeros in an avoid-only zone
    ======== ============================== ============================================

    Depth encodings: ``uint8`` (default, ``255 * d / max_range``), ``uint8_inverse``
    (``255 / max(d, 1)``, the paper's code), ``metres`` and ``inverse`` (float32 versions).

Rewards
    The paper's terms, weighted by :class:`~quaddqn.tasks.RewardWeights` and each reported in
    ``info`` as ``reward_<term>``: progress along the route, distance from the route, a penalty
    on sharp yaw (or roll) commands, collision, goal and checkpoint bonuses; avoid-only zones
    reward every step survived. ``route_distance`` says how the route is measured:
    ``straight`` (the paper's lines between waypoints), ``geodesic`` (along the shortest
    collision-free path, :mod:`quaddqn.tasks`), or ``auto`` (the default: geodesic in
    generated zones, straight in hand-made ones).

Starting state
    Hovering at the zone's start, heading its start yaw, obstacles, start and goal randomised
    within the arena file's ranges, from the generator seeded by ``reset(seed=...)``.

Episode end
    Termination: collision (any surface, at any substep), goal reached, more than
    ``off_route_m`` from the route, or ``too_far_m`` further from the goal than at the start.
    A physics state that turns non-finite ends the episode too, penalised as a collision, with
    end reason ``non_finite``; the drone is parked at its last finite position, so that the
    reward, observation and info stay finite.
    Truncation: the step limit, ``max_steps``, or ``curriculum_base + curriculum_slope *
    episode`` (capped at ``max_steps``) when ``curriculum_base > 0`` (the paper's authors used
    1000 + 20 episode).

Arguments
    Every field of :class:`NavConfig`, as keyword arguments of ``gymnasium.make``.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field, replace
from typing import Any

import gymnasium as gym
import numba
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv

from quaddqn import arena as arenas
from quaddqn import config as configs
from quaddqn import geodesic, stepping
from quaddqn.errors import QuaddqnError
from quaddqn.sim import control, dynamics, flight
from quaddqn.sim.collision import clearance
from quaddqn.sim.raycast import Camera, DepthRenderer
from quaddqn.sim.scene import Scene, SceneBatch
from quaddqn.stepping import INFO_FLOATS, R_NON_FINITE, REASONS
from quaddqn.tasks import TERMS, RewardWeights, Routes

#: End reason of an episode whose physics state turned non-finite (NaN or inf).
END_NON_FINITE = str(REASONS[R_NON_FINITE])


@dataclass(frozen=True)
class ActionSet:
    """Discrete commands: a flight-controller mode and its values (deg/s or deg), each flown at
    ``speeds[k]`` times the task's ``forward_speed_m_s`` (no ``speeds``: every one at full
    speed)."""

    mode: int
    values_deg: tuple[float, ...]
    unit: str
    speeds: tuple[float, ...] = ()

    def __post_init__(self) -> None:
        if self.speeds and len(self.speeds) != len(self.values_deg):
            raise ValueError("an action set needs one speed a command, or none")

    @property
    def speed_scales(self) -> np.ndarray:
        """Each action's share of the forward speed, ``(n,)`` float64."""
        return np.array(self.speeds or (1.0,) * len(self.values_deg), dtype=float)

    @property
    def full_speed(self) -> np.ndarray:
        """The indices of the actions flown at the full forward speed (the map-reading
        baselines fly these alone)."""
        return np.flatnonzero(self.speed_scales == 1.0)

    def labels(self) -> list[str]:
        """One label an action: ``+20 deg/s``, with ``at 0.5x speed`` where it slows the drone."""
        return [
            f"{v:+g} {self.unit}" + ("" if s == 1.0 else f" at {s:g}x speed")
            for v, s in zip(self.values_deg, self.speed_scales, strict=True)
        ]

    def init_map(self, other: ActionSet) -> list[int] | None:
        """For each of these actions, the action of ``other`` with the same mode and command
        (the full-speed one where ``other`` flies it at several speeds): how a network of
        ``other``'s actions hands its Q-values on to this set's. None if one has no match."""
        if other.mode != self.mode:
            return None
        first = {}
        for k in other.full_speed.tolist() + list(range(len(other.values_deg))):
            first.setdefault(other.values_deg[k], k)
        chosen = [first.get(v) for v in self.values_deg]
        return None if None in chosen else chosen


_YAW5 = (-40.0, -20.0, 0.0, 20.0, 40.0)
ACTION_SETS = {
    "yaw5": ActionSet(control.MODE_YAW_RATE, _YAW5, "deg/s"),
    "paper_yaw5": ActionSet(control.MODE_YAW_RATE, (-10.0, -5.0, 0.0, 5.0, 10.0), "deg/s"),
    "roll3": ActionSet(control.MODE_ROLL, (-15.0, 0.0, 15.0), "deg"),
    # yaw5's rates at the full forward speed, then each at half of it: a drone that can slow
    # down for a mover or a tight turn (at 1 m/s, 40 deg/s turns on a 1.4 m radius).
    "yaw5_slow": ActionSet(control.MODE_YAW_RATE, _YAW5 * 2, "deg/s", (1.0,) * 5 + (0.5,) * 5),
}
ENCODINGS = stepping.ENCODINGS
DRONES = {"generic": "GENERIC", "crazyflie": "CRAZYFLIE"}
ROUTE_DISTANCES = ("auto", "straight", "geodesic")


@dataclass(frozen=True)
class NavConfig:
    """Everything that defines the task; plain data (see the module docstring)."""

    arena: str = "wobbles"
    zone: str | None = None
    action_set: str = "yaw5"
    forward_speed_m_s: float = 2.0
    control_period_s: float = 0.2
    physics_hz: float = 500.0
    drone: str = "generic"
    controller_noise: bool = True
    width: int = 84
    height: int = 84
    hfov_deg: float = 90.0
    max_range_m: float = 20.0
    camera_rig: str = "front"
    encoding: str = "uint8"
    frame_stack: int = 1
    depth_noise_rel: float = 0.0
    depth_dropout: float = 0.0
    max_steps: int = 500
    curriculum_base: int = 0  # 0: no curriculum
    curriculum_slope: float = 0.0
    off_route_m: float = 8.0
    too_far_m: float = 10.0
    route_distance: str = "auto"  # straight | geodesic | auto (geodesic in generated zones)
    # Training augmentations, on top of each zone's randomize.mirror/reverse/midroute: half the
    # training episodes mirrored / flown backwards / started at a checkpoint. Validation,
    # confirmation, eval and replay fly the zones as their files say (for_evaluation).
    augment_mirror: bool = False
    augment_reverse: bool = False
    augment_midroute: bool = False
    rewards: RewardWeights = field(default_factory=RewardWeights)

    def __post_init__(self) -> None:
        checks = [
            (self.action_set in ACTION_SETS, "action_set", f"one of {', '.join(ACTION_SETS)}"),
            (self.encoding in ENCODINGS, "encoding", f"one of {', '.join(ENCODINGS)}"),
            (self.drone in DRONES, "drone", f"one of {', '.join(DRONES)}"),
            (self.camera_rig in ("front", "wide"), "camera_rig", "front or wide"),
            (self.forward_speed_m_s > 0, "forward_speed_m_s", "> 0"),
            (self.control_period_s > 0, "control_period_s", "> 0"),
            (self.physics_hz >= 240, "physics_hz", ">= 240"),
            (self.width >= 8 and self.height >= 8, "width", "and height >= 8"),
            (0 < self.hfov_deg < 180, "hfov_deg", "in (0, 180)"),
            (self.max_range_m > 0, "max_range_m", "> 0"),
            (self.frame_stack >= 1, "frame_stack", ">= 1"),
            (self.max_steps >= 1, "max_steps", ">= 1"),
            (self.curriculum_base >= 0, "curriculum_base", ">= 0 (0: off)"),
            (self.off_route_m > 0, "off_route_m", "> 0"),
            (self.too_far_m > 0, "too_far_m", "> 0"),
            (
                self.route_distance in ROUTE_DISTANCES,
                "route_distance",
                f"one of {', '.join(ROUTE_DISTANCES)}",
            ),
            (0 <= self.depth_dropout < 1, "depth_dropout", "in [0, 1)"),
            (self.depth_noise_rel >= 0, "depth_noise_rel", ">= 0"),
        ]
        configs.check("env", self, checks)

    def for_evaluation(self) -> NavConfig:
        """This task without the training augmentations: the zones as their files say."""
        return replace(self, augment_mirror=False, augment_reverse=False, augment_midroute=False)

    @property
    def substeps(self) -> int:
        """Physics substeps per control step."""
        return max(1, round(self.physics_hz * self.control_period_s))

    def step_limit(self, episode: int) -> int:
        """The truncation limit for the episode with absolute index ``episode``."""
        if self.curriculum_base <= 0:
            return self.max_steps
        return int(min(self.max_steps, self.curriculum_base + self.curriculum_slope * episode))

    def to_dict(self) -> dict:
        """The config as plain types."""
        return configs.to_dict(self)

    @classmethod
    def from_dict(cls, data: dict, source: str = "env config") -> NavConfig:
        """Build from a plain dict; unknown keys are an error naming the key."""
        return configs.from_dict(cls, data, source)


def euler_angles(quats: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Roll, pitch, yaw (rad, ZYX convention) of unit quaternions ``(n, 4)`` wxyz."""
    w, x, y, z = quats[:, 0], quats[:, 1], quats[:, 2], quats[:, 3]
    roll = np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = np.arcsin(np.clip(2 * (w * y - z * x), -1.0, 1.0))
    return roll, pitch, _yaw(quats)


def _yaw(quats: np.ndarray) -> np.ndarray:
    w, x, y, z = quats[:, 0], quats[:, 1], quats[:, 2], quats[:, 3]
    return np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


def encode_reference(depth_m: np.ndarray, encoding: str, max_range_m: float) -> np.ndarray:
    """Depth frames ``(..., H, W)`` float32 (m) encoded as ``encoding``: the NumPy reference
    of :func:`quaddqn.stepping.encode_frames`."""
    if encoding == "uint8":
        # In place: fresh temporaries of N frames cost more than the arithmetic.
        x = depth_m / max_range_m
        np.clip(x, 0.0, 1.0, out=x)
        x *= 255.0
        return np.rint(x, out=x).astype(np.uint8)
    if encoding == "uint8_inverse":
        return np.rint(255.0 / np.maximum(depth_m, 1.0)).astype(np.uint8)
    if encoding == "inverse":
        return (1.0 / np.maximum(depth_m, 1.0)).astype(np.float32)
    return depth_m.astype(np.float32)


def decode_depth(obs_depth: np.ndarray, encoding: str, max_range_m: float) -> np.ndarray:
    """Depth in metres from an encoded observation (inverse encodings saturate below 1 m)."""
    x = obs_depth.astype(np.float32)
    if encoding == "uint8":
        return x / 255.0 * max_range_m
    if encoding == "uint8_inverse":
        return np.minimum(255.0 / np.maximum(x, 1.0), max_range_m)
    if encoding == "inverse":
        return np.minimum(1.0 / np.maximum(x, 1e-6), max_range_m)
    return x


@contextmanager
def _threads_for(n_drones: int) -> Iterator[None]:
    """Run the kernels of a call over ``n_drones`` on the calling thread alone if there is one:
    a thread team has nothing to share then, and waking it (or, on a busy machine, waiting for a
    descheduled member at its barrier) costs more than the work."""
    threads = numba.get_num_threads()
    if n_drones > 1 or threads == 1:
        yield
        return
    numba.set_num_threads(1)
    try:
        yield
    finally:
        numba.set_num_threads(threads)


class NavSimulator:
    """N drones in N worlds: the batched engine behind both env classes.

    Arrays are indexed by drone; drone ``i`` flies in world ``i`` of :attr:`batch`. Every random
    draw for drone ``i`` comes from ``rngs[i]``, so one drone's rollout does not depend on how
    many others fly beside it.
    """

    def __init__(self, config: NavConfig, n: int) -> None:
        self.config = config
        self.n = n
        self.arena = arenas.load(config.arena)
        chosen = arenas.resolve_zones(self.arena, config.zone)
        self.zone_names = [label for label, _ in chosen]
        self.zone_labels = np.array(self.zone_names, dtype=object)
        self.zones = [
            arenas.augmented(
                zone, config.augment_mirror, config.augment_reverse, config.augment_midroute
            )
            for _, zone in chosen
        ]
        self.actions = ACTION_SETS[config.action_set]
        self.action_values = np.radians(np.array(self.actions.values_deg))
        self.action_speeds = config.forward_speed_m_s * self.actions.speed_scales
        self.max_command = float(np.max(np.abs(self.action_values)))
        mb = max(z.capacity()[0] for z in self.zones)
        mc = max(z.capacity()[1] for z in self.zones)
        self.batch = SceneBatch(n, mb, mc)
        self.camera = Camera(
            width=config.width,
            height=config.height,
            hfov_deg=config.hfov_deg,
            max_range_m=config.max_range_m,
            rig=config.camera_rig,
        )
        self.renderer = DepthRenderer(self.batch, self.camera)
        self.params = getattr(dynamics, DRONES[config.drone])
        self.controller = control.ControllerConfig()
        self.noise = control.NoiseConfig(enabled=config.controller_noise)
        self.flight = flight.Flight(
            n,
            self.actions.mode,
            self.params,
            self.controller,
            self.noise,
            config.substeps,
            1.0 / config.physics_hz,
        )
        self.weights = np.array([config.rewards.as_dict()[name] for name in TERMS])
        mode = config.route_distance
        self.geodesic_zone = [
            mode == "geodesic" or (mode == "auto" and z.generate is not None) for z in self.zones
        ]
        grids = [
            geodesic.grid_shape(z.scene.bounds, geodesic.FIELD_RESOLUTION_M)
            for z, geo in zip(self.zones, self.geodesic_zone, strict=True)
            if geo
        ]
        self.routes = Routes(
            n,
            max(len(z.checkpoints) for z in self.zones) + 1,
            tuple(np.max(grids, axis=0)) if grids else (1, 1),
        )
        self.world = np.arange(n, dtype=np.int64)
        self.state = np.zeros((n, dynamics.STATE_SIZE))
        self.ctrl = np.zeros((n, control.CTRL_STATE_SIZE))
        self.setpoints = np.zeros((n, 3))
        self.altitude = np.zeros(n)
        self.time_s = np.zeros(n)
        self.steps = np.zeros(n, dtype=np.int64)
        self.limit = np.full(n, config.max_steps, dtype=np.int64)
        self.path_m = np.zeros(n)
        self.min_clearance_m = np.full(n, np.inf)
        self.episode_return = np.zeros(n)
        self.zone_of = np.zeros(n, dtype=np.int64)
        self.has_movers = np.zeros(n, dtype=bool)
        self.frames = np.zeros(
            (n, config.frame_stack, *self.camera.image_shape),
            dtype=np.uint8 if config.encoding.startswith("uint8") else np.float32,
        )
        self.episodes_started = 0
        self.rngs = [np.random.default_rng(i) for i in range(n)]
        #: The chance of each of :attr:`zones` at a reset (None: each alike, one draw of
        #: ``integers``); the trainer sets it with ``[run] focus_failures``.
        self.zone_weights: np.ndarray | None = None
        # What a step leaves behind (stepping.StepBuffers), the goal vectors of the drones'
        # current states, and the depth frame buffer.
        self.last = stepping.StepBuffers(n)
        self.goal = np.zeros((n, 3), dtype=np.float32)
        self._depth = np.zeros((n, *self.camera.image_shape), dtype=np.float32)
        self._actions = np.zeros(n, dtype=np.int64)
        self._reset_buffers = stepping.StepBuffers(n)

    # ------------------------------------------------------------ reset
    def reset_drone(self, i: int) -> None:
        """Start a new episode for drone ``i`` from its own generator."""
        with _threads_for(1):
            self._reset_drone(i)

    def _reset_drone(self, i: int) -> None:
        rng = self.rngs[i]
        if len(self.zones) == 1:
            z = 0
        elif self.zone_weights is None:
            z = int(rng.integers(len(self.zones)))
        else:
            z = int(rng.choice(len(self.zones), p=self.zone_weights))
        episode = arenas.sample_episode(self.zones[z], rng)
        self.zone_of[i] = z
        self.batch.set_world(i, episode.scene)
        self.has_movers[i] = len(episode.scene.movers) > 0
        fields = origin = None
        if self.geodesic_zone[z] and episode.goal is not None:
            fields, origin = self._route_fields(episode)
        self.routes.set(
            i, episode.start, episode.checkpoints, episode.goal, episode.goal_radius_m,
            fields, origin,
        )  # fmt: skip
        yaw = np.array([episode.start_yaw_rad])
        self.state[i] = dynamics.hover_state(1, episode.start[None, :], yaw, self.params)[0]
        self.ctrl[i] = control.reset_controller(1, yaw, self.noise, rng)[0]
        self.altitude[i] = episode.start[2]
        self.time_s[i] = 0.0
        self.steps[i] = 0
        self.limit[i] = self.config.step_limit(self.episodes_started)
        self.episodes_started += 1
        self.path_m[i] = 0.0
        self.episode_return[i] = 0.0
        idx = np.array([i])
        self.min_clearance_m[i] = self._clearance(idx)[0]
        one = slice(i, i + 1)
        self._render(one, fill=True)
        self._goal_vectors(one)

    def _route_fields(self, episode: arenas.Episode) -> tuple[np.ndarray, np.ndarray]:
        """Geodesic distance fields ``(k, H, W)`` to each waypoint of ``episode``'s route, on
        the grid of the free space the drone's centre may take at its start altitude."""
        grid = geodesic.occupancy(
            episode.scene, float(episode.start[2]), geodesic.FIELD_RESOLUTION_M,
            self.params.radius_m,
        )  # fmt: skip
        waypoints = [*episode.checkpoints[:, :3], episode.goal]
        return np.stack([geodesic.distance_field(grid, p) for p in waypoints]), grid.origin

    # ------------------------------------------------------------ step
    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, dict]:
        """Advance every drone one control step; returns reward, terminated, truncated, info.

        Observations are left in :attr:`frames` (see :meth:`observation`); finished drones are
        *not* reset here.
        """
        reward, terminated, truncated = self.advance(actions)
        return reward.copy(), terminated.copy(), truncated.copy(), self.info()

    def advance(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`step` without building ``info`` (see :meth:`info` and :meth:`drone_info`):
        reward, terminated and truncated (N,) each, in buffers the next step overwrites."""
        with _threads_for(self.n):
            return self._advance(actions)

    def _advance(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        a = self._actions
        a[:] = np.asarray(actions).reshape(self.n)
        last = self.last
        ok = stepping.commands(
            a,
            self.action_values,
            self.action_speeds,
            self.altitude,
            self.state,
            self.setpoints,
            last.before,
        )
        if not ok:
            raise QuaddqnError(f"action must be in 0..{len(self.action_values) - 1}, got {a}")
        self.batch.advance_worlds(self.world, self.time_s)
        contact = self.flight(
            self.batch,
            self.world,
            self.state,
            self.ctrl,
            self.setpoints,
            self.rngs[0] if self.n == 1 else self.rngs,  # the same draws, without the batching
        )
        last.bad[:] = False
        if not np.isfinite(self.state).all():
            last.bad[:] = ~np.all(np.isfinite(self.state), axis=1)
            self._park(last.bad, last.before)
        stepping.bookkeep(
            self.state,
            contact.hit,
            self.max_command,
            self.setpoints,
            self.batch,
            self.world,
            self.params.radius_m,
            self.routes,
            self.weights,
            self.config.off_route_m,
            self.config.too_far_m,
            self.config.control_period_s,
            (
                self.time_s,
                self.steps,
                self.limit,
                self.path_m,
                self.min_clearance_m,
                self.episode_return,
            ),
            last,
        )
        last.floats[:, stepping.F_CONTACT_DEPTH] = contact.depth
        stepping.angles(last, self.routes.count > 0, self.goal)
        self._render(slice(None), fill=False)
        return last.reward, last.terminated, last.truncated

    def _park(self, bad: np.ndarray, before: np.ndarray) -> None:
        """Put drones ``bad`` (n,) bool, whose state is non-finite, at rest where they were
        before the step (at their start if that is not finite either), and make that their
        step's start ``before`` (n, 3), so they move 0 m and make no progress."""
        known = np.all(np.isfinite(before), axis=1)[:, None]
        before[:] = np.where(bad[:, None], np.where(known, before, self.routes.origin), before)
        yaw = np.nan_to_num(_yaw(self.state[bad, 6:10]), nan=0.0, posinf=0.0, neginf=0.0)
        self.state[bad] = dynamics.hover_state(int(bad.sum()), before[bad], yaw, self.params)

    def _clearance(self, idx: np.ndarray) -> np.ndarray:
        return clearance(self.batch, idx, self.state[idx, 0:3]) - self.params.radius_m

    def _render(self, rows: slice, fill: bool) -> None:
        """Render and encode the frames of drones ``rows`` into :attr:`frames`: the newest
        slot of each stack (older frames shift down), or every slot with ``fill``."""
        depth = self._depth[rows]
        self.renderer.render(
            self.world[rows], self.state[rows, 0:3], self.state[rows, 6:10], out=depth
        )
        stepping.encode_frames(
            depth, self.frames[rows], self.config.encoding, self.config.max_range_m, fill
        )

    def _goal_vectors(self, rows: slice) -> None:
        """Refresh the goal vectors of drones ``rows`` from their state (after a reset)."""
        scratch = self._reset_buffers
        stepping.angle_arguments(self.state, self.routes, scratch, rows)
        stepping.angles(scratch, self.routes.count > 0, self.goal, rows)

    def info(self) -> dict[str, Any]:
        """The batched ``info`` of the last step: every key's (N,) or (N, 3) array."""
        last, contact = self.last, self.flight.contact
        f = last.floats
        info: dict[str, Any] = {
            "is_success": last.reached.copy(),
            "collision": last.collided.copy(),
            "end_reason": REASONS[last.reason],
            "checkpoints_reached": last.checkpoints.copy(),
            "path_length_m": f[:, stepping.F_PATH].copy(),
            "straight_m": f[:, stepping.F_STRAIGHT].copy(),
            "min_clearance_m": f[:, stepping.F_CLEARANCE].copy(),
            "roll_deg": f[:, stepping.F_ROLL].copy(),
            "pitch_deg": f[:, stepping.F_PITCH].copy(),
            "yaw_deg": f[:, stepping.F_YAW].copy(),
            "episode_step": self.steps.copy(),
            "zone": self.zone_labels[self.zone_of],
            "contact_point": contact.point.copy(),
            "contact_normal": contact.normal.copy(),
            "contact_depth_m": f[:, stepping.F_CONTACT_DEPTH].copy(),
        }
        for j, name in enumerate(TERMS):
            info[f"reward_{name}"] = f[:, stepping.F_TERMS + j].copy()
        return info

    def drone_info(self, i: int) -> dict[str, Any]:
        """Drone ``i``'s entries of :meth:`info`, as Python scalars (and (3,) arrays)."""
        last, contact = self.last, self.flight.contact
        values = dict(zip(INFO_FLOATS, last.floats[i].tolist(), strict=True))
        info: dict[str, Any] = {
            "is_success": bool(last.reached[i]),
            "collision": bool(last.collided[i]),
            "end_reason": REASONS[last.reason[i]],
            "checkpoints_reached": int(last.checkpoints[i]),
            "path_length_m": values["path_length_m"],
            "straight_m": values["straight_m"],
            "min_clearance_m": values["min_clearance_m"],
            "roll_deg": values["roll_deg"],
            "pitch_deg": values["pitch_deg"],
            "yaw_deg": values["yaw_deg"],
            "episode_step": int(self.steps[i]),
            "zone": self.zone_names[self.zone_of[i]],
            "contact_point": contact.point[i].copy(),
            "contact_normal": contact.normal[i].copy(),
            "contact_depth_m": values["contact_depth_m"],
        }
        for name in TERMS:
            info[f"reward_{name}"] = values[f"reward_{name}"]
        return info

    # ------------------------------------------------------------ state
    _ARRAYS = (
        "state",
        "ctrl",
        "setpoints",
        "altitude",
        "time_s",
        "steps",
        "limit",
        "path_m",
        "min_clearance_m",
        "episode_return",
        "zone_of",
        "has_movers",
        "frames",
    )
    _ROUTE_ARRAYS = (
        "waypoints",
        "radii",
        "count",
        "next",
        "beyond",
        "origin",
        "start_to_go",
        "straight_m",
        "geodesic",
        "fields",
        "field_shape",
        "field_origin",
        "best_to_go",
    )

    def state_dict(self) -> dict[str, Any]:
        """Every drone's state, scene and generator, as arrays and plain types."""
        from quaddqn.checkpoint import numpy_rng_state

        scenes = [self.batch.scene(i) for i in range(self.n)]
        return {
            "arrays": {k: getattr(self, k).copy() for k in self._ARRAYS},
            "routes": {k: getattr(self.routes, k).copy() for k in self._ROUTE_ARRAYS},
            "scenes": [
                {"bounds": s.bounds, "boxes": s.boxes, "cylinders": s.cylinders, "movers": s.movers}
                for s in scenes
            ],
            "rngs": [numpy_rng_state(g) for g in self.rngs],
            "episodes_started": self.episodes_started,
            **({} if self.zone_weights is None else {"zone_weights": self.zone_weights.copy()}),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore what :meth:`state_dict` returned (same config and number of drones)."""
        from quaddqn.checkpoint import set_numpy_rng_state

        for key in self._ARRAYS:
            getattr(self, key)[...] = np.asarray(state["arrays"][key])
        for key in self._ROUTE_ARRAYS:
            if key in state["routes"]:  # states saved before geodesic routes have none
                getattr(self.routes, key)[...] = np.asarray(state["routes"][key])
        for i, scene in enumerate(state["scenes"]):
            arrays = {k: np.asarray(v, dtype=np.float64) for k, v in scene.items()}
            self.batch.set_world(i, Scene(**arrays))
            # Movers stand where the last step put them (advanced before it, at its start time).
            self.batch.advance(i, max(float(self.time_s[i]) - self.config.control_period_s, 0.0))
        for g, rng_state in zip(self.rngs, state["rngs"], strict=True):
            set_numpy_rng_state(g, rng_state)
        self.episodes_started = int(state["episodes_started"])
        weights = state.get("zone_weights")
        if weights is not None and len(weights) != len(self.zones):
            raise ValueError(f"zone_weights: {len(weights)} for {len(self.zones)} zones")
        self.zone_weights = None if weights is None else np.asarray(weights, dtype=np.float64)
        self._goal_vectors(slice(None))

    # ------------------------------------------------------------ observation
    def goal_vectors(self, idx: np.ndarray) -> np.ndarray:
        """(log(1 + distance m), cos bearing, sin bearing) of the next waypoint, body frame,
        from the state now (the NumPy reference of the vectors :meth:`observation` gives)."""
        state = self.state[idx]
        delta = self.routes.target(idx)[:, :2] - state[:, 0:2]
        distance = np.sqrt(np.add.reduce(delta * delta, axis=1))  # np.linalg.norm, less overhead
        bearing = np.arctan2(delta[:, 1], delta[:, 0]) - _yaw(state[:, 6:10])
        out = np.empty((len(idx), 3), dtype=np.float32)
        out[:, 0] = np.log1p(distance)
        out[:, 1] = np.cos(bearing)
        out[:, 2] = np.sin(bearing)
        out[~self.routes.has_goal(idx)] = 0.0
        return out

    def observation(self, idx: np.ndarray | None = None) -> dict[str, np.ndarray]:
        """The observation of drones ``idx`` (all by default)."""
        if idx is None:
            return {"depth": self.frames.copy(), "goal": self.goal.copy()}
        return {"depth": self.frames.take(idx, axis=0), "goal": self.goal.take(idx, axis=0)}

    def observation_space(self) -> spaces.Dict:
        """The single-drone observation space."""
        shape = (self.config.frame_stack, *self.camera.image_shape)
        if self.config.encoding.startswith("uint8"):
            depth = spaces.Box(0, 255, shape, dtype=np.uint8)
        else:
            high = self.config.max_range_m if self.config.encoding == "metres" else 1.0
            depth = spaces.Box(0.0, high, shape, dtype=np.float32)
        # log(1 + distance) stays under 10 for any arena smaller than 22 km.
        goal = spaces.Box(
            np.array([0.0, -1.0, -1.0], dtype=np.float32),
            np.array([10.0, 1.0, 1.0], dtype=np.float32),
            dtype=np.float32,
        )
        return spaces.Dict({"depth": depth, "goal": goal})


def _make_config(config: NavConfig | None, overrides: dict) -> NavConfig:
    base = config or NavConfig()
    if not overrides:
        return base
    data = base.to_dict()
    unknown = sorted(set(overrides) - set(data))
    if unknown:
        raise QuaddqnError(f"env config: {unknown[0]}: unknown key")
    data.update({k: configs.to_dict(v) for k, v in overrides.items()})
    return NavConfig.from_dict(data)


class QuadNavEnv(gym.Env):
    """One drone (the N = 1 view of :class:`NavVectorEnv`); see the module docstring."""

    metadata = {"render_modes": ["rgb_array", "depth_array"], "render_fps": 5}

    def __init__(
        self, config: NavConfig | None = None, render_mode: str | None = None, **overrides: Any
    ) -> None:
        self.config = _make_config(config, overrides)
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise QuaddqnError(
                f"render_mode: must be one of rgb_array, depth_array, got {render_mode!r}"
            )
        self.render_mode = render_mode
        self.sim = NavSimulator(self.config, 1)
        self.observation_space = self.sim.observation_space()
        self.action_space = spaces.Discrete(len(self.sim.action_values))
        self.metadata = {**self.metadata, "render_fps": 1.0 / self.config.control_period_s}
        self._trajectory: list[np.ndarray] = []
        self._view = None
        self._last_action = -1
        self._last_reward = 0.0

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self.sim.rngs[0] = self.np_random
        self.sim.reset_drone(0)
        self._trajectory = [self.sim.state[0, 0:3].copy()]
        self.close()
        self._last_action, self._last_reward = -1, 0.0
        info = {
            "zone": self.sim.zone_names[self.sim.zone_of[0]],
            "min_clearance_m": float(self.sim.min_clearance_m[0]),
        }
        return self._obs(), info

    def step(self, action):
        action = int(action)
        sim = self.sim
        reward, terminated, truncated = sim.advance((action,))
        self._trajectory.append(sim.state[0, 0:3].copy())
        self._last_action, self._last_reward = action, float(reward[0])
        info = sim.drone_info(0)
        return self._obs(), self._last_reward, bool(terminated[0]), bool(truncated[0]), info

    def _obs(self) -> dict[str, np.ndarray]:
        return {"depth": self.sim.frames[0].copy(), "goal": self.sim.goal[0].copy()}

    def render(self):
        if self.render_mode is None:
            return None
        sim = self.sim
        depth = sim.renderer.render(sim.world, sim.state[:, 0:3], sim.state[:, 6:10])[0]
        if self.render_mode == "depth_array":
            return depth
        from quaddqn.viz.views import EpisodeView

        if self._view is None:
            goal = sim.routes.waypoints[0, sim.routes.count[0] - 1] if sim.routes.count[0] else None
            checkpoints = np.hstack(
                [
                    sim.routes.waypoints[0, : max(sim.routes.count[0] - 1, 0)],
                    sim.routes.radii[0, : max(sim.routes.count[0] - 1, 0), None],
                ]
            )
            self._view = EpisodeView(
                sim.batch.scene(0), goal, checkpoints, self.config.max_range_m, depth.shape
            )
        _, _, yaw = euler_angles(sim.state[:1, 6:10])
        b = sim.batch
        now = Scene(b.bounds[0], b.boxes[0, : b.n_boxes[0]], b.cylinders[0, : b.n_cylinders[0]])
        caption = (
            f"step {int(sim.steps[0]):4d}  action {self._last_action}  "
            f"reward {self._last_reward:+.2f}  return {sim.episode_return[0]:+.1f}"
        )
        return self._view.frame(np.array(self._trajectory), float(yaw[0]), depth, now, caption)

    def close(self) -> None:
        if self._view is not None:
            self._view.close()
            self._view = None


class NavVectorEnv(VectorEnv):
    """N drones stepped in one jitted pass; autoreset in the same step.

    When a drone's episode ends, ``info["final_obs"]`` holds its true last observation (masked by
    ``info["_final_obs"]``), ``info["episode"]`` its return ``r`` and length ``l``, and the
    returned observation is already the first of its next episode. ``reset(seed=s)`` seeds drone
    ``i`` with ``s + i``: drone 0 then flies exactly like ``QuadNavEnv`` reset with seed ``s``.
    """

    metadata = {"autoreset_mode": AutoresetMode.SAME_STEP, "render_modes": []}

    def __init__(
        self,
        num_envs: int = 16,
        config: NavConfig | None = None,
        autoreset: bool = True,
        **overrides: Any,
    ) -> None:
        self.config = _make_config(config, overrides)
        self.num_envs = num_envs
        self.autoreset = autoreset
        mode = AutoresetMode.SAME_STEP if autoreset else AutoresetMode.DISABLED
        self.metadata = {**self.metadata, "autoreset_mode": mode}
        self.sim = NavSimulator(self.config, num_envs)
        self.single_observation_space = self.sim.observation_space()
        self.single_action_space = spaces.Discrete(len(self.sim.action_values))
        self.observation_space = gym.vector.utils.batch_space(
            self.single_observation_space, num_envs
        )
        self.action_space = gym.vector.utils.batch_space(self.single_action_space, num_envs)
        self.render_mode = None

    def reset(self, *, seed: int | list[int | None] | None = None, options: dict | None = None):
        """Reset every drone, or those in ``options["reset_mask"]`` (seeds per drone or base)."""
        mask = np.ones(self.num_envs, dtype=bool)
        if options and "reset_mask" in options:
            mask = np.asarray(options["reset_mask"], dtype=bool).reshape(self.num_envs)
        if seed is None:
            seeds: list[int | None] = [None] * self.num_envs
        elif isinstance(seed, int | np.integer):
            seeds = [int(seed) + i for i in range(self.num_envs)]
        else:
            seeds = list(seed)
            if len(seeds) != self.num_envs:
                raise QuaddqnError(f"reset: seed: need {self.num_envs} seeds, got {len(seeds)}")
        for i in np.flatnonzero(mask):
            if seeds[i] is not None:
                self.sim.rngs[i] = gym.utils.seeding.np_random(seeds[i])[0]
            self.sim.reset_drone(int(i))
        return self.sim.observation(), {
            "zone": np.array([self.sim.zone_names[z] for z in self.sim.zone_of], dtype=object)
        }

    def step(self, actions):
        reward, terminated, truncated, info = self.sim.step(np.asarray(actions))
        done = terminated | truncated
        if done.any():
            info["episode"] = {
                "r": np.where(done, self.sim.episode_return, 0.0),
                "l": np.where(done, self.sim.steps, 0),
            }
            info["_episode"] = done.copy()
            if self.autoreset:
                info["final_obs"] = self.sim.observation()
                info["_final_obs"] = done.copy()
                for i in np.flatnonzero(done):
                    self.sim.reset_drone(int(i))
        return self.sim.observation(), reward, terminated, truncated, info

    def set_episode_count(self, episodes: int) -> None:
        """Restore the absolute episode counter that drives the step-limit curriculum."""
        self.sim.episodes_started = int(episodes)


def with_changes(config: NavConfig, **changes: Any) -> NavConfig:
    """A copy of ``config`` with fields changed (validated again)."""
    return replace(config, **changes)


__all__ = ["ACTION_SETS", "NavConfig", "NavVectorEnv", "QuadNavEnv", "decode_depth"]
