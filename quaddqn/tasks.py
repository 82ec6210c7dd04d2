"""The navigation task: routes, the paper's reward terms, and the episode-end rules.

A drone's *route* runs from its start through the zone's checkpoints (in order) to the goal. The
reward terms follow the paper (section V.C and VII):

- ``progress``: metres of route-to-go covered this step (to-go = distance to the next waypoint
  plus the route's length beyond it), so a zone with turns rewards following the turns;
- ``line``: minus the distance (m) from the route polyline (the start--goal line where there are
  no checkpoints), every step;
- ``sharp_yaw``: minus ``(|command| / max command)^2``, the paper's penalty on sharp turns;
- ``collision``, ``goal``, ``checkpoint``: one-off penalty and bonuses;
- ``alive``: a reward for every step survived, used by avoid-only zones (no goal);
- ``step``: minus one every step (a time cost).

A *geodesic* route (the env's ``route_distance``) measures both along the shortest
collision-free path instead of the straight line: to-go is the path's length to the next
waypoint (a distance field on a grid, :mod:`quaddqn.geodesic`), and the distance from the route
is how far the drone has fallen back along that path (its to-go less the least to-go of the
episode so far), so a detour around a block earns progress instead of ending the episode.

Each term is multiplied by its weight in :class:`RewardWeights` and reported in ``info``.
Episode end: collision, goal reached, leaving the route by more than ``off_route_m``, or getting
``too_far_m`` further from the goal than at the start are *termination*; the step limit is
*truncation* (handled by the env).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from quaddqn.geodesic import FIELD_RESOLUTION_M, sample_reference

TERMS = ("progress", "line", "sharp_yaw", "collision", "goal", "checkpoint", "alive", "step")

END_NONE = ""
END_COLLISION = "collision"
END_GOAL = "goal"
END_OFF_ROUTE = "off_route"
END_TOO_FAR = "too_far"
END_TIME_LIMIT = "time_limit"


@dataclass(frozen=True)
class RewardWeights:
    """Weights of the reward terms (see the module docstring for each term's unit)."""

    progress: float = 1.0
    line: float = 0.02
    sharp_yaw: float = 0.1
    collision: float = 20.0
    goal: float = 20.0
    checkpoint: float = 5.0
    alive: float = 0.1
    step: float = 0.0

    def as_dict(self) -> dict[str, float]:
        """The weights as a plain dict."""
        return asdict(self)


class Routes:
    """Padded route arrays for N drones: waypoints, radii, progress state.

    ``waypoints`` ``(N, R, 3)`` (checkpoints then the goal), ``radii`` ``(N, R)``, ``count``
    ``(N,)``, ``next`` ``(N,)`` the index of the next waypoint, ``beyond`` ``(N, R)`` the route
    length (m) from waypoint ``k`` to the last one, ``origin`` ``(N, 3)`` the start,
    ``straight_m`` ``(N,)`` the straight start--goal distance.

    Routes measured along the real path (*geodesic*, ``geodesic`` ``(N,)`` True) read to-go
    from distance fields instead: ``fields`` ``(N, R, H, W)`` (m to waypoint ``k`` from every
    cell, :func:`quaddqn.geodesic.distance_field`), of ``field_shape`` ``(N, 2)`` cells at
    ``field_origin`` ``(N, 2)``, :data:`~quaddqn.geodesic.FIELD_RESOLUTION_M` apart; their
    off-route distance is how far the drone has fallen back along the path, to-go less
    ``best_to_go`` ``(N,)``, the least to-go of the episode so far.
    """

    def __init__(self, n: int, capacity: int, grid_shape: tuple[int, int] = (1, 1)) -> None:
        r = max(capacity, 1)
        self.waypoints = np.zeros((n, r, 3))
        self.radii = np.ones((n, r))
        self.count = np.zeros(n, dtype=np.int64)
        self.next = np.zeros(n, dtype=np.int64)
        self.beyond = np.zeros((n, r))
        self.origin = np.zeros((n, 3))
        self.start_to_go = np.zeros(n)
        self.straight_m = np.zeros(n)
        self.geodesic = np.zeros(n, dtype=bool)
        self.fields = np.zeros((n, r, *grid_shape))
        self.field_shape = np.ones((n, 2), dtype=np.int64)
        self.field_origin = np.zeros((n, 2))
        self.best_to_go = np.zeros(n)

    def set(
        self,
        i: int,
        start: np.ndarray,
        checkpoints: np.ndarray,
        goal: np.ndarray | None,
        goal_radius_m: float,
        fields: np.ndarray | None = None,
        field_origin: np.ndarray | None = None,
    ) -> None:
        """Route of drone ``i``: ``checkpoints`` ``(c, 4)`` then ``goal`` (none: avoid-only);
        with ``fields`` ``(c + 1, H, W)`` (one a waypoint) at ``field_origin``, geodesic."""
        self.geodesic[i] = fields is not None and goal is not None
        if goal is None:
            self.count[i] = 0
            self.next[i] = 0
            self.origin[i] = start
            self.start_to_go[i] = 0.0
            self.straight_m[i] = 0.0
            return
        points = np.vstack([checkpoints[:, :3], goal[None, :]])
        radii = np.append(checkpoints[:, 3], goal_radius_m)
        if len(points) > self.waypoints.shape[1]:
            raise ValueError(f"route of {len(points)} waypoints exceeds {self.waypoints.shape[1]}")
        k = len(points)
        self.waypoints[i, :k] = points
        self.radii[i, :k] = radii
        self.count[i] = k
        self.next[i] = 0
        if fields is not None:
            h, w = fields.shape[1:]
            if h > self.fields.shape[2] or w > self.fields.shape[3]:
                raise ValueError(f"fields of {h}x{w} cells exceed {self.fields.shape[2:]}")
            self.fields[i, :k, :h, :w] = fields
            self.field_shape[i] = (h, w)
            self.field_origin[i] = field_origin
            segments = np.array(
                [self._sample(i, j + 1, points[j]) for j in range(k - 1)], dtype=np.float64
            )
        else:
            segments = np.linalg.norm(np.diff(points, axis=0), axis=1)
        self.beyond[i, :k] = np.append(np.cumsum(segments[::-1])[::-1], 0.0)
        self.origin[i] = start
        self.start_to_go[i] = self.to_go(start[None, :], np.array([i]))[0]
        self.best_to_go[i] = self.start_to_go[i]
        self.straight_m[i] = float(np.linalg.norm(goal - start))

    def _sample(self, i: int, k: int, point: np.ndarray) -> float:
        """Drone ``i``'s field of waypoint ``k`` at ``point`` (bilinear)."""
        h, w = self.field_shape[i]
        return sample_reference(
            self.fields[i, k], int(h), int(w), self.field_origin[i], FIELD_RESOLUTION_M, point
        )

    def has_goal(self, idx: np.ndarray) -> np.ndarray:
        """Whether drones ``idx`` have a goal."""
        return self.count[idx] > 0

    # The env calls these every step for a handful of drones, where the cost is the number of
    # NumPy calls: norms are written out (np.linalg.norm's own arithmetic, without its checks).

    def _current(self, idx: np.ndarray) -> np.ndarray:
        """Index of the next waypoint of drones ``idx``, clamped into their routes."""
        return np.minimum(self.next[idx], np.maximum(self.count[idx] - 1, 0))

    def target(self, idx: np.ndarray) -> np.ndarray:
        """The next waypoint ``(n, 3)`` of drones ``idx`` (their start if avoid-only)."""
        point = self.waypoints[idx, self._current(idx)]
        return np.where(self.has_goal(idx)[:, None], point, self.origin[idx])

    def to_go(self, positions: np.ndarray, idx: np.ndarray) -> np.ndarray:
        """Route length (m) left from ``positions`` ``(n, 3)``: to the next waypoint and beyond."""
        k = self._current(idx)
        direct = _norm(self.waypoints[idx, k] - positions)
        geodesic = self.geodesic[idx]
        if geodesic.any():
            direct = direct.copy()
            for j in np.flatnonzero(geodesic).tolist():
                direct[j] = self._sample(int(idx[j]), int(k[j]), positions[j])
        return np.where(self.has_goal(idx), direct + self.beyond[idx, k], 0.0)

    def off_route(self, positions: np.ndarray, idx: np.ndarray) -> np.ndarray:
        """Horizontal distance (m) from ``positions`` to the route polyline (0 if avoid-only);
        for a geodesic route, how far (m) the drone has fallen back along its path."""
        straight = self._off_line(positions, idx)
        geodesic = self.geodesic[idx]
        if not geodesic.any():
            return straight
        back = np.maximum(self.to_go(positions, idx) - self.best_to_go[idx], 0.0)
        return np.where(geodesic, back, straight)

    def keep_best(self, to_go: np.ndarray, idx: np.ndarray) -> None:
        """Remember the least to-go ``to_go`` (n,) of the geodesic routes of drones ``idx``."""
        best = self.best_to_go[idx]
        self.best_to_go[idx] = np.where(self.geodesic[idx], np.minimum(best, to_go), best)

    def _off_line(self, positions: np.ndarray, idx: np.ndarray) -> np.ndarray:
        n, r = len(idx), self.waypoints.shape[1]
        b = self.waypoints[idx, :, :2]  # (n, r, 2) segment ends
        a = np.empty_like(b)  # segment starts: the origin, then each waypoint but the last
        a[:, 0] = self.origin[idx, :2]
        a[:, 1:] = b[:, :-1]
        p = positions[:, None, :2]
        ab = b - a
        denom = np.maximum(np.add.reduce(ab * ab, axis=-1), 1e-12)
        t = np.minimum(np.maximum(np.add.reduce((p - a) * ab, axis=-1) / denom, 0.0), 1.0)
        dist = _norm(a + t[..., None] * ab - p)
        count = self.count[idx]
        dist[np.arange(r) >= count[:, None]] = np.inf
        out = dist.min(axis=1) if n else np.zeros(0)
        return np.where(count > 0, out, 0.0)

    def advance(self, positions: np.ndarray, idx: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Mark waypoints reached by ``positions``; returns (checkpoints passed, goal reached).

        Checkpoints count only in order; a drone reaching the goal wins whatever it skipped.
        """
        passed = np.zeros(len(idx), dtype=np.int64)
        count = self.count[idx]
        has_goal = count > 0
        goal_k = np.maximum(count - 1, 0)
        goal_d = _norm(self.waypoints[idx, goal_k] - positions)
        reached_goal = has_goal & (goal_d <= self.radii[idx, goal_k])
        # At most a few checkpoints can be passed in one step; loop until none is.
        for _ in range(self.waypoints.shape[1]):
            k = self.next[idx]
            is_checkpoint = has_goal & (k < count - 1)
            if not is_checkpoint.any():
                break
            kk = np.minimum(k, self.waypoints.shape[1] - 1)
            d = _norm(self.waypoints[idx, kk] - positions)
            hit = is_checkpoint & (d <= self.radii[idx, kk])
            if not hit.any():
                break
            self.next[idx[hit]] += 1
            passed += hit
        return passed, reached_goal

    def checkpoints_reached(self, idx: np.ndarray) -> np.ndarray:
        """How many checkpoints drones ``idx`` have passed, in order."""
        return self._current(idx)


def _norm(v: np.ndarray) -> np.ndarray:
    """``np.linalg.norm(v, axis=-1)`` of real ``v``, bit for bit."""
    return np.sqrt(np.add.reduce(v * v, axis=-1))


def reward_terms(
    progress_m: np.ndarray,
    off_route_m: np.ndarray,
    sharpness: np.ndarray,
    collided: np.ndarray,
    reached_goal: np.ndarray,
    checkpoints: np.ndarray,
    has_goal: np.ndarray,
) -> dict[str, np.ndarray]:
    """Unweighted reward terms ``(n,)`` each; see the module docstring for signs and units."""
    alive = (~has_goal & ~collided).astype(np.float64)
    return {
        "progress": np.where(has_goal, progress_m, 0.0),
        "line": -off_route_m,
        "sharp_yaw": -(sharpness**2),
        "collision": -collided.astype(np.float64),
        "goal": reached_goal.astype(np.float64),
        "checkpoint": checkpoints.astype(np.float64),
        "alive": alive,
        "step": -np.ones_like(progress_m),
    }


def weigh(terms: dict[str, np.ndarray], weights: RewardWeights) -> np.ndarray:
    """The total reward ``(n,)``: the weighted sum of ``terms``."""
    w = weights.as_dict()
    return sum(w[name] * terms[name] for name in TERMS)


def end_reasons(
    collided: np.ndarray,
    reached_goal: np.ndarray,
    off_route_m: np.ndarray,
    to_go_m: np.ndarray,
    start_to_go_m: np.ndarray,
    has_goal: np.ndarray,
    off_route_limit_m: float,
    too_far_m: float,
) -> np.ndarray:
    """Why each episode terminates this step (:data:`END_NONE` if it goes on), as strings."""
    reasons = np.full(len(collided), END_NONE, dtype=object)
    too_far = has_goal & (to_go_m > start_to_go_m + too_far_m)
    off = has_goal & (off_route_m > off_route_limit_m)
    reasons[too_far] = END_TOO_FAR
    reasons[off] = END_OFF_ROUTE
    reasons[reached_goal] = END_GOAL
    reasons[collided] = END_COLLISION
    return reasons
