"""The stochastic cascaded flight controller: setpoints in, motor speed commands out.

A cascade in the manner of PX4, all of it run every physics substep:

1. **Velocity and altitude** (PID, acceleration units): the forward speed along the heading
   setpoint is a PI loop (with, in :data:`MODE_YAW_RATE`, a PI loop holding zero sideways speed
   and the turn's centripetal acceleration fed forward); altitude is a P loop giving a climb rate
   (limited) that a PI loop tracks. Integrators are clamped and frozen while the output saturates
   (conditional integration, the anti-windup).
2. **Thrust vector and attitude**: the acceleration plus gravity, its tilt limited to
   ``tilt_max_rad`` (vertical kept, horizontal scaled), gives the body z axis; with the heading
   setpoint as ZYX Euler yaw it gives the attitude setpoint. In :data:`MODE_ROLL` the roll comes
   from the command and only the pitch from the forward-speed loop. The collective thrust is the
   thrust vector projected on the current body z axis.
3. **Attitude** (P on the quaternion error ``q^-1 q_sp``, per body axis) plus the heading rate
   fed forward gives body rate setpoints, limited to ``rate_max_rad_s`` / ``yaw_rate_max_rad_s``.
4. **Body rates** (PID in angular-acceleration units, derivative on the measurement; the
   integrator is frozen while the mixer saturates) times the inertia, plus the gyroscopic term,
   gives the body torques.
5. **Mixer** (X configuration, :mod:`quaddqn.sim.dynamics` rotor order): thrusts per rotor, then
   desaturation as in PX4: roll and pitch first, then collective thrust, then yaw, which is
   scaled back until every motor is within its speed limits; speed command ``sqrt(T / k_f)``.

Gains are in acceleration units, so one :class:`ControllerConfig` flies every
:class:`~quaddqn.sim.dynamics.QuadParams` whose motors are fast next to the rate loop.

Setpoint rows ``(3,)`` per drone, by mode:

- :data:`MODE_YAW_RATE` ``(forward_speed_m_s, yaw_rate_rad_s, altitude_m)``: the yaw rate
  integrates a heading setpoint; the drone flies along it (velocity setpoint forward speed along
  the heading, zero sideways, which corrects drift) and the attitude loop holds it (heading hold).
- :data:`MODE_ROLL` ``(forward_speed_m_s, roll_rad, altitude_m)``: the roll is commanded directly
  (positive banks right, towards body -y, so the heading turns clockwise); the forward speed is
  held along the heading; the heading setpoint follows the velocity direction (held below
  ``heading_min_speed_m_s``). In level flight at steady speed the roll gives a lateral
  acceleration of ``g tan(roll)`` (exactly ``(g + a_z) tan(roll) / cos(pitch)``), a turn at the
  rate ``g tan(roll) / speed``.

The controller sees the true position, velocity and attitude (an ideal estimator) but body rates
from a gyro with white noise and a slowly drifting bias (:class:`NoiseConfig`).

Controller state rows (:data:`CTRL_STATE_SIZE` float64 columns): heading setpoint (rad)
``0``; forward and sideways speed integrals (m/s s) ``1:3``; climb-rate integral (m) ``3``;
body-rate integrals (rad) ``4:7``; previous measured body rates (rad/s) ``7:10``; gyro bias
(rad/s) ``10:13``; wind (m/s, world) ``13:16``.

Tuned values (:data:`DEFAULT_CONTROLLER` on :data:`~quaddqn.sim.dynamics.GENERIC`, 500 Hz, noise
off; bounds tested in ``tests/test_control.py``): a forward-speed step 0 to 2 m/s from hover
rises to 90 % in 0.60 s (bound :data:`SPEED_RISE_S`), stays within 5 % after 0.67 s (bound
:data:`SPEED_SETTLE_S`) and overshoots by 3.2 % (bound :data:`SPEED_OVERSHOOT`), tilting to
26 deg and holding altitude within 1 cm; yaw rates of 5 to 90 deg/s at 2 m/s are tracked within
0.01 % in steady state, the course within 0.2 deg of the heading; roll commands of 5 to 20 deg
give ``g tan(roll)`` within 0.1 %. With noise on (and 1 m/s gusts) altitude stays within 2 cm
over 10 minutes. :data:`~quaddqn.sim.dynamics.CRAZYFLIE` flies on the same gains.
"""

