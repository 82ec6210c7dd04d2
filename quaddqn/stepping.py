"""The env's per-step bookkeeping for N drones in jitted kernels, around the flight and the frame.

One control step of :class:`~quaddqn.env.NavSimulator` is: :func:`commands` (actions to
setpoints), the movers' placement and :class:`~quaddqn.sim.flight.Flight`, :func:`bookkeep` (path
length, clearance, checkpoints, the reward terms of :mod:`quaddqn.tasks`, termination and
truncation, and the exact arithmetic of the angles the observation and ``info`` report), the
depth frame and :func:`encode_frames`. Transcendental functions (arctan2, arcsin, log1p, cos,
sin) stay in NumPy, which may use other implementations than Numba's: the kernels compute their
arguments, :func:`angles` applies them.

Every kernel repeats, operation for operation, what the plain NumPy functions it replaces
compute (:func:`bookkeep_reference`, :func:`quaddqn.env.encode_reference`), so a rollout is
the same bit for bit; the tests hold them against each other.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from quaddqn.geodesic import FIELD_RESOLUTION_M, sample
from quaddqn.sim.collision import clearance, nearest_surface
from quaddqn.sim.scene import SceneBatch
from quaddqn.tasks import (
    END_COLLISION,
    END_GOAL,
    END_NONE,
    END_OFF_ROUTE,
    END_TIME_LIMIT,
    END_TOO_FAR,
    TERMS,
    Routes,
    end_reasons,
    reward_terms,
)

#: End reasons by code (:func:`bookkeep` writes codes); ``non_finite`` is the env's own.
REASONS = np.array(
    [END_NONE, END_COLLISION, END_GOAL, END_OFF_ROUTE, END_TOO_FAR, END_TIME_LIMIT, "non_finite"],
    dtype=object,
)
R_NONE, R_COLLISION, R_GOAL, R_OFF_ROUTE, R_TOO_FAR, R_TIME_LIMIT, R_NON_FINITE = range(7)

#: Columns of the float ``info`` values :func:`bookkeep` and :func:`angles` fill, then the
#: reward terms in :data:`~quaddqn.tasks.TERMS` order.
INFO_FLOATS = (
    "path_length_m",
    "straight_m",
    "min_clearance_m",
    "roll_deg",
    "pitch_deg",
    "yaw_deg",
    "contact_depth_m",
) + tuple(f"reward_{name}" for name in TERMS)
F_PATH, F_STRAIGHT, F_CLEARANCE, F_ROLL, F_PITCH, F_YAW, F_CONTACT_DEPTH, F_TERMS = range(8)

ENCODINGS = ("uint8", "uint8_inverse", "metres", "inverse")


class StepBuffers:
    """What one step of N drones leaves behind: ``reward`` (N,), ``reason`` (N,) int64 codes
    of :data:`REASONS`, ``reached``, ``collided``, ``terminated``, ``truncated``, ``bad``
    (non-finite state) (N,) bool, ``checkpoints`` (N,) int64, ``floats`` (N, len
    :data:`INFO_FLOATS`), ``before`` (N, 3) m (positions at the step's start), and the
    arguments of the angles: ``num``, ``den`` (N, 3) (roll, yaw, goal bearing for arctan2),
    ``pitch`` (N,) (for arcsin), ``distance_m`` (N,) to the next waypoint."""

    def __init__(self, n: int) -> None:
        self.reward = np.zeros(n)
        self.reason = np.zeros(n, dtype=np.int64)
        self.reached = np.zeros(n, dtype=bool)
        self.collided = np.zeros(n, dtype=bool)
        self.terminated = np.zeros(n, dtype=bool)
        self.truncated = np.zeros(n, dtype=bool)
        self.bad = np.zeros(n, dtype=bool)
        self.checkpoints = np.zeros(n, dtype=np.int64)
        self.floats = np.zeros((n, len(INFO_FLOATS)))
        self.before = np.zeros((n, 3))
        self.num = np.zeros((n, 3))
        self.den = np.ones((n, 3))
        self.pitch = np.zeros(n)
        self.distance_m = np.zeros(n)


# ------------------------------------------------------------------ actions


@njit(cache=True)
def _commands(actions, values, speeds_m_s, altitude_m, state, setpoints, before):
    for i in range(actions.shape[0]):
        if actions[i] < 0 or actions[i] >= values.shape[0]:
            return False
    for i in range(actions.shape[0]):
        setpoints[i, 0] = speeds_m_s[actions[i]]
        setpoints[i, 1] = values[actions[i]]
        setpoints[i, 2] = altitude_m[i]
        before[i, 0], before[i, 1], before[i, 2] = state[i, 0], state[i, 1], state[i, 2]
    return True


def commands(
    actions: np.ndarray,
    values: np.ndarray,
    speeds_m_s: np.ndarray,
    altitude_m: np.ndarray,
    state: np.ndarray,
    setpoints: np.ndarray,
    before: np.ndarray,
) -> bool:
    """Setpoints (N, 3) of actions (N,) int64: forward speed ``speeds_m_s[actions]`` (m/s),
    the command ``values[actions]`` (rad/s or rad) and ``altitude_m`` (N,); the positions of
    ``state`` into ``before`` (N, 3). False, with nothing written, if an action is out of
    range."""
    return bool(_commands(actions, values, speeds_m_s, altitude_m, state, setpoints, before))


# ------------------------------------------------------------------ bookkeeping


@njit(cache=True, inline="always")
def _norm3(x: float, y: float, z: float) -> float:
    # np.add.reduce's order over the last axis: (x^2 + y^2) + z^2.
    return math.sqrt(x * x + y * y + z * z)


@njit(cache=True)
def _to_go(waypoints, count, next_, beyond, px, py, pz):
    if count == 0:
        return 0.0
    k = min(next_, max(count - 1, 0))
    wp = waypoints[k]
    return _norm3(wp[0] - px, wp[1] - py, wp[2] - pz) + beyond[k]


@njit(cache=True, inline="always")
def _geodesic_to_go(fields, shape, field_origin, res, count, next_, beyond, px, py):
    if count == 0:
        return 0.0
    k = min(next_, max(count - 1, 0))
    along = sample(fields[k], shape[0], shape[1], field_origin[0], field_origin[1], res, px, py)
    return along + beyond[k]


@njit(cache=True)
def _off_route(waypoints, count, origin, px, py):
    if count == 0:
        return 0.0
    best = np.inf
    ax, ay = origin[0], origin[1]
    for k in range(count):
        bx, by = waypoints[k, 0], waypoints[k, 1]
        abx, aby = bx - ax, by - ay
        denom = max(abx * abx + aby * aby, 1e-12)
        t = min(max(((px - ax) * abx + (py - ay) * aby) / denom, 0.0), 1.0)
        ex, ey = ax + t * abx - px, ay + t * aby - py
        d = math.sqrt(ex * ex + ey * ey)
        if d < best:
            best = d
        ax, ay = bx, by
    return best


@njit(cache=True)
def _bookkeep(
    state, before, hit, bad, setpoints, max_command,
    bounds, boxes, n_boxes, cyls, n_cyls, world, radius,
    waypoints, radii, count, next_, beyond, origin, start_to_go, straight_m,
    geodesic, fields, field_shape, field_origin, field_res, best_to_go,
    weights, off_route_limit_m, too_far_m, period_s,
    time_s, steps, limit, path_m, min_clearance_m, episode_return,
    reward, reason, reached, collided, terminated, truncated, checkpoints, floats,
    num, den, pitch, distance_m,
):  # fmt: skip
    n = state.shape[0]
    for i in range(n):
        px, py, pz = state[i, 0], state[i, 1], state[i, 2]
        bx, by, bz = before[i, 0], before[i, 1], before[i, 2]
        w = world[i]
        c = count[i]
        has_goal = c > 0
        geo = geodesic[i]
        if geo:
            to_go_before = _geodesic_to_go(
                fields[i], field_shape[i], field_origin[i], field_res, c, next_[i], beyond[i],
                bx, by,
            )  # fmt: skip
        else:
            to_go_before = _to_go(waypoints[i], c, next_[i], beyond[i], bx, by, bz)
        time_s[i] += period_s
        steps[i] += 1
        path_m[i] += _norm3(px - bx, py - by, pz - bz)
        d = nearest_surface(bounds[w], boxes[w], n_boxes[w], cyls[w], n_cyls[w], px, py, pz)[0]
        d -= radius
        m = min_clearance_m[i]
        min_clearance_m[i] = m if (m <= d or math.isnan(m)) else d  # np.minimum
        col = hit[i] or bad[i]
        # Routes.advance: the goal, then checkpoints in order.
        goal_k = max(c - 1, 0)
        wp = waypoints[i, goal_k]
        goal = has_goal and _norm3(wp[0] - px, wp[1] - py, wp[2] - pz) <= radii[i, goal_k]
        passed = 0
        for _ in range(waypoints.shape[1]):
            k = next_[i]
            if not (has_goal and k < c - 1):
                break
            kk = min(k, waypoints.shape[1] - 1)
            wp = waypoints[i, kk]
            if not _norm3(wp[0] - px, wp[1] - py, wp[2] - pz) <= radii[i, kk]:
                break
            next_[i] += 1
            passed += 1
        goal = goal and not col
        if geo:
            to_go = _geodesic_to_go(
                fields[i], field_shape[i], field_origin[i], field_res, c, next_[i], beyond[i],
                px, py,
            )  # fmt: skip
            off = max(to_go - best_to_go[i], 0.0) if has_goal else 0.0
            best_to_go[i] = min(best_to_go[i], to_go)
        else:
            to_go = _to_go(waypoints[i], c, next_[i], beyond[i], px, py, pz)
            off = _off_route(waypoints[i], c, origin[i], px, py)
        # reward_terms, in TERMS order, and weigh's sum.
        s = abs(setpoints[i, 1]) / max_command
        t = floats[i, F_TERMS:]
        t[0] = to_go_before - to_go if has_goal else 0.0
        t[1] = -off
        t[2] = -(s * s)
        t[3] = -1.0 if col else -0.0  # -(bool as float), as NumPy negates it
        t[4] = 1.0 if goal else 0.0
        t[5] = float(passed)
        t[6] = 0.0 if has_goal or col else 1.0
        t[7] = -1.0
        r = 0.0
        for j in range(t.shape[0]):
            r += weights[j] * t[j]
        reward[i] = r
        episode_return[i] += r
        # end_reasons: later rules win.
        code = R_NONE
        if has_goal and to_go > start_to_go[i] + too_far_m:
            code = R_TOO_FAR
        if has_goal and off > off_route_limit_m:
            code = R_OFF_ROUTE
        if goal:
            code = R_GOAL
        if col:
            code = R_COLLISION
        if bad[i]:
            code = R_NON_FINITE
        terminated[i] = code != R_NONE
        truncated[i] = code == R_NONE and steps[i] >= limit[i]
        reason[i] = R_TIME_LIMIT if truncated[i] else code
        reached[i] = goal
        collided[i] = col
        k = min(next_[i], max(c - 1, 0))
        checkpoints[i] = k
        floats[i, F_PATH] = path_m[i]
        floats[i, F_STRAIGHT] = straight_m[i]
        floats[i, F_CLEARANCE] = min_clearance_m[i]
        _angle_arguments(state[i], waypoints[i, k] if has_goal else origin[i], i, num, den, pitch)
        dx, dy = num[i, 2], den[i, 2]
        distance_m[i] = math.sqrt(dx * dx + dy * dy)


@njit(cache=True)
def _angle_arguments(s, target, i, num, den, pitch):
    """euler_angles' and goal_vectors' arithmetic: arctan2 arguments of roll, yaw and the
    bearing of ``target``, and arcsin's of pitch (clipped)."""
    w, x, y, z = s[6], s[7], s[8], s[9]
    num[i, 0] = 2 * (w * x + y * z)
    den[i, 0] = 1 - 2 * (x * x + y * y)
    num[i, 1] = 2 * (w * z + x * y)
    den[i, 1] = 1 - 2 * (y * y + z * z)
    num[i, 2] = target[1] - s[1]
    den[i, 2] = target[0] - s[0]
    p = 2 * (w * y - z * x)
    pitch[i] = min(max(p, -1.0), 1.0) if not math.isnan(p) else p


@njit(cache=True)
def _angle_arguments_of(
    state, waypoints, count, next_, origin, start, stop, num, den, pitch, distance_m
):
    for i in range(start, stop):
        c = count[i]
        k = min(next_[i], max(c - 1, 0))
        _angle_arguments(state[i], waypoints[i, k] if c > 0 else origin[i], i, num, den, pitch)
        dx, dy = num[i, 2], den[i, 2]
        distance_m[i] = math.sqrt(dx * dx + dy * dy)


def bookkeep(
    state: np.ndarray,
    hit: np.ndarray,
    max_command: float,
    setpoints: np.ndarray,
    batch: SceneBatch,
    world: np.ndarray,
    radius_m: float,
    routes: Routes,
    weights: np.ndarray,
    off_route_m: float,
    too_far_m: float,
    period_s: float,
    counters: tuple[np.ndarray, ...],
    out: StepBuffers,
) -> None:
    """Everything a step decides after the flight, for N drones, in place.

    ``state`` (N, 17) after the flight (non-finite rows already parked, flagged in
    ``out.bad``), ``hit`` (N,) bool contacts of the flight, ``setpoints`` (N, 3) (column 1 the
    command, ``max_command`` its largest magnitude), ``world`` (N,) int64 into ``batch``,
    ``radius_m`` the drone's, ``weights`` (8,) in :data:`~quaddqn.tasks.TERMS` order,
    ``counters`` the env's ``(time_s, steps, limit, path_m, min_clearance_m,
    episode_return)`` (N,) each, advanced here; ``routes`` advance their checkpoints. Results
    go to ``out`` (see :class:`StepBuffers`); :func:`angles` finishes the angles.
    """
    r = routes
    _bookkeep(
        state, out.before, hit, out.bad, setpoints, float(max_command),
        batch.bounds, batch.boxes, batch.n_boxes, batch.cylinders, batch.n_cylinders, world,
        float(radius_m),
        r.waypoints, r.radii, r.count, r.next, r.beyond, r.origin, r.start_to_go, r.straight_m,
        r.geodesic, r.fields, r.field_shape, r.field_origin, FIELD_RESOLUTION_M, r.best_to_go,
        weights, float(off_route_m), float(too_far_m), float(period_s), *counters,
        out.reward, out.reason, out.reached, out.collided, out.terminated, out.truncated,
        out.checkpoints, out.floats, out.num, out.den, out.pitch, out.distance_m,
    )  # fmt: skip


def angle_arguments(
    state: np.ndarray, routes: Routes, out: StepBuffers, rows: slice = slice(None)
) -> None:
    """The angle arguments :func:`bookkeep` leaves in ``out``, for drones ``rows`` of
    ``state`` (N, 17) and the next waypoints of ``routes``, stepping nothing (after a reset)."""
    start, stop, _ = rows.indices(len(state))
    r = routes
    _angle_arguments_of(
        state, r.waypoints, r.count, r.next, r.origin, start, stop,
        out.num, out.den, out.pitch, out.distance_m,
    )  # fmt: skip


def angles(
    out: StepBuffers, has_goal: np.ndarray, goal: np.ndarray, rows: slice = slice(None)
) -> None:
    """Finish what :func:`bookkeep` or :func:`angle_arguments` began for drones ``rows``:
    roll, pitch and yaw (deg) into ``out.floats``, and the observation's goal vectors into
    ``goal`` (N, 3) float32 (log(1 + distance m), cos and sin of the bearing in the body frame;
    zeros where ``has_goal`` (N,) is False)."""
    a = np.arctan2(out.num[rows], out.den[rows])  # (n, 3): roll, yaw, world bearing
    f = out.floats[rows]
    f[:, F_ROLL] = np.degrees(a[:, 0])
    f[:, F_PITCH] = np.degrees(np.arcsin(out.pitch[rows]))
    f[:, F_YAW] = np.degrees(a[:, 1])
    bearing = a[:, 2] - a[:, 1]
    g = goal[rows]
    g[:, 0] = np.log1p(out.distance_m[rows])
    g[:, 1] = np.cos(bearing)
    g[:, 2] = np.sin(bearing)
    g[~has_goal[rows]] = 0.0


def bookkeep_reference(
    positions: np.ndarray,
    before: np.ndarray,
    collided: np.ndarray,
    sharpness: np.ndarray,
    clearance_m: np.ndarray,
    routes: Routes,
    weights: np.ndarray,
    off_route_m: float,
    too_far_m: float,
    steps: np.ndarray,
    limit: np.ndarray,
) -> dict[str, np.ndarray]:
    """:func:`bookkeep`'s decisions from :mod:`quaddqn.tasks`' NumPy functions (the env's
    step before the kernel), for ``positions`` and ``before`` (N, 3), ``collided`` (N,) bool,
    ``sharpness`` (N,) (|command| / max command), ``clearance_m`` (N,) (surface distance less
    the radius) and ``steps`` (N,) already counting this step; advances ``routes``."""
    idx = np.arange(len(positions))
    to_go_before = routes.to_go(before, idx)
    passed, reached = routes.advance(positions, idx)
    reached &= ~collided
    to_go = routes.to_go(positions, idx)
    off = routes.off_route(positions, idx)
    routes.keep_best(to_go, idx)
    has_goal = routes.has_goal(idx)
    terms = reward_terms(to_go_before - to_go, off, sharpness, collided, reached, passed, has_goal)
    reward = sum(w * terms[name] for w, name in zip(weights, TERMS, strict=True))
    reasons = end_reasons(
        collided, reached, off, to_go, routes.start_to_go, has_goal, off_route_m, too_far_m
    )
    terminated = reasons != END_NONE
    truncated = ~terminated & (steps >= limit)
    reasons[truncated] = END_TIME_LIMIT
    return {
        "reward": reward,
        "terms": np.stack([terms[name] for name in TERMS], axis=1),
        "reasons": reasons,
        "terminated": terminated,
        "truncated": truncated,
        "reached": reached,
        "checkpoints": routes.checkpoints_reached(idx),
        "path_step_m": np.linalg.norm(positions - before, axis=1),
        "clearance_m": clearance_m,
    }


def clearance_reference(batch: SceneBatch, world: np.ndarray, positions: np.ndarray, radius_m):
    """The clearance :func:`bookkeep` takes: surface distance (N,) m less the radius."""
    return clearance(batch, world, positions) - radius_m


# ------------------------------------------------------------------ frames


@njit(cache=True)
def _encode_frames(depth, frames, code, max_range_m, fill):
    n, k = frames.shape[0], frames.shape[1]
    mr = np.float32(max_range_m)
    one, zero, full = np.float32(1.0), np.float32(0.0), np.float32(255.0)
    for i in range(n):
        if not fill:
            for j in range(k - 1):
                frames[i, j] = frames[i, j + 1]
        last = frames[i, k - 1]
        d = depth[i]
        for r in range(d.shape[0]):
            for c in range(d.shape[1]):
                v = d[r, c]
                if code == 0:  # uint8: np.rint(255 * clip(d / max_range, 0, 1))
                    x = v / mr
                    x = min(max(x, zero), one) if not math.isnan(x) else x
                    last[r, c] = np.rint(x * full)
                elif code == 1:  # uint8_inverse: np.rint(255 / max(d, 1))
                    last[r, c] = np.rint(full / (v if v >= one or math.isnan(v) else one))
                elif code == 3:  # inverse: 1 / max(d, 1)
                    last[r, c] = one / (v if v >= one or math.isnan(v) else one)
                else:  # metres
                    last[r, c] = v
        if fill:
            for j in range(k - 1):
                frames[i, j] = last


def encode_frames(
    depth: np.ndarray, frames: np.ndarray, encoding: str, max_range_m: float, fill: bool
) -> None:
    """Encode depth frames ``(N, H, W)`` float32 (m) as ``encoding`` into the newest slot of
    the frame stacks ``frames`` ``(N, k, H, W)`` (uint8 or float32), after shifting the older
    frames down one slot; ``fill`` puts the frame in every slot instead (a reset)."""
    _encode_frames(depth, frames, ENCODINGS.index(encoding), float(max_range_m), bool(fill))
