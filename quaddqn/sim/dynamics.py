"""Rigid-body quadcopter: parameters, presets, state layout and the physics substep.

A drone is a rigid body with four rotors in X configuration. Rotor ``i`` at speed ``w_i``
(rad/s) pushes ``k_f w_i^2`` (N) along body +z and twists the body by ``d_i k_m w_i^2`` (N m)
about body +z. Rotor order and layout (body x forward, y left, z up; ``a = arm / sqrt 2``):

====  ===========  ===========  ====================================================
 i     position     yaw sign     spin seen from above (reaction torque opposes it)
====  ===========  ===========  ====================================================
 0    (+a, +a)      -1           counter-clockwise (front left)
 1    (+a, -a)      +1           clockwise (front right)
 2    (-a, -a)      -1           counter-clockwise (rear right)
 3    (-a, +a)      +1           clockwise (rear left)
====  ===========  ===========  ====================================================

Each motor follows its command through a first-order lag, updated exactly for a command held
over the substep: ``w <- w_cmd + (w - w_cmd) exp(-dt / tau)``. Air drag acts per body axis on
the velocity relative to the air: ``-(drag_lin * v_b + drag_quad * |v_b| * v_b)``. Rotor
gyroscopic torques and angular drag are left out (both small next to the rate controller).

Integration is semi-implicit Euler: forces from the new motor speeds update the velocity and the
body rates, then the new velocity moves the position and the new body rates rotate the
quaternion by the exponential map, renormalised.

State rows (:data:`STATE_SIZE` float64 columns): position (m, world) ``0:3``, velocity (m/s,
world) ``3:6``, attitude quaternion body-to-world (w, x, y, z) ``6:10``, body rates (rad/s,
body) ``10:13``, motor speeds (rad/s) ``13:17``.
"""

from __future__ import annotations

import math
from dataclasses import astuple, dataclass

import numpy as np
from numba import njit, prange

from quaddqn.errors import QuaddqnError

#: Standard gravity (m/s^2).
GRAVITY_M_S2 = 9.80665

STATE_SIZE = 17
POS = slice(0, 3)
VEL = slice(3, 6)
QUAT = slice(6, 10)
RATE = slice(10, 13)
MOTOR = slice(13, 17)

#: Rotor layout (see the module docstring): x and y signs of each rotor's position and the sign
#: of its reaction torque about body +z.
ROTOR_X_SIGN = np.array([1.0, 1.0, -1.0, -1.0])
ROTOR_Y_SIGN = np.array([1.0, -1.0, -1.0, 1.0])
ROTOR_YAW_SIGN = np.array([-1.0, 1.0, -1.0, 1.0])

# Column layout of QuadParams.as_array(), what the kernels index.
P_MASS = 0
P_ARM = 1
P_IXX = 2
P_IYY = 3
P_IZZ = 4
P_KF = 5
P_KM = 6
P_TAU = 7
P_WMIN = 8
P_WMAX = 9
P_DRAG_LIN = 10  # 10:13, body x, y, z
P_DRAG_QUAD = 13  # 13:16
P_RADIUS = 16
PARAMS_SIZE = 17