from __future__ import annotations

import math
from dataclasses import astuple, dataclass

import numpy as np
from numba import njit

from quaddqn.errors import QuaddqnError
from quaddqn.sim.dynamics import (
    GRAVITY_M_S2,
    P_ARM,
    P_IXX,
    P_IYY,
    P_IZZ,
    P_KF,
    P_KM,
    P_MASS,
    P_WMAX,
    P_WMIN,
    QUAT,
    RATE,
    ROTOR_X_SIGN,
    ROTOR_Y_SIGN,
    ROTOR_YAW_SIGN,
    VEL,
    QuadParams,
    quat_multiply,
    rotation_matrices,
)

MODE_YAW_RATE = 0
MODE_ROLL = 1

# Controller state columns (see the module docstring).
C_HEADING = 0
C_SPEED_I = 1  # 1:3 forward, sideways
C_CLIMB_I = 3
C_RATE_I = 4  # 4:7
C_RATE_PREV = 7  # 7:10
C_GYRO_BIAS = 10  # 10:13
C_WIND = 13  # 13:16
CTRL_STATE_SIZE = 16

#: Documented step response bounds of the tuned controller (see the module docstring).
SPEED_RISE_S = 0.8
SPEED_SETTLE_S = 1.0
SPEED_OVERSHOOT = 0.05


@dataclass(frozen=True)
class ControllerConfig:
    """Gains and limits of the cascade (SI units; gains in acceleration units).

    Speed and climb loops: m/s^2 per m/s (``kp``) and per m (``ki``); ``altitude_kp``: climb
    rate (m/s) per m of altitude error. Attitude: rad/s per rad. Rates: rad/s^2 per rad/s
    (``kp``), per rad (``ki``), per rad/s^2 (``kd``). Integrator limits bound the integrator's
    contribution (m/s^2, rad/s^2).
    """

    speed_kp: float = 3.0
    speed_ki: float = 1.0
    speed_i_max_m_s2: float = 3.0
    altitude_kp: float = 2.0
    climb_max_m_s: float = 1.5
    climb_kp: float = 6.0
    climb_ki: float = 3.0
    climb_i_max_m_s2: float = 3.0
    vertical_accel_min_m_s2: float = -6.0
    vertical_accel_max_m_s2: float = 6.0
    tilt_max_rad: float = math.radians(35.0)
    attitude_kp: tuple[float, float, float] = (8.0, 8.0, 5.0)
    rate_max_rad_s: float = math.radians(220.0)
    yaw_rate_max_rad_s: float = math.radians(200.0)
    rate_kp: tuple[float, float, float] = (40.0, 40.0, 20.0)
    rate_ki: tuple[float, float, float] = (20.0, 20.0, 10.0)
    rate_kd: tuple[float, float, float] = (0.01, 0.01, 0.0)
    rate_i_max_rad_s2: tuple[float, float, float] = (10.0, 10.0, 5.0)
    heading_min_speed_m_s: float = 0.3

    def __post_init__(self) -> None:
        if not 0 < self.tilt_max_rad < math.pi / 2:
            raise QuaddqnError(
                f"controller: tilt_max_rad: must be in (0, pi/2), got {self.tilt_max_rad}"
            )
        if self.vertical_accel_min_m_s2 <= -GRAVITY_M_S2:
            raise QuaddqnError("controller: vertical_accel_min_m_s2: must be > -g")

    def as_array(self) -> np.ndarray:
        """The configuration as a float64 array for the kernels (field order, tuples flat)."""
        values: list[float] = []
        for item in astuple(self):
            values.extend(item if isinstance(item, tuple) else (item,))
        return np.array(values, dtype=np.float64)


DEFAULT_CONTROLLER = ControllerConfig()

