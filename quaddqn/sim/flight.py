"""The batched flight step: controller, motors, rigid body and collision for N drones at once.

:func:`fly` advances every active drone a number of physics substeps in one jitted call,
parallel over drones. Each substep runs the cascaded controller (:mod:`quaddqn.sim.control`) on the
drone's noisy view of its state, the motor lag and the rigid body (:mod:`quaddqn.sim.dynamics`),
then checks the collision sphere against its world (:mod:`quaddqn.sim.collision`). A drone that
touches stops there for the rest of the call.

Collision is checked every substep without a full scan of the world each time: a scan gives the
clearance to the nearest surface, and until the drone has travelled (path length, summed over
substeps) as far as that clearance minus its radius no surface can be touched, so the next scan
waits until then. The answer is the same as scanning every substep.

All noise of a call is drawn from the caller's generator before the kernel runs, in a fixed
order (:func:`draw_noise`), so one seed gives one rollout bit for bit whatever the thread count.
:func:`fly_reference` is the same step in plain NumPy, the reference the kernel is tested
against.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numba import njit, prange

from quaddqn.sim.collision import (
    Contact,
    contact_reference,
    nearest_surface,
    surface_contact,
)
from quaddqn.sim.control import (
    C_GYRO_BIAS,
    C_WIND,
    CTRL_STATE_SIZE,
    MODE_ROLL,
    MODE_YAW_RATE,
    WIND_AXIS_SCALE,
    ControllerConfig,
    NoiseConfig,
    control_kernel,
    control_reference,
)
from quaddqn.sim.dynamics import (
    P_RADIUS,
    P_WMAX,
    P_WMIN,
    POS,
    STATE_SIZE,
    QuadParams,
    step_reference,
    substep_kernel,
)
from quaddqn.sim.scene import SceneBatch

#: Standard normal draws per drone: per substep (4 motors, 3 gyro axes) and per call (3 gyro
#: bias axes, 3 wind axes).
NOISE_PER_SUBSTEP = 7
NOISE_PER_CALL = 6


def draw_noise(
    rng: np.random.Generator | Sequence[np.random.Generator],
    noise: NoiseConfig,
    n: int,
    n_substeps: int,
) -> tuple[np.ndarray, np.ndarray]:
    """Standard normals for one call: ``(n, NOISE_PER_CALL)`` then ``(n, n_substeps,
    NOISE_PER_SUBSTEP)``, drawn in that order; empty arrays (nothing drawn) with noise off.

    ``rng`` may be one generator per drone: drone ``i`` then draws only from ``rng[i]``, so its
    rollout does not depend on how many drones fly beside it.
    """
    if not noise.active:
        return np.zeros((0, NOISE_PER_CALL)), np.zeros((0, 0, NOISE_PER_SUBSTEP))
    if not isinstance(rng, np.random.Generator):
        if len(rng) != n:
            raise ValueError(f"need one generator per drone ({n}), got {len(rng)}")
        parts = [draw_noise(g, noise, 1, n_substeps) for g in rng]
        return np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts])
    per_call = rng.standard_normal((n, NOISE_PER_CALL))
    per_substep = rng.standard_normal((n, n_substeps, NOISE_PER_SUBSTEP))
    return per_call, per_substep


def noise_scales(noise: NoiseConfig, duration_s: float) -> np.ndarray:
    """Scales the kernel applies to the standard normals: motor relative std, gyro std, then
    the exact one-call decay and kick of the gyro bias and of the wind (x, y, z)."""
    bias_decay = math.exp(-duration_s / noise.gyro_bias_tau_s)
    wind_decay = math.exp(-duration_s / noise.wind_tau_s)
    wind_kick = noise.wind_std_m_s * math.sqrt(1.0 - wind_decay**2) * WIND_AXIS_SCALE
    return np.array(
        [
            noise.motor_rel,
            noise.gyro_std_rad_s,
            bias_decay,
            noise.gyro_bias_std_rad_s * math.sqrt(1.0 - bias_decay**2),
            wind_decay,
            *wind_kick,
        ]
    )


@njit(cache=True, inline="always")
def _clamp(x: float, lo: float, hi: float) -> float:
    return min(max(x, lo), hi)


@njit(cache=True, parallel=True)
def _fly_kernel(
    bounds,
    boxes,
    n_boxes,
    cyls,
    n_cyls,
    world,
    state,
    ctrl,
    setpoints,
    mode,
    p,
    k,
    scales,
    per_call,
    per_substep,
    n_substeps,
    dt,
    active,
    hit,
    contact_pn,
    depth,
    substep,
):
    noisy = per_substep.shape[0] > 0
    radius = p[P_RADIUS]
    w_min, w_max = p[P_WMIN], p[P_WMAX]
    for i in prange(state.shape[0]):
        if not active[i]:
            continue
        s = state[i]
        c = ctrl[i]
        w = world[i]
        wb, wbox, wnb, wcyl, wnc = bounds[w], boxes[w], n_boxes[w], cyls[w], n_cyls[w]
        if noisy:
            for j in range(3):
                c[C_GYRO_BIAS + j] = c[C_GYRO_BIAS + j] * scales[2] + scales[3] * per_call[i, j]
                c[C_WIND + j] = c[C_WIND + j] * scales[4] + scales[5 + j] * per_call[i, 3 + j]
        margin = nearest_surface(wb, wbox, wnb, wcyl, wnc, s[0], s[1], s[2])[0] - radius
        travelled = 0.0
        gx = gy = gz = 0.0
        for step in range(n_substeps):
            if noisy:
                gx = scales[1] * per_substep[i, step, 4]
                gy = scales[1] * per_substep[i, step, 5]
                gz = scales[1] * per_substep[i, step, 6]
            w0, w1, w2, w3 = control_kernel(
                s, c, setpoints[i, 0], setpoints[i, 1], setpoints[i, 2], mode, p, k, gx, gy, gz, dt
            )
            if noisy:
                w0 = _clamp(w0 * (1.0 + scales[0] * per_substep[i, step, 0]), w_min, w_max)
                w1 = _clamp(w1 * (1.0 + scales[0] * per_substep[i, step, 1]), w_min, w_max)
                w2 = _clamp(w2 * (1.0 + scales[0] * per_substep[i, step, 2]), w_min, w_max)
                w3 = _clamp(w3 * (1.0 + scales[0] * per_substep[i, step, 3]), w_min, w_max)
            x0, y0, z0 = s[0], s[1], s[2]
            substep_kernel(s, w0, w1, w2, w3, p, c[C_WIND], c[C_WIND + 1], c[C_WIND + 2], dt)
            dx, dy, dz = s[0] - x0, s[1] - y0, s[2] - z0
            travelled += math.sqrt(dx * dx + dy * dy + dz * dz)
            if travelled < margin:
                continue
            d, kind, index = nearest_surface(wb, wbox, wnb, wcyl, wnc, s[0], s[1], s[2])
            if d < radius:
                d, cx, cy, cz, nx, ny, nz = surface_contact(
                    wb, wbox, wcyl, kind, index, s[0], s[1], s[2]
                )
                hit[i] = True
                depth[i] = radius - d
                contact_pn[i, 0], contact_pn[i, 1], contact_pn[i, 2] = cx, cy, cz
                contact_pn[i, 3], contact_pn[i, 4], contact_pn[i, 5] = nx, ny, nz
                substep[i] = step
                break
            margin = d - radius
            travelled = 0.0


def _check_states(state: np.ndarray, ctrl: np.ndarray, n: int) -> None:
    for name, array, cols in (("state", state, STATE_SIZE), ("ctrl", ctrl, CTRL_STATE_SIZE)):
        if array.shape != (n, cols) or array.dtype != np.float64 or not array.flags.c_contiguous:
            raise ValueError(f"{name}: must be C-contiguous float64 of shape ({n}, {cols})")


def _check(
    batch: SceneBatch,
    world: np.ndarray,
    state: np.ndarray,
    ctrl: np.ndarray,
    setpoints: np.ndarray,
    mode: int,
    n_substeps: int,
    dt_s: float,
    active: np.ndarray | None,
):
    n = len(state)
    _check_states(state, ctrl, n)
    world = np.ascontiguousarray(world, dtype=np.int64).reshape(n)
    if n and (world.min() < 0 or world.max() >= batch.n_worlds):
        raise ValueError(f"world indices must be in [0, {batch.n_worlds})")
    setpoints = np.ascontiguousarray(setpoints, dtype=np.float64).reshape(n, 3)
    if mode not in (MODE_YAW_RATE, MODE_ROLL):
        raise ValueError(f"mode: must be MODE_YAW_RATE or MODE_ROLL, got {mode}")
    if n_substeps < 1 or not dt_s > 0:
        raise ValueError("n_substeps must be >= 1 and dt_s > 0")
    active = np.ones(n, dtype=bool) if active is None else np.asarray(active, dtype=bool)
    return world, setpoints, active.reshape(n)


class Flight:
    """:func:`fly` prepared for repeated calls over the same ``n`` drones: the kernels'
    parameter arrays, the noise scales and the contact buffers are built once.

    The :class:`~quaddqn.sim.collision.Contact` a call returns is overwritten by the next call;
    copy what must outlive it.
    """

    def __init__(
        self,
        n: int,
        mode: int,
        params: QuadParams,
        controller: ControllerConfig,
        noise: NoiseConfig,
        n_substeps: int,
        dt_s: float,
    ) -> None:
        if mode not in (MODE_YAW_RATE, MODE_ROLL):
            raise ValueError(f"mode: must be MODE_YAW_RATE or MODE_ROLL, got {mode}")
        if n_substeps < 1 or not dt_s > 0:
            raise ValueError("n_substeps must be >= 1 and dt_s > 0")
        self.n, self.mode, self.noise = n, int(mode), noise
        self.n_substeps, self.dt_s = int(n_substeps), float(dt_s)
        self._params = params.as_array()
        self._controller = controller.as_array()
        self._scales = noise_scales(noise, n_substeps * dt_s)
        self._all = np.ones(n, dtype=bool)
        self._pn = np.zeros((n, 6))
        self.contact = Contact.empty(n)

    def __call__(
        self,
        batch: SceneBatch,
        world: np.ndarray,
        state: np.ndarray,
        ctrl: np.ndarray,
        setpoints: np.ndarray,
        rng: np.random.Generator | Sequence[np.random.Generator],
        active: np.ndarray | None = None,
    ) -> Contact:
        """Fly as :func:`fly` does; ``world`` (n,) int64 and ``setpoints`` (n, 3) float64 must
        be C-contiguous, ``active`` (n,) bool (default all)."""
        n = self.n
        _check_states(state, ctrl, n)
        per_call, per_substep = draw_noise(rng, self.noise, n, self.n_substeps)
        out, pn = self.contact, self._pn
        out.hit.fill(False)
        out.depth.fill(0.0)
        out.substep.fill(-1)
        pn.fill(0.0)
        _fly_kernel(
            batch.bounds,
            batch.boxes,
            batch.n_boxes,
            batch.cylinders,
            batch.n_cylinders,
            world,
            state,
            ctrl,
            setpoints,
            self.mode,
            self._params,
            self._controller,
            self._scales,
            per_call,
            per_substep,
            self.n_substeps,
            self.dt_s,
            self._all if active is None else active,
            out.hit,
            pn,
            out.depth,
            out.substep,
        )
        out.point[:] = pn[:, 0:3]
        out.normal[:] = pn[:, 3:6]
        return out


def fly(
    batch: SceneBatch,
    world: np.ndarray,
    state: np.ndarray,
    ctrl: np.ndarray,
    setpoints: np.ndarray,
    mode: int,
    params: QuadParams,
    controller: ControllerConfig,
    noise: NoiseConfig,
    rng: np.random.Generator | Sequence[np.random.Generator],
    n_substeps: int,
    dt_s: float,
    active: np.ndarray | None = None,
) -> Contact:
    """Advance every active drone ``n_substeps`` substeps of ``dt_s`` s, in place.

    ``world`` (N,) int64 picks each drone's world in ``batch``; ``state`` (N, 17) and ``ctrl``
    (N, 16) are C-contiguous float64 and updated in place; ``setpoints`` (N, 3) are read as
    ``mode`` says (:mod:`quaddqn.sim.control`) and held for the call; ``active`` (N,) bool (default
    all) leaves the others untouched. The noise of the call is drawn from ``rng`` first (see
    :func:`draw_noise`). Returns each drone's first :class:`~quaddqn.sim.collision.Contact` of the
    call; a drone with a contact keeps its state from that substep on. A caller that flies the
    same drones every step saves the preparation with :class:`Flight`.
    """
    world, setpoints, active = _check(
        batch, world, state, ctrl, setpoints, mode, n_substeps, dt_s, active
    )
    flight = Flight(len(state), mode, params, controller, noise, n_substeps, dt_s)
    return flight(batch, world, state, ctrl, setpoints, rng, active)


def fly_reference(
    batch: SceneBatch,
    world: np.ndarray,
    state: np.ndarray,
    ctrl: np.ndarray,
    setpoints: np.ndarray,
    mode: int,
    params: QuadParams,
    controller: ControllerConfig,
    noise: NoiseConfig,
    rng: np.random.Generator,
    n_substeps: int,
    dt_s: float,
    active: np.ndarray | None = None,
) -> Contact:
    """:func:`fly` in plain NumPy, one drone and one substep at a time, scanning the world every
    substep: the reference the kernel is tested against (slow)."""
    world, setpoints, active = _check(
        batch, world, state, ctrl, setpoints, mode, n_substeps, dt_s, active
    )
    n = len(state)
    per_call, per_substep = draw_noise(rng, noise, n, n_substeps)
    scales = noise_scales(noise, n_substeps * dt_s)
    out = Contact.empty(n)
    for i in np.flatnonzero(active):
        w = world[i]
        geometry = (
            batch.bounds[w],
            batch.boxes[w, : batch.n_boxes[w]],
            batch.cylinders[w, : batch.n_cylinders[w]],
        )
        bias = slice(C_GYRO_BIAS, C_GYRO_BIAS + 3)
        wind = slice(C_WIND, C_WIND + 3)
        if noise.active:
            ctrl[i, bias] = ctrl[i, bias] * scales[2] + scales[3] * per_call[i, 0:3]
            ctrl[i, wind] = ctrl[i, wind] * scales[4] + scales[5:8] * per_call[i, 3:6]
        for step in range(n_substeps):
            gyro = scales[1] * per_substep[i, step, 4:7] if noise.active else np.zeros(3)
            omega, ctrl[i] = control_reference(
                state[i], ctrl[i], setpoints[i], mode, params, controller, gyro, dt_s
            )
            if noise.active:
                omega = np.clip(
                    omega * (1.0 + scales[0] * per_substep[i, step, 0:4]),
                    params.omega_min_rad_s,
                    params.omega_max_rad_s,
                )
            state[i] = step_reference(state[i], omega, params, dt_s, ctrl[i, wind])
            hit, depth, point, normal = contact_reference(*geometry, state[i, POS], params.radius_m)
            if hit:
                out.hit[i], out.depth[i], out.substep[i] = True, depth, step
                out.point[i], out.normal[i] = point, normal
                break
    return out