@dataclass(frozen=True)
class QuadParams:
    """Physical parameters of one quadcopter (SI units).

    ``inertia`` is the diagonal of the inertia tensor in the body frame (kg m^2); ``drag_lin``
    (N/(m/s)) and ``drag_quad`` (N/(m/s)^2) are per body axis (x, y, z); ``radius_m`` is the
    collision sphere's radius.
    """

    mass_kg: float
    arm_m: float
    inertia: tuple[float, float, float]
    k_f: float
    k_m: float
    motor_tau_s: float
    omega_min_rad_s: float
    omega_max_rad_s: float
    drag_lin: tuple[float, float, float]
    drag_quad: tuple[float, float, float]
    radius_m: float

    def __post_init__(self) -> None:
        for name in ("mass_kg", "arm_m", "k_f", "k_m", "motor_tau_s", "omega_max_rad_s"):
            if not getattr(self, name) > 0:
                raise QuaddqnError(f"quadcopter: {name}: must be > 0, got {getattr(self, name)}")
        if not 0 <= self.omega_min_rad_s < self.omega_max_rad_s:
            raise QuaddqnError(
                f"quadcopter: omega_min_rad_s: must be in [0, omega_max_rad_s), "
                f"got {self.omega_min_rad_s}"
            )
        if not self.radius_m > 0 or min(self.inertia) <= 0:
            raise QuaddqnError("quadcopter: radius_m and inertia: must be > 0")
        if min(self.drag_lin) < 0 or min(self.drag_quad) < 0:
            raise QuaddqnError("quadcopter: drag_lin and drag_quad: must be >= 0")
        if self.max_thrust_n <= self.mass_kg * GRAVITY_M_S2:
            raise QuaddqnError("quadcopter: omega_max_rad_s: too low to lift the mass")

    @property
    def hover_omega_rad_s(self) -> float:
        """Motor speed at which four rotors carry the weight: ``m g = 4 k_f w^2``."""
        return math.sqrt(self.mass_kg * GRAVITY_M_S2 / (4.0 * self.k_f))

    @property
    def max_thrust_n(self) -> float:
        """Total thrust with every motor at its top speed (N)."""
        return 4.0 * self.k_f * self.omega_max_rad_s**2

    def as_array(self) -> np.ndarray:
        """The parameters as a float64 array of :data:`PARAMS_SIZE` for the kernels."""
        values: list[float] = []
        for item in astuple(self):
            values.extend(item if isinstance(item, tuple) else (item,))
        return np.array(values, dtype=np.float64)


# AirSim's default multirotor ("generic quad", AirLib MultiRotorParams::setupFrameGenericQuad,
# RotorParams.hpp, MultiRotorPhysicsBody::createDragVertices): F450 frame, GWS 9x5 propellers.
_AIRSIM_N = 6396.667 / 60.0  # max propeller speed (rev/s)
_AIRSIM_D = 0.2286  # propeller diameter (m)
_AIRSIM_MAX_THRUST = 0.109919 * 1.225 * _AIRSIM_N**2 * _AIRSIM_D**4  # C_T rho n^2 D^4 = 4.179 N
_AIRSIM_MAX_TORQUE = 0.040164 * 1.225 * _AIRSIM_N**2 * _AIRSIM_D**5 / (2 * math.pi)  # 0.0556 N m
_AIRSIM_OMEGA_MAX = 2.0 * math.pi * _AIRSIM_N  # 669.9 rad/s

GENERIC = QuadParams(
    mass_kg=1.0,  # AirSim: params.mass = 1.0
    arm_m=0.2275,  # AirSim: arm_lengths 0.2275 (F450 frame)
    # AirSim computeInertiaMatrix: body box 0.18 x 0.11 x 0.04 m of 1 - 4 * 0.055 kg, plus four
    # 0.055 kg motors at (+-0.1609, +-0.1609, 0.025) m.
    inertia=(0.0067211875, 0.0080406875, 0.014278875),
    k_f=_AIRSIM_MAX_THRUST / _AIRSIM_OMEGA_MAX**2,  # 9.314e-6 N/(rad/s)^2
    k_m=_AIRSIM_MAX_TORQUE / _AIRSIM_OMEGA_MAX**2,  # 1.238e-7 N m/(rad/s)^2
    motor_tau_s=0.005,  # AirSim: control_signal_filter_tc = 0.005 s
    omega_min_rad_s=0.0,  # AirSim: control signal in [0, 1]
    omega_max_rad_s=_AIRSIM_OMEGA_MAX,  # AirSim: max_rpm = 6396.667
    # Rotor drag, which AirSim leaves out: the Crazyflie's per-mass rotor drag (0.23 /s in x, y,
    # 0.17 /s in z, from Forster 2015, see CRAZYFLIE) scaled to 1 kg.
    drag_lin=(0.23, 0.23, 0.17),
    # AirSim's face drag, F = rho * (A_face + 4 A_rotor) * C_d / 2 * v^2 with C_d = 1.3 / 4,
    # rho = 1.225 kg/m^3, rotor areas pi D h (sides, h = 0.01 m) and pi D^2 (top, sic).
    drag_quad=(0.006594, 0.007152, 0.134664),
    # Sphere through the motor bells (0.2275 m arm + 0.0225 m bell); the prop tips (0.34 m) are
    # left out, a thin disc that a sphere would fatten. Equals arena.POINT_CLEARANCE_M.
    radius_m=0.25,
)