# Column layout of ControllerConfig.as_array().
K_SPEED_KP = 0
K_SPEED_KI = 1
K_SPEED_IMAX = 2
K_ALT_KP = 3
K_CLIMB_MAX = 4
K_CLIMB_KP = 5
K_CLIMB_KI = 6
K_CLIMB_IMAX = 7
K_AZ_MIN = 8
K_AZ_MAX = 9
K_TILT_MAX = 10
K_ATT_KP = 11  # 11:14
K_RATE_MAX = 14
K_YAW_RATE_MAX = 15
K_RATE_KP = 16  # 16:19
K_RATE_KI = 19  # 19:22
K_RATE_KD = 22  # 22:25
K_RATE_IMAX = 25  # 25:28
K_HEADING_MIN_SPEED = 28


@dataclass(frozen=True)
class NoiseConfig:
    """What makes the flight stochastic; each source is off at magnitude 0, all off with
    ``enabled=False``. Draws come from the caller's ``numpy.random.Generator``.

    - ``motor_rel``: relative standard deviation of each motor's speed command, drawn every
      substep (0.02: about 4 % thrust jitter, ESC and propeller variation).
    - ``gyro_std_rad_s``: white noise on each measured body rate, every substep (0.005 rad/s,
      a MEMS gyro such as the MPU-6000 sampled at 500 Hz).
    - ``gyro_bias_std_rad_s``, ``gyro_bias_tau_s``: a bias on each gyro axis, a Gauss-Markov
      process of that stationary standard deviation and correlation time (0.002 rad/s, 100 s).
    - ``wind_std_m_s``, ``wind_tau_s``: gusts, an Ornstein-Uhlenbeck wind on each world axis
      (vertical at a third), acting through the air drag (default off; 1.0 m/s and 2 s make a
      gusty day for a 1 kg drone).

    Bias and wind are stepped exactly once per :func:`~quaddqn.sim.flight.fly` call (their
    correlation times are long next to a control period), motor and gyro noise every substep.
    """

    enabled: bool = True
    motor_rel: float = 0.02
    gyro_std_rad_s: float = 0.005
    gyro_bias_std_rad_s: float = 0.002
    gyro_bias_tau_s: float = 100.0
    wind_std_m_s: float = 0.0
    wind_tau_s: float = 2.0

    def __post_init__(self) -> None:
        for name in ("motor_rel", "gyro_std_rad_s", "gyro_bias_std_rad_s", "wind_std_m_s"):
            if getattr(self, name) < 0:
                raise QuaddqnError(f"noise: {name}: must be >= 0, got {getattr(self, name)}")
        for name in ("gyro_bias_tau_s", "wind_tau_s"):
            if not getattr(self, name) > 0:
                raise QuaddqnError(f"noise: {name}: must be > 0, got {getattr(self, name)}")

    @property
    def active(self) -> bool:
        """Whether any source draws anything."""
        return self.enabled and (
            self.motor_rel > 0
            or self.gyro_std_rad_s > 0
            or self.gyro_bias_std_rad_s > 0
            or self.wind_std_m_s > 0
        )


NOISE_OFF = NoiseConfig(enabled=False)


def reset_controller(
    n: int,
    yaws: np.ndarray,
    noise: NoiseConfig | None = None,
    rng: np.random.Generator | None = None,
) -> np.ndarray:
    """Controller states ``(n, CTRL_STATE_SIZE)`` holding headings ``yaws`` (n,) rad.

    With ``noise`` and ``rng``, the gyro bias and the wind start from their stationary
    distributions (drawn from ``rng``); otherwise at zero.
    """
    ctrl = np.zeros((n, CTRL_STATE_SIZE))
    ctrl[:, C_HEADING] = np.broadcast_to(np.asarray(yaws, dtype=np.float64), (n,))
    if noise is not None and rng is not None and noise.active:
        draws = rng.standard_normal((n, 6))
        ctrl[:, C_GYRO_BIAS : C_GYRO_BIAS + 3] = noise.gyro_bias_std_rad_s * draws[:, 0:3]
        ctrl[:, C_WIND : C_WIND + 3] = noise.wind_std_m_s * draws[:, 3:6] * WIND_AXIS_SCALE
    return ctrl


