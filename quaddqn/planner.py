"""A planner that sees the map: the bar of what the drone can fly at all.

:class:`PlannerPolicy` is a privileged baseline. It does not look at the depth image; it reads
the simulator's layout and each drone's pose, and every control step it searches the yaw-rate
commands of the next few seconds (an action set's full-speed ones) on a unicycle model of the
drone (constant forward speed, the commanded yaw rate): every sequence of ``segments``
actions, each held ``hold`` control steps, is flown on the layout's occupancy grid (obstacles
grown by the drone's radius and ``margin_m``), and the first action of the best sequence is
taken. Best is the one that stays clear longest, then the one that ends nearest the next
waypoint along the real path (the geodesic distance field of :mod:`quaddqn.geodesic`).

What it measures: a layout that this planner, which knows the whole map, cannot fly is a layout
that no policy of the depth camera should be expected to fly either (the feasibility check of
a generated layout asks only for a wide enough path, not one a drone that cannot stop or turn
on the spot can follow). It is a baseline (``quaddqn eval --policy planner``), not a policy of
the camera: the learned network has to earn its figures from depth and the goal vector alone.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from quaddqn import geodesic
from quaddqn.env import ACTION_SETS, NavConfig, euler_angles
from quaddqn.errors import QuaddqnError
from quaddqn.sim.scene import KIND_BOX, KIND_CYLINDER, Scene


class PlannerPolicy:
    """Receding-horizon search over yaw-rate sequences on the map (the module docstring)."""

    def __init__(
        self,
        config: NavConfig,
        segments: int = 5,
        hold: int = 3,
        margin_m: float = 0.25,
        context: str = "",
    ) -> None:
        actions = ACTION_SETS[config.action_set]
        if actions.unit != "deg/s":
            who = f"the planner ({context})" if context else "the planner"
            raise QuaddqnError(
                f"env: action_set: {who} flies yaw-rate actions, not {config.action_set!r}"
            )
        self.config = config
        self.choices = actions.full_speed  # the model flies at the constant forward speed
        rates = np.radians(np.array(actions.values_deg))[self.choices]
        self.sequences = np.array(list(itertools.product(range(len(rates)), repeat=segments)))
        per_step = np.repeat(rates[self.sequences], hold, axis=1)  # (S, T) yaw rate a step
        self.dt = config.control_period_s
        # Each step moves speed * dt along the heading after it: yaw + turned. Rotating by the
        # yaw afterwards leaves a rollout two multiply-adds: x = cos(yaw) C - sin(yaw) S, etc.
        turned = np.cumsum(per_step, axis=1) * self.dt
        step_m = config.forward_speed_m_s * self.dt
        self.along = np.cumsum(step_m * np.cos(turned), axis=1)  # (S, T) in the yaw's frame
        self.aside = np.cumsum(step_m * np.sin(turned), axis=1)
        # Straight first: among equal sequences argmin keeps the one nearest "no turn".
        self.order = np.argsort(np.abs(per_step).sum(axis=1), kind="stable")
        self.margin_m = margin_m
        self.sim = None
        # The layouts (held, compared by identity) and routes the maps were made for: a zone
        # may keep its scene from one episode to the next and change only the goal.
        self._scenes: list = []
        self._routes: list = []
        self._maps: list[_Map | None] = []

    def bind(self, sim) -> None:
        """Fly the drones of ``sim`` (a :class:`quaddqn.env.NavSimulator`); called once by the
        runner."""
        self.sim = sim
        self._scenes = [None] * sim.n
        self._routes = [None] * sim.n
        self._maps = [None] * sim.n

    def _map(self, i: int) -> _Map:
        """Drone ``i``'s map of its layout (made once a layout: a new episode sets a new scene)."""
        sim = self.sim
        scene = sim.batch.scene(i)
        count = int(sim.routes.count[i])
        route = sim.routes.waypoints[i, :count] if count else sim.routes.origin[i : i + 1]
        if self._scenes[i] is not scene or not np.array_equal(self._routes[i], route):
            self._maps[i] = _Map.of(
                scene, float(sim.altitude[i]), route, sim.params.radius_m, self.margin_m
            )
            self._scenes[i], self._routes[i] = scene, route.copy()
        return self._maps[i]

    def action(self, i: int) -> int:
        """The action of drone ``i`` alone (a trainer's demonstrations fly some drones only)."""
        sim = self.sim
        world = self._map(i)
        k = int(min(sim.routes.next[i], len(world.fields) - 1))
        yaw = float(euler_angles(sim.state[i : i + 1, 6:10])[2][0])
        return self._choose(world, k, sim.state[i, 0:2], yaw, float(sim.time_s[i]))

    def __call__(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        if self.sim is None:
            raise RuntimeError("PlannerPolicy.bind(sim) first")
        return np.array([self.action(i) for i in range(self.sim.n)], dtype=np.int64)

    def _choose(self, world: _Map, k: int, xy: np.ndarray, yaw: float, time_s: float) -> int:
        """The first action of the best rollout (the module docstring) from pose ``xy``, ``yaw``
        at ``time_s``, heading for waypoint ``k``."""
        grid = world.grid
        h, w = grid.blocked.shape
        best = _best_rollout(
            self.along, self.aside, self.order, float(xy[0]), float(xy[1]), math.cos(yaw),
            math.sin(yaw), grid.blocked, float(grid.origin[0]), float(grid.origin[1]),
            grid.resolution_m, world.fields[k], h, w, world.mover_table, float(time_s), self.dt,
            self.sim.params.radius_m + self.margin_m,
        )  # fmt: skip
        return int(self.choices[self.sequences[best, 0]])

    def scores_reference(self, world: _Map, k: int, xy, yaw: float, time_s: float) -> np.ndarray:
        """Every rollout's score ``(S,)`` in NumPy, all at once (the tests' reference for the
        kernel): steps it stays clear, then its geodesic distance to go where it stops."""
        c, s = math.cos(yaw), math.sin(yaw)
        x = xy[0] + c * self.along - s * self.aside  # (S, T) where each rollout is, step by step
        y = xy[1] + s * self.along + c * self.aside
        grid = world.grid
        h, w = grid.blocked.shape
        cols = np.floor((x - grid.origin[0]) / grid.resolution_m).astype(np.int64)
        rows = np.floor((y - grid.origin[1]) / grid.resolution_m).astype(np.int64)
        outside = (cols < 0) | (cols >= w) | (rows < 0) | (rows >= h)
        blocked = outside | grid.blocked[np.clip(rows, 0, h - 1), np.clip(cols, 0, w - 1)]
        horizon = blocked.shape[1]
        if len(world.movers):
            times = time_s + self.dt * np.arange(1, horizon + 1)
            blocked |= world.near_movers(x, y, times, self.sim.params.radius_m + self.margin_m)
        clear_for = np.where(blocked.any(axis=1), blocked.argmax(axis=1), horizon)
        last = np.maximum(clear_for - 1, 0)
        pick = np.arange(len(x))
        field, (fh, fw) = world.fields[k], grid.blocked.shape
        to_go = np.array(
            [
                geodesic.sample_reference(field, fh, fw, grid.origin, grid.resolution_m, point)
                for point in zip(x[pick, last], y[pick, last], strict=True)
            ]
        )
        return (horizon - clear_for) * _STEP_COST + to_go


#: A step of a rollout that runs clear outweighs any distance to go.
_STEP_COST = 1e6


@njit(cache=True)
def _best_rollout(
    along, aside, order, x0, y0, c, s, blocked, ox, oy, res, field, h, w, movers, t0, dt, reach
):
    """Index of the best rollout (:meth:`PlannerPolicy.scores_reference`, one rollout at a
    time, each stopped at its first blocked step); ties go to the earliest in ``order``."""
    n_seq, horizon = along.shape
    best, best_score = order[0], np.inf
    for j in range(n_seq):
        q = order[j]
        clear = horizon
        for t in range(horizon):
            x = x0 + c * along[q, t] - s * aside[q, t]
            y = y0 + s * along[q, t] + c * aside[q, t]
            col = int(math.floor((x - ox) / res))
            row = int(math.floor((y - oy) / res))
            if col < 0 or col >= w or row < 0 or row >= h or blocked[row, col]:
                clear = t
                break
            if _near_a_mover(movers, x, y, t0 + dt * (t + 1), reach):
                clear = t
                break
        last = max(clear - 1, 0)
        x = x0 + c * along[q, last] - s * aside[q, last]
        y = y0 + s * along[q, last] + c * aside[q, last]
        score = (horizon - clear) * _STEP_COST + geodesic.sample(field, h, w, ox, oy, res, x, y)
        if score < best_score:
            best, best_score = q, score
    return best


@njit(cache=True)
def _near_a_mover(movers, x, y, time_s, reach):
    """Whether ``(x, y)`` lies within ``reach`` of a mover of ``movers`` (:attr:`_Map.mover_table`)
    at ``time_s``."""
    for m in range(movers.shape[0]):
        kind, cx, cy, a, b, yaw, ax, ay, amp, period, phase = movers[m]
        shift = amp * math.sin(2.0 * math.pi * time_s / period + phase)
        dx = x - (cx + ax * shift)
        dy = y - (cy + ay * shift)
        if kind == KIND_CYLINDER:
            d = math.hypot(dx, dy) - a
        else:
            cs, sn = math.cos(yaw), math.sin(yaw)
            qx = abs(cs * dx + sn * dy) - a
            qy = abs(-sn * dx + cs * dy) - b
            d = math.hypot(max(qx, 0.0), max(qy, 0.0)) + min(max(qx, qy), 0.0)
        if d < reach:
            return True
    return False


@dataclass
class _Map:
    """What the planner knows of one layout: an occupancy grid of its obstacles that stand
    still, distance fields along the real path to each waypoint on it, and the movers."""

    grid: geodesic.Grid  # standing obstacles grown by the drone's radius and the margin
    fields: np.ndarray  # (waypoints, H, W) m to go, on the grid grown by the radius alone
    scene: Scene  # the layout, for its movers
    movers: np.ndarray  # (m, 8) the scene's mover rows
    mover_table: np.ndarray  # (m, 11) kind, x, y, radius or half sizes, yaw, axis, sway

    @classmethod
    def of(
        cls, scene: Scene, altitude_m: float, route: np.ndarray, radius_m: float, margin_m: float
    ) -> _Map:
        """The map of ``scene`` at ``altitude_m`` for ``route`` ``(k, 3)`` (its waypoints)."""
        moving_boxes = {int(m[1]) for m in scene.movers if int(m[0]) == KIND_BOX}
        moving_cyls = {int(m[1]) for m in scene.movers if int(m[0]) == KIND_CYLINDER}
        standing = Scene(
            scene.bounds,
            np.delete(scene.boxes, sorted(moving_boxes), axis=0),
            np.delete(scene.cylinders, sorted(moving_cyls), axis=0),
        )
        res = geodesic.FIELD_RESOLUTION_M
        grid = geodesic.occupancy(standing, altitude_m, res, radius_m + margin_m)
        free = geodesic.occupancy(standing, altitude_m, res, radius_m)
        fields = np.stack([geodesic.distance_field(free, p) for p in route])
        table = np.zeros((len(scene.movers), 11))
        for row, (kind, index, ax, ay, _az, amp, period, phase) in enumerate(scene.movers):
            if int(kind) == KIND_CYLINDER:
                cx, cy, radius = scene.cylinders[int(index), :3]
                shape = (cx, cy, radius, 0.0, 0.0)
            else:
                cx, cy, _cz, hx, hy, _hz, yaw = scene.boxes[int(index)]
                shape = (cx, cy, hx, hy, yaw)
            table[row] = (kind, *shape, ax, ay, amp, period, phase)
        return cls(grid, fields, scene, scene.movers, table)

    def near_movers(self, x: np.ndarray, y: np.ndarray, times: np.ndarray, reach_m: float):
        """``(S, T)``: whether point ``(x, y)[s, t]`` lies within ``reach_m`` of a mover at
        ``times[t]`` (horizontal distance; movers sway along horizontal axes)."""
        near = np.zeros(x.shape, dtype=bool)
        for kind, index, ax, ay, _az, amp, period, phase in self.movers:
            shift = amp * np.sin(2.0 * np.pi * times / period + phase)  # (T,)
            if int(kind) == KIND_CYLINDER:
                cx, cy, radius = self.scene.cylinders[int(index), :3]
                d = np.hypot(x - (cx + ax * shift), y - (cy + ay * shift)) - radius
            else:
                cx, cy, _cz, hx, hy, _hz, yaw = self.scene.boxes[int(index)]
                dx, dy = x - (cx + ax * shift), y - (cy + ay * shift)
                c, s = math.cos(yaw), math.sin(yaw)
                qx = np.abs(c * dx + s * dy) - hx
                qy = np.abs(-s * dx + c * dy) - hy
                outside = np.hypot(np.maximum(qx, 0.0), np.maximum(qy, 0.0))
                d = outside + np.minimum(np.maximum(qx, qy), 0.0)
            near |= d < reach_m
        return near