CRAZYFLIE = QuadParams(
    mass_kg=0.027,  # Forster 2015, "System identification of the Crazyflie 2.0 nano quadrocopter"
    arm_m=0.046,  # Bitcraze: 92 mm motor-to-motor diagonal
    inertia=(1.395e-5, 1.436e-5, 2.173e-5),  # Forster 2015
    k_f=3.1582e-10 * (60.0 / (2.0 * math.pi)) ** 2,  # Forster 2015: 3.1582e-10 N/rpm^2
    k_m=7.9379e-12 * (60.0 / (2.0 * math.pi)) ** 2,  # Forster 2015: 7.9379e-12 N m/rpm^2
    motor_tau_s=0.015,  # estimate for the 7 x 16 mm brushed motors (no published fit)
    omega_min_rad_s=0.0,
    omega_max_rad_s=2274.0,  # thrust-to-weight 2.25 (gym-pybullet-drones cf2x.urdf)
    # Rotor drag K_aero = (10.2506, 10.2506, 7.5549)e-7 kg/rad (Forster 2015) times the sum of
    # the four hover speeds (4 x 1516 rad/s).
    drag_lin=(0.006216, 0.006216, 0.004582),
    drag_quad=(0.0, 0.0, 0.0),  # frame drag neglected, as in RotorPy's crazyflie_params
    radius_m=0.07,  # 46 mm arm + 22.5 mm propeller radius
)


def yaw_quaternion(yaws: np.ndarray) -> np.ndarray:
    """Quaternions ``(n, 4)`` (w, x, y, z) of a rotation by ``yaws`` (n,) rad about +z."""
    yaws = np.asarray(yaws, dtype=np.float64)
    q = np.zeros(yaws.shape + (4,))
    q[..., 0] = np.cos(0.5 * yaws)
    q[..., 3] = np.sin(0.5 * yaws)
    return q


def hover_state(
    n: int, positions: np.ndarray, yaws: np.ndarray, params: QuadParams = GENERIC
) -> np.ndarray:
    """States ``(n, STATE_SIZE)`` of ``n`` drones at rest at ``positions`` (n, 3) m, facing
    ``yaws`` (n,) rad, motors at the trim speed that carries the weight."""
    state = np.zeros((n, STATE_SIZE))
    state[:, POS] = np.broadcast_to(np.asarray(positions, dtype=np.float64), (n, 3))
    state[:, QUAT] = yaw_quaternion(np.broadcast_to(np.asarray(yaws, dtype=np.float64), (n,)))
    state[:, MOTOR] = params.hover_omega_rad_s
    return state


def rotation_matrices(quats: np.ndarray) -> np.ndarray:
    """Body-to-world rotation matrices ``(..., 3, 3)`` of unit quaternions ``(..., 4)``."""
    w, x, y, z = np.moveaxis(np.asarray(quats, dtype=np.float64), -1, 0)
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        -2,
    )


def yaw_of(quats: np.ndarray) -> np.ndarray:
    """Heading (rad, in (-pi, pi]) of the body x axis, ZYX Euler yaw, of quaternions (..., 4)."""
    w, x, y, z = np.moveaxis(np.asarray(quats, dtype=np.float64), -1, 0)
    return np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


# ------------------------------------------------------------------ jitted substep


@njit(cache=True, inline="always")
def _motor(w: float, w_cmd: float, decay: float) -> float:
    return w_cmd + (w - w_cmd) * decay