#: Standard deviation of the wind per world axis, relative to ``wind_std_m_s``.
WIND_AXIS_SCALE = np.array([1.0, 1.0, 1.0 / 3.0])


# ------------------------------------------------------------------ jitted controller


@njit(cache=True, inline="always")
def _clamp(x: float, lo: float, hi: float) -> float:
    return min(max(x, lo), hi)


@njit(cache=True, inline="always")
def _wrap(angle: float) -> float:
    return math.atan2(math.sin(angle), math.cos(angle))


#: Rotor thrusts within this fraction of the top thrust above the lowest are put on it: a
#: rotor desaturated onto zero thrust would otherwise get sqrt(rounding), ~1e-6 rad/s.
THRUST_SNAP = 1e-12


@njit(cache=True, inline="always")
def _rotor_thrust(thrust: float, t_min: float, t_max: float) -> float:
    if thrust < t_min + THRUST_SNAP * t_max:
        return t_min
    return min(thrust, t_max)


@njit(cache=True, inline="always")
def _integrate(c: np.ndarray, col: int, increment: float, ki: float, limit: float) -> None:
    # clamp the integral so that its contribution ki * integral stays within +-limit
    bound = limit / ki if ki > 0.0 else 0.0
    c[col] = _clamp(c[col] + increment, -bound, bound)