@njit(cache=True)
def substep_kernel(
    s: np.ndarray,
    w0: float,
    w1: float,
    w2: float,
    w3: float,
    p: np.ndarray,
    wind_x: float,
    wind_y: float,
    wind_z: float,
    dt: float,
) -> None:
    """Advance one state row ``s`` (17,) by ``dt`` s under motor commands ``w0..w3`` (rad/s)
    and wind (m/s, world), with parameters ``p`` (:meth:`QuadParams.as_array`). In place."""
    decay = math.exp(-dt / p[P_TAU])
    m0 = _motor(s[13], w0, decay)
    m1 = _motor(s[14], w1, decay)
    m2 = _motor(s[15], w2, decay)
    m3 = _motor(s[16], w3, decay)
    s[13] = m0
    s[14] = m1
    s[15] = m2
    s[16] = m3
    kf = p[P_KF]
    t0 = kf * m0 * m0
    t1 = kf * m1 * m1
    t2 = kf * m2 * m2
    t3 = kf * m3 * m3
    a = p[P_ARM] * 0.7071067811865476
    thrust = t0 + t1 + t2 + t3
    tau_x = a * (t0 - t1 - t2 + t3)
    tau_y = a * (-t0 - t1 + t2 + t3)
    tau_z = (p[P_KM] / kf) * (-t0 + t1 - t2 + t3)

    qw, qx, qy, qz = s[6], s[7], s[8], s[9]
    r00 = 1.0 - 2.0 * (qy * qy + qz * qz)
    r01 = 2.0 * (qx * qy - qw * qz)
    r02 = 2.0 * (qx * qz + qw * qy)
    r10 = 2.0 * (qx * qy + qw * qz)
    r11 = 1.0 - 2.0 * (qx * qx + qz * qz)
    r12 = 2.0 * (qy * qz - qw * qx)
    r20 = 2.0 * (qx * qz - qw * qy)
    r21 = 2.0 * (qy * qz + qw * qx)
    r22 = 1.0 - 2.0 * (qx * qx + qy * qy)
    # air-relative velocity in the body frame, drag there, back to the world
    ax_ = s[3] - wind_x
    ay_ = s[4] - wind_y
    az_ = s[5] - wind_z
    ub = r00 * ax_ + r10 * ay_ + r20 * az_
    vb = r01 * ax_ + r11 * ay_ + r21 * az_
    wb = r02 * ax_ + r12 * ay_ + r22 * az_
    fx = -(p[P_DRAG_LIN] + p[P_DRAG_QUAD] * abs(ub)) * ub
    fy = -(p[P_DRAG_LIN + 1] + p[P_DRAG_QUAD + 1] * abs(vb)) * vb
    fz = thrust - (p[P_DRAG_LIN + 2] + p[P_DRAG_QUAD + 2] * abs(wb)) * wb
    inv_m = 1.0 / p[P_MASS]
    s[3] += dt * inv_m * (r00 * fx + r01 * fy + r02 * fz)
    s[4] += dt * inv_m * (r10 * fx + r11 * fy + r12 * fz)
    s[5] += dt * (inv_m * (r20 * fx + r21 * fy + r22 * fz) - GRAVITY_M_S2)
    s[0] += dt * s[3]
    s[1] += dt * s[4]
    s[2] += dt * s[5]

    ixx, iyy, izz = p[P_IXX], p[P_IYY], p[P_IZZ]
    wx, wy, wz = s[10], s[11], s[12]
    # Euler's equations: I dw/dt = tau - w x (I w)
    wx_new = wx + dt * (tau_x - (izz - iyy) * wy * wz) / ixx
    wy_new = wy + dt * (tau_y - (ixx - izz) * wz * wx) / iyy
    wz_new = wz + dt * (tau_z - (iyy - ixx) * wx * wy) / izz
    s[10] = wx_new
    s[11] = wy_new
    s[12] = wz_new

    # q <- q (x) exp(w dt / 2), then renormalise
    rate = math.sqrt(wx_new * wx_new + wy_new * wy_new + wz_new * wz_new)
    half = 0.5 * dt * rate
    cw = math.cos(half)
    k = math.sin(half) / rate if rate > 1e-12 else 0.5 * dt
    ex, ey, ez = k * wx_new, k * wy_new, k * wz_new
    nw = qw * cw - qx * ex - qy * ey - qz * ez
    nx = qw * ex + qx * cw + qy * ez - qz * ey
    ny = qw * ey - qx * ez + qy * cw + qz * ex
    nz = qw * ez + qx * ey - qy * ex + qz * cw
    norm = 1.0 / math.sqrt(nw * nw + nx * nx + ny * ny + nz * nz)
    s[6] = nw * norm
    s[7] = nx * norm
    s[8] = ny * norm
    s[9] = nz * norm