@njit(cache=True)
def control_kernel(
    s: np.ndarray,
    c: np.ndarray,
    sp0: float,
    sp1: float,
    sp2: float,
    mode: int,
    p: np.ndarray,
    k: np.ndarray,
    gyro_x: float,
    gyro_y: float,
    gyro_z: float,
    dt: float,
):
    """Motor speed commands (4 floats, rad/s) for state row ``s`` (17,) and setpoint
    ``(sp0, sp1, sp2)`` in ``mode``; updates controller row ``c`` (16,) in place. ``p``:
    :meth:`QuadParams.as_array`; ``k``: :meth:`ControllerConfig.as_array`; ``gyro_*``: white
    gyro noise this substep (rad/s), added to the true rate and the bias in ``c``."""
    g = GRAVITY_M_S2
    tilt_max = k[K_TILT_MAX]
    vx, vy, vz = s[3], s[4], s[5]

    # ---- heading setpoint and its rate
    if mode == 0:
        yaw_rate_ff = _clamp(sp1, -k[K_YAW_RATE_MAX], k[K_YAW_RATE_MAX])
        heading = _wrap(c[C_HEADING] + yaw_rate_ff * dt)
        roll_cmd = 0.0
    else:
        roll_cmd = _clamp(sp1, -tilt_max, tilt_max)
        speed_h = math.sqrt(vx * vx + vy * vy)
        if speed_h > k[K_HEADING_MIN_SPEED]:
            heading = math.atan2(vy, vx)
            yaw_rate_ff = -g * math.tan(roll_cmd) / speed_h
        else:
            heading = c[C_HEADING]
            yaw_rate_ff = 0.0
    c[C_HEADING] = heading
    ch = math.cos(heading)
    sh = math.sin(heading)

    # ---- altitude: P to a climb rate, PI on the climb rate
    climb_max = k[K_CLIMB_MAX]
    vz_sp = _clamp(k[K_ALT_KP] * (sp2 - s[2]), -climb_max, climb_max)
    e_vz = vz_sp - vz
    az_raw = k[K_CLIMB_KP] * e_vz + k[K_CLIMB_KI] * c[C_CLIMB_I]
    az = _clamp(az_raw, k[K_AZ_MIN], k[K_AZ_MAX])
    lift = g + az

    # ---- forward (and sideways) speed in the heading frame
    v_fwd = ch * vx + sh * vy
    v_side = -sh * vx + ch * vy
    e_fwd = sp0 - v_fwd
    a_fwd = k[K_SPEED_KP] * e_fwd + k[K_SPEED_KI] * c[C_SPEED_I]
    tilt_limited = False
    if mode == 0:
        e_side = -v_side
        a_side = k[K_SPEED_KP] * e_side + k[K_SPEED_KI] * c[C_SPEED_I + 1] + sp0 * yaw_rate_ff
        a_h = math.sqrt(a_fwd * a_fwd + a_side * a_side)
        a_h_max = lift * math.tan(tilt_max)
        if a_h > a_h_max:
            scale = a_h_max / a_h
            a_fwd *= scale
            a_side *= scale
            tilt_limited = True
        norm = math.sqrt(a_fwd * a_fwd + a_side * a_side + lift * lift)
        roll = -math.asin(a_side / norm)
        pitch = math.atan2(a_fwd, lift)
        force = p[P_MASS] * norm
    else:
        e_side = 0.0
        roll = roll_cmd
        pitch = math.atan2(a_fwd, lift)
        pitch_max = math.acos(min(math.cos(tilt_max) / math.cos(roll), 1.0))
        if abs(pitch) > pitch_max:
            pitch = math.copysign(pitch_max, pitch)
            tilt_limited = True
        force = p[P_MASS] * lift / (math.cos(pitch) * math.cos(roll))

    # ---- attitude setpoint: ZYX Euler (heading, pitch, roll)
    cy, sy = math.cos(0.5 * heading), math.sin(0.5 * heading)
    cp, sp_ = math.cos(0.5 * pitch), math.sin(0.5 * pitch)
    cr, sr = math.cos(0.5 * roll), math.sin(0.5 * roll)
    dw = cy * cp * cr + sy * sp_ * sr
    dx = cy * cp * sr - sy * sp_ * cr
    dy = cy * sp_ * cr + sy * cp * sr
    dz = sy * cp * cr - cy * sp_ * sr
    # body z axis of the setpoint and of the current attitude (world frame)
    zsx = 2.0 * (dx * dz + dw * dy)
    zsy = 2.0 * (dy * dz - dw * dx)
    zsz = 1.0 - 2.0 * (dx * dx + dy * dy)
    qw, qx, qy, qz = s[6], s[7], s[8], s[9]
    zcx = 2.0 * (qx * qz + qw * qy)
    zcy = 2.0 * (qy * qz - qw * qx)
    zcz = 1.0 - 2.0 * (qx * qx + qy * qy)
    thrust = max(force * (zsx * zcx + zsy * zcy + zsz * zcz), 0.0)

    # ---- attitude P on the error quaternion conj(q) (x) q_sp, heading rate fed forward
    ew = qw * dw + qx * dx + qy * dy + qz * dz
    ex = qw * dx - qx * dw - qy * dz + qz * dy
    ey = qw * dy + qx * dz - qy * dw - qz * dx
    ez = qw * dz - qx * dy + qy * dx - qz * dw
    sign = 2.0 if ew >= 0.0 else -2.0
    # world z axis in the body frame, the third row of the rotation matrix
    bzx = 2.0 * (qx * qz - qw * qy)
    bzy = 2.0 * (qy * qz + qw * qx)
    bzz = 1.0 - 2.0 * (qx * qx + qy * qy)
    rate_max = k[K_RATE_MAX]
    r_sp_x = _clamp(sign * k[K_ATT_KP] * ex + yaw_rate_ff * bzx, -rate_max, rate_max)
    r_sp_y = _clamp(sign * k[K_ATT_KP + 1] * ey + yaw_rate_ff * bzy, -rate_max, rate_max)
    yaw_max = k[K_YAW_RATE_MAX]
    r_sp_z = _clamp(sign * k[K_ATT_KP + 2] * ez + yaw_rate_ff * bzz, -yaw_max, yaw_max)

    # ---- body-rate PID (derivative on the measurement)
    mx = s[10] + c[C_GYRO_BIAS] + gyro_x
    my = s[11] + c[C_GYRO_BIAS + 1] + gyro_y
    mz = s[12] + c[C_GYRO_BIAS + 2] + gyro_z
    erx = r_sp_x - mx
    ery = r_sp_y - my
    erz = r_sp_z - mz
    alpha_x = (
        k[K_RATE_KP] * erx + k[K_RATE_KI] * c[C_RATE_I] - k[K_RATE_KD] * (mx - c[C_RATE_PREV]) / dt
    )
    alpha_y = (
        k[K_RATE_KP + 1] * ery
        + k[K_RATE_KI + 1] * c[C_RATE_I + 1]
        - k[K_RATE_KD + 1] * (my - c[C_RATE_PREV + 1]) / dt
    )
    alpha_z = (
        k[K_RATE_KP + 2] * erz
        + k[K_RATE_KI + 2] * c[C_RATE_I + 2]
        - k[K_RATE_KD + 2] * (mz - c[C_RATE_PREV + 2]) / dt
    )
    ixx, iyy, izz = p[P_IXX], p[P_IYY], p[P_IZZ]
    tau_x = ixx * alpha_x + (izz - iyy) * my * mz
    tau_y = iyy * alpha_y + (ixx - izz) * mz * mx
    tau_z = izz * alpha_z + (iyy - ixx) * mx * my

    # ---- mixer with desaturation
    kf = p[P_KF]
    t_min = kf * p[P_WMIN] * p[P_WMIN]
    t_max = kf * p[P_WMAX] * p[P_WMAX]
    a4 = 4.0 * p[P_ARM] * 0.7071067811865476
    rx = tau_x / a4
    ry = tau_y / a4
    yz = tau_z * kf / (4.0 * p[P_KM])
    base = 0.25 * thrust
    # roll/pitch parts, rotor order FL, FR, RR, RL
    q0 = rx - ry
    q1 = -rx - ry
    q2 = -rx + ry
    q3 = rx + ry
    saturated = False
    lo = min(min(q0, q1), min(q2, q3))
    hi = max(max(q0, q1), max(q2, q3))
    room = t_max - t_min
    if hi - lo > room:
        shrink = room / (hi - lo)
        q0 *= shrink
        q1 *= shrink
        q2 *= shrink
        q3 *= shrink
        lo *= shrink
        hi *= shrink
        saturated = True
    if base + hi > t_max:
        base = t_max - hi
        saturated = True
    elif base + lo < t_min:
        base = t_min - lo
        saturated = True
    a0 = base + q0
    a1 = base + q1
    a2 = base + q2
    a3 = base + q3
    # yaw parts are -yz, +yz, -yz, +yz: the largest share of yz every motor can take
    lam = 1.0
    if yz > 0.0:
        lam = min(lam, min(t_max - a1, t_max - a3, a0 - t_min, a2 - t_min) / yz)
    elif yz < 0.0:
        lam = min(lam, min(a1 - t_min, a3 - t_min, t_max - a0, t_max - a2) / -yz)
    if lam < 1.0:
        lam = max(lam, 0.0)
        saturated = True
    yz *= lam
    w0 = math.sqrt(_rotor_thrust(a0 - yz, t_min, t_max) / kf)
    w1 = math.sqrt(_rotor_thrust(a1 + yz, t_min, t_max) / kf)
    w2 = math.sqrt(_rotor_thrust(a2 - yz, t_min, t_max) / kf)
    w3 = math.sqrt(_rotor_thrust(a3 + yz, t_min, t_max) / kf)

    # ---- integrators (conditional integration) and memory
    if not tilt_limited:
        _integrate(c, C_SPEED_I, e_fwd * dt, k[K_SPEED_KI], k[K_SPEED_IMAX])
        _integrate(c, C_SPEED_I + 1, e_side * dt, k[K_SPEED_KI], k[K_SPEED_IMAX])
    if az_raw == az and not saturated:
        _integrate(c, C_CLIMB_I, e_vz * dt, k[K_CLIMB_KI], k[K_CLIMB_IMAX])
    if not saturated:
        _integrate(c, C_RATE_I, erx * dt, k[K_RATE_KI], k[K_RATE_IMAX])
        _integrate(c, C_RATE_I + 1, ery * dt, k[K_RATE_KI + 1], k[K_RATE_IMAX + 1])
        _integrate(c, C_RATE_I + 2, erz * dt, k[K_RATE_KI + 2], k[K_RATE_IMAX + 2])
    c[C_RATE_PREV] = mx
    c[C_RATE_PREV + 1] = my
    c[C_RATE_PREV + 2] = mz
    return w0, w1, w2, w3


# ------------------------------------------------------------------ NumPy reference


def _axis_quaternion(axis: int, angle: float) -> np.ndarray:
    q = np.zeros(4)
    q[0] = np.cos(angle / 2)
    q[1 + axis] = np.sin(angle / 2)
    return q


def _mix_reference(
    thrust: float, torque: np.ndarray, params: QuadParams
) -> tuple[np.ndarray, bool]:
    """Rotor thrusts (4,) N for a collective thrust and body torques, desaturated."""
    a = params.arm_m / np.sqrt(2.0)
    allocation = np.stack(
        [np.ones(4), a * ROTOR_Y_SIGN, -a * ROTOR_X_SIGN, params.k_m / params.k_f * ROTOR_YAW_SIGN]
    )
    inverse = np.linalg.inv(allocation)  # columns: collective, roll, pitch, yaw
    t_min = params.k_f * params.omega_min_rad_s**2
    t_max = params.k_f * params.omega_max_rad_s**2
    roll_pitch = inverse[:, 1:3] @ torque[0:2]
    yaw = inverse[:, 3] * torque[2]
    saturated = False
    span = np.ptp(roll_pitch)
    if span > t_max - t_min:
        roll_pitch = roll_pitch * (t_max - t_min) / span
        saturated = True
    base = inverse[0, 0] * thrust
    if base + roll_pitch.max() > t_max:
        base, saturated = t_max - roll_pitch.max(), True
    elif base + roll_pitch.min() < t_min:
        base, saturated = t_min - roll_pitch.min(), True
    rotor = base + roll_pitch
    room = np.where(yaw > 0, t_max - rotor, rotor - t_min)
    share = np.min(np.where(yaw != 0, room / np.where(yaw != 0, np.abs(yaw), 1.0), np.inf))
    share = min(share, 1.0)
    if share < 1.0:
        share, saturated = max(share, 0.0), True
    rotor = np.clip(rotor + share * yaw, t_min, t_max)
    return np.where(rotor < t_min + THRUST_SNAP * t_max, t_min, rotor), saturated