@njit(cache=True, parallel=True)
def _step_batch(state, motor_cmd, p, wind, dt, n_substeps):
    for i in prange(state.shape[0]):
        row = state[i]
        for _ in range(n_substeps):
            substep_kernel(
                row,
                motor_cmd[i, 0],
                motor_cmd[i, 1],
                motor_cmd[i, 2],
                motor_cmd[i, 3],
                p,
                wind[i, 0],
                wind[i, 1],
                wind[i, 2],
                dt,
            )


def step(
    state: np.ndarray,
    motor_cmd: np.ndarray,
    params: QuadParams,
    dt_s: float,
    n_substeps: int = 1,
    wind: np.ndarray | None = None,
) -> None:
    """Advance ``state`` (N, 17) in place by ``n_substeps`` substeps of ``dt_s`` s, motors
    commanded to ``motor_cmd`` (N, 4) rad/s, in a wind ``(N, 3)`` m/s (default still air).

    Open loop (no controller, no collision): for tests and for scripted motor inputs.
    """
    n = state.shape[0]
    wind = np.zeros((n, 3)) if wind is None else np.ascontiguousarray(wind, dtype=np.float64)
    cmd = np.ascontiguousarray(motor_cmd, dtype=np.float64).reshape(n, 4)
    _step_batch(state, cmd, params.as_array(), wind, float(dt_s), int(n_substeps))


# ------------------------------------------------------------------ NumPy reference


def quat_multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product ``a b`` of two quaternions (4,) (w, x, y, z)."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return np.array(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ]
    )


def step_reference(
    state: np.ndarray,
    motor_cmd: np.ndarray,
    params: QuadParams,
    dt_s: float,
    wind: np.ndarray | None = None,
) -> np.ndarray:
    """One substep of one drone in plain NumPy (vectors and matrices): the reference that
    :func:`substep_kernel` is tested against. Returns the new state (17,)."""
    s = np.asarray(state, dtype=np.float64)
    wind = np.zeros(3) if wind is None else np.asarray(wind, dtype=np.float64)
    omega = motor_cmd + (s[MOTOR] - motor_cmd) * np.exp(-dt_s / params.motor_tau_s)
    thrusts = params.k_f * omega**2
    a = params.arm_m / np.sqrt(2.0)
    arms = np.stack([a * ROTOR_X_SIGN, a * ROTOR_Y_SIGN, np.zeros(4)], axis=1)  # (4, 3)
    forces = np.outer(thrusts, [0.0, 0.0, 1.0])  # (4, 3) body
    torque = np.cross(arms, forces).sum(axis=0)
    torque[2] += np.sum(ROTOR_YAW_SIGN * params.k_m * omega**2)

    rot = rotation_matrices(s[QUAT])
    v_air = rot.T @ (s[VEL] - wind)
    drag = -(np.asarray(params.drag_lin) + np.asarray(params.drag_quad) * np.abs(v_air)) * v_air
    force = rot @ (forces.sum(axis=0) + drag) - params.mass_kg * GRAVITY_M_S2 * np.eye(3)[2]
    inertia = np.diag(params.inertia)
    w = s[RATE]
    w_new = w + dt_s * np.linalg.solve(inertia, torque - np.cross(w, inertia @ w))
    v_new = s[VEL] + dt_s * force / params.mass_kg

    angle = np.linalg.norm(w_new) * dt_s
    axis = w_new / np.linalg.norm(w_new) if angle > 0 else np.zeros(3)
    dq = np.concatenate([[np.cos(angle / 2)], np.sin(angle / 2) * axis])
    q = quat_multiply(s[QUAT], dq)
    out = np.empty(STATE_SIZE)
    out[POS] = s[POS] + dt_s * v_new
    out[VEL] = v_new
    out[QUAT] = q / np.linalg.norm(q)
    out[RATE] = w_new
    out[MOTOR] = omega
    return out