def control_reference(
    state: np.ndarray,
    ctrl: np.ndarray,
    setpoint: np.ndarray,
    mode: int,
    params: QuadParams,
    controller: ControllerConfig,
    gyro_noise: np.ndarray,
    dt_s: float,
) -> tuple[np.ndarray, np.ndarray]:
    """One controller update of one drone in plain NumPy (rotation matrices, quaternion
    products): the reference :func:`control_kernel` is tested against.

    Returns the motor speed commands (4,) rad/s and the new controller row (16,).
    """
    k = controller
    g = GRAVITY_M_S2
    c = np.array(ctrl, dtype=np.float64)
    s = np.asarray(state, dtype=np.float64)
    v = s[VEL]
    forward, cmd, altitude = setpoint
    if mode == MODE_YAW_RATE:
        yaw_rate = np.clip(cmd, -k.yaw_rate_max_rad_s, k.yaw_rate_max_rad_s)
        heading = np.arctan2(
            np.sin(c[C_HEADING] + yaw_rate * dt_s), np.cos(c[C_HEADING] + yaw_rate * dt_s)
        )
        roll = 0.0
    else:
        roll = np.clip(cmd, -k.tilt_max_rad, k.tilt_max_rad)
        speed = np.linalg.norm(v[0:2])
        if speed > k.heading_min_speed_m_s:
            heading, yaw_rate = np.arctan2(v[1], v[0]), -g * np.tan(roll) / speed
        else:
            heading, yaw_rate = c[C_HEADING], 0.0
    c[C_HEADING] = heading
    to_heading = np.array([[np.cos(heading), np.sin(heading)], [-np.sin(heading), np.cos(heading)]])

    climb_sp = np.clip(k.altitude_kp * (altitude - s[2]), -k.climb_max_m_s, k.climb_max_m_s)
    e_climb = climb_sp - v[2]
    az_raw = k.climb_kp * e_climb + k.climb_ki * c[C_CLIMB_I]
    az = np.clip(az_raw, k.vertical_accel_min_m_s2, k.vertical_accel_max_m_s2)
    lift = g + az

    v_heading = to_heading @ v[0:2]
    e_speed = np.array([forward, 0.0]) - v_heading
    accel = k.speed_kp * e_speed + k.speed_ki * c[C_SPEED_I : C_SPEED_I + 2]
    tilt_limited = False
    if mode == MODE_YAW_RATE:
        accel[1] += forward * yaw_rate
        limit = lift * np.tan(k.tilt_max_rad)
        if np.linalg.norm(accel) > limit:
            accel *= limit / np.linalg.norm(accel)
            tilt_limited = True
        thrust_vector = np.array([accel[0], accel[1], lift])
        direction = thrust_vector / np.linalg.norm(thrust_vector)
        roll, pitch = -np.arcsin(direction[1]), np.arctan2(direction[0], direction[2])
        force = params.mass_kg * np.linalg.norm(thrust_vector)
    else:
        e_speed[1] = 0.0
        pitch = np.arctan2(accel[0], lift)
        pitch_max = np.arccos(min(np.cos(k.tilt_max_rad) / np.cos(roll), 1.0))
        if abs(pitch) > pitch_max:
            pitch, tilt_limited = np.sign(pitch) * pitch_max, True
        force = params.mass_kg * lift / (np.cos(pitch) * np.cos(roll))

    q = s[QUAT]
    q_sp = quat_multiply(
        quat_multiply(_axis_quaternion(2, heading), _axis_quaternion(1, pitch)),
        _axis_quaternion(0, roll),
    )
    rot, rot_sp = rotation_matrices(q), rotation_matrices(q_sp)
    thrust = max(force * rot_sp[:, 2] @ rot[:, 2], 0.0)
    q_err = quat_multiply(q * np.array([1.0, -1.0, -1.0, -1.0]), q_sp)
    q_err = q_err if q_err[0] >= 0 else -q_err
    rate_sp = 2.0 * np.asarray(k.attitude_kp) * q_err[1:4] + yaw_rate * rot.T[:, 2]
    rate_max = np.array([k.rate_max_rad_s, k.rate_max_rad_s, k.yaw_rate_max_rad_s])
    rate_sp = np.clip(rate_sp, -rate_max, rate_max)

    measured = s[RATE] + c[C_GYRO_BIAS : C_GYRO_BIAS + 3] + gyro_noise
    e_rate = rate_sp - measured
    alpha = (
        np.asarray(k.rate_kp) * e_rate
        + np.asarray(k.rate_ki) * c[C_RATE_I : C_RATE_I + 3]
        - np.asarray(k.rate_kd) * (measured - c[C_RATE_PREV : C_RATE_PREV + 3]) / dt_s
    )
    inertia = np.diag(params.inertia)
    torque = inertia @ alpha + np.cross(measured, inertia @ measured)
    rotor_thrust, saturated = _mix_reference(thrust, torque, params)

    def integrate(cols: slice, increment: np.ndarray, ki, limit) -> None:
        ki, limit = np.asarray(ki, dtype=float), np.asarray(limit, dtype=float)
        bound = np.where(ki > 0, limit / np.where(ki > 0, ki, 1.0), 0.0)
        c[cols] = np.clip(c[cols] + increment, -bound, bound)

    if not tilt_limited:
        integrate(slice(C_SPEED_I, C_SPEED_I + 2), e_speed * dt_s, k.speed_ki, k.speed_i_max_m_s2)
    if az_raw == az and not saturated:
        integrate(slice(C_CLIMB_I, C_CLIMB_I + 1), e_climb * dt_s, k.climb_ki, k.climb_i_max_m_s2)
    if not saturated:
        integrate(slice(C_RATE_I, C_RATE_I + 3), e_rate * dt_s, k.rate_ki, k.rate_i_max_rad_s2)
    c[C_RATE_PREV : C_RATE_PREV + 3] = measured
    return np.sqrt(rotor_thrust / params.k_f), c
