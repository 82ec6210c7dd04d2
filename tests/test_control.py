"""The cascaded flight controller: step responses, tracking, noise, determinism, reference."""

from __future__ import annotations

import dataclasses
import math

import numba
import numpy as np
import pytest

from quaddqn.errors import QuaddqnError
from quaddqn.sim import control as C
from quaddqn.sim import dynamics as D
from quaddqn.sim import flight as F
from quaddqn.sim.scene import Scene, SceneBatch

G = D.GRAVITY_M_S2
DT = 0.002
OPEN = SceneBatch.of([Scene(np.array([[-1e4, -1e4, 0.0], [1e4, 1e4, 1e3]]))])


@pytest.fixture
def one_thread():
    """Run on one Numba thread: many short calls on a shared machine pay for thread wake-ups."""
    before = numba.get_num_threads()
    numba.set_num_threads(1)
    yield
    numba.set_num_threads(before)


def _fly(
    setpoint,
    seconds,
    mode=C.MODE_YAW_RATE,
    n=1,
    period_s=0.01,
    params=D.GENERIC,
    controller=C.DEFAULT_CONTROLLER,
    noise=C.NOISE_OFF,
    seed=0,
    altitude=1.5,
    ctrl=None,
):
    """Fly ``n`` drones from hover at ``altitude``; the states (steps, n, 17) after each period."""
    state = D.hover_state(n, np.array([0.0, 0.0, altitude]), np.zeros(n), params)
    rng = np.random.default_rng(seed)
    if ctrl is None:
        ctrl = C.reset_controller(n, np.zeros(n), noise, rng)
    setpoints = np.tile(np.asarray(setpoint, dtype=float), (n, 1))
    substeps = round(period_s / DT)
    world = np.zeros(n, dtype=np.int64)
    trace = []
    for _ in range(round(seconds / period_s)):
        contact = F.fly(
            OPEN, world, state, ctrl, setpoints, mode, params, controller, noise, rng, substeps, DT
        )
        assert not contact.hit.any()
        trace.append(state.copy())
    return np.array(trace)


def _times(trace, period_s=0.01):
    return (np.arange(len(trace)) + 1) * period_s


@pytest.mark.parametrize("params", [D.GENERIC, D.CRAZYFLIE], ids=["generic", "crazyflie"])
def test_hover_is_a_fixed_point(params):
    trace = _fly((0.0, 0.0, 1.5), 2.0, params=params)
    np.testing.assert_allclose(trace[-1, 0, D.POS], [0.0, 0.0, 1.5], atol=1e-12)
    np.testing.assert_allclose(trace[-1, 0, D.MOTOR], params.hover_omega_rad_s, rtol=1e-12)


def test_forward_speed_step_within_documented_bounds():
    target = 2.0
    trace = _fly((target, 0.0, 1.5), 8.0)
    t, speed = _times(trace), trace[:, 0, 3]
    rise = t[np.argmax(speed >= 0.9 * target)]
    outside = np.flatnonzero(np.abs(speed - target) > 0.05 * target)
    settle = t[outside[-1] + 1]
    assert rise <= C.SPEED_RISE_S
    assert settle <= C.SPEED_SETTLE_S
    assert speed.max() <= (1 + C.SPEED_OVERSHOOT) * target
    assert speed[-1] == pytest.approx(target, rel=0.01)
    np.testing.assert_allclose(trace[:, 0, 4], 0.0, atol=1e-9)  # no sideways drift
    assert np.abs(trace[:, 0, 2] - 1.5).max() < 0.03  # altitude held through the pitch-over


@pytest.mark.parametrize("yaw_rate_deg_s", [5.0, -10.0, 45.0, -45.0])
def test_yaw_rate_tracked_in_steady_state(yaw_rate_deg_s):
    rate = math.radians(yaw_rate_deg_s)
    trace = _fly((2.0, rate, 1.5), 6.0)
    t = _times(trace)
    late = t > 3.0
    yaw = np.unwrap(D.yaw_of(trace[:, 0, D.QUAT]))
    measured = np.polyfit(t[late], yaw[late], 1)[0]
    assert measured == pytest.approx(rate, rel=0.05)
    # the drone faces its direction of flight and keeps its speed
    course = np.unwrap(np.arctan2(trace[:, 0, 4], trace[:, 0, 3]))
    assert np.abs(course[late] - yaw[late]).max() < math.radians(1.0)
    speed = np.hypot(trace[late, 0, 3], trace[late, 0, 4])
    np.testing.assert_allclose(speed, 2.0, rtol=0.02)


@pytest.mark.parametrize("roll_deg", [10.0, -20.0])
def test_roll_gives_lateral_acceleration_g_tan_roll(roll_deg):
    roll = math.radians(roll_deg)
    trace = _fly((2.0, roll, 1.5), 5.0, mode=C.MODE_ROLL)
    t = _times(trace)
    late = t > 3.0
    v = trace[:, 0, D.VEL]
    accel = np.gradient(v, 0.01, axis=0)[late]
    vh = v[late, 0:2]
    # acceleration to the left of the velocity: positive roll banks right
    left = (vh[:, 0] * accel[:, 1] - vh[:, 1] * accel[:, 0]) / np.linalg.norm(vh, axis=1)
    np.testing.assert_allclose(left, -G * math.tan(roll), rtol=0.02)
    yaw = np.unwrap(D.yaw_of(trace[:, 0, D.QUAT]))
    turn_rate = np.polyfit(t[late], yaw[late], 1)[0]
    assert turn_rate == pytest.approx(-G * math.tan(roll) / 2.0, rel=0.03)
    np.testing.assert_allclose(np.linalg.norm(vh, axis=1), 2.0, rtol=0.02)


def test_heading_hold_corrects_crosswind_drift():
    ctrl = C.reset_controller(1, np.zeros(1))
    ctrl[0, C.C_WIND : C.C_WIND + 3] = (0.0, 3.0, 0.0)  # steady crosswind from the south
    trace = _fly((2.0, 0.0, 1.5), 15.0, ctrl=ctrl)
    assert abs(trace[-1, 0, 4]) < 0.01  # sideways speed trimmed out by the integrator
    assert abs(D.yaw_of(trace[-1, 0, D.QUAT])) < math.radians(0.5)
    assert trace[-1, 0, 3] == pytest.approx(2.0, rel=0.01)


def test_altitude_step_respects_climb_limit_without_windup():
    trace = _fly((0.0, 0.0, 6.5), 8.0)
    climb = trace[:, 0, 5]
    assert climb.max() <= C.DEFAULT_CONTROLLER.climb_max_m_s * 1.02
    z = trace[:, 0, 2]
    assert z.max() < 6.5 + 0.1
    assert z[-1] == pytest.approx(6.5, abs=0.01)


def test_tilt_and_rates_stay_within_limits_on_a_hard_command():
    cfg = C.DEFAULT_CONTROLLER
    trace = _fly((15.0, math.radians(90.0), 1.5), 6.0)
    rot = D.rotation_matrices(trace[:, 0, D.QUAT])
    tilt = np.arccos(np.clip(rot[:, 2, 2], -1, 1))
    assert tilt.max() <= cfg.tilt_max_rad + math.radians(2.0)
    assert np.abs(trace[:, 0, 10:12]).max() <= cfg.rate_max_rad_s * 1.05
    assert np.abs(trace[:, 0, 2] - 1.5).max() < 0.25
    assert np.all(trace[:, 0, D.MOTOR] <= D.GENERIC.omega_max_rad_s + 1e-9)


def test_ten_minutes_of_noisy_flight_hold_altitude(one_thread):
    noise = C.NoiseConfig(wind_std_m_s=1.0)
    n = 4
    trace = _fly((2.0, math.radians(10.0), 1.5), 600.0, n=n, period_s=0.5, noise=noise, seed=3)
    assert np.isfinite(trace).all()
    assert np.abs(trace[:, :, 2] - 1.5).max() < 0.05
    speed = np.linalg.norm(trace[:, :, D.VEL], axis=2)
    assert speed.max() < 3.0
    np.testing.assert_allclose(np.linalg.norm(trace[:, :, D.QUAT], axis=2), 1.0, atol=1e-12)
    # and the noise is real: the drones' paths differ
    assert np.ptp(trace[-1, :, 0]) > 0.1


def _random_setup(rng: np.random.Generator, n: int):
    state = D.hover_state(n, rng.uniform(-2, 2, (n, 3)) + [0.0, 0.0, 2.0], rng.uniform(-3, 3, n))
    state[:, D.VEL] = rng.normal(0, 1.0, (n, 3))
    state[:, D.RATE] = rng.normal(0, 0.5, (n, 3))
    q = state[:, D.QUAT] + rng.normal(0, 0.1, (n, 4))
    state[:, D.QUAT] = q / np.linalg.norm(q, axis=1, keepdims=True)
    state[:, D.MOTOR] *= rng.uniform(0.8, 1.2, (n, 4))
    noise = C.NoiseConfig(wind_std_m_s=1.0)
    ctrl = C.reset_controller(n, rng.uniform(-3, 3, n), noise, rng)
    ctrl[:, C.C_SPEED_I : C.C_RATE_PREV + 3] = rng.normal(0, 0.1, (n, 9))
    setpoints = np.column_stack(
        [rng.uniform(0, 3, n), rng.uniform(-0.5, 0.5, n), rng.uniform(1, 3, n)]
    )
    return state, ctrl, setpoints, noise


@pytest.mark.parametrize("mode", [C.MODE_YAW_RATE, C.MODE_ROLL])
def test_one_substep_matches_numpy_reference(mode):
    rng = np.random.default_rng(21)
    n = 16
    state, ctrl, setpoints, noise = _random_setup(rng, n)
    world = np.zeros(n, dtype=np.int64)
    s1, c1, s2, c2 = state.copy(), ctrl.copy(), state.copy(), ctrl.copy()
    args = (setpoints, mode, D.GENERIC, C.DEFAULT_CONTROLLER, noise)
    F.fly(OPEN, world, s1, c1, *args, np.random.default_rng(2), 1, DT)
    F.fly_reference(OPEN, world, s2, c2, *args, np.random.default_rng(2), 1, DT)
    np.testing.assert_allclose(s1, s2, rtol=0, atol=1e-9)
    np.testing.assert_allclose(c1, c2, rtol=0, atol=1e-9)
    assert not np.array_equal(s1, state)


def test_mixer_saturation_matches_numpy_reference():
    # hard commands from tilted, spinning states drive the mixer into saturation
    rng = np.random.default_rng(5)
    n = 16
    state, ctrl, _, _ = _random_setup(rng, n)
    state[:, D.RATE] = rng.normal(0, 4.0, (n, 3))
    setpoints = np.column_stack([np.full(n, 15.0), np.full(n, 3.0), np.full(n, 8.0)])
    controller = dataclasses.replace(C.DEFAULT_CONTROLLER, rate_kp=(400.0, 400.0, 200.0))
    world = np.zeros(n, dtype=np.int64)
    s1, c1, s2, c2 = state.copy(), ctrl.copy(), state.copy(), ctrl.copy()
    args = (setpoints, C.MODE_YAW_RATE, D.GENERIC, controller, C.NOISE_OFF)
    F.fly(OPEN, world, s1, c1, *args, np.random.default_rng(2), 1, DT)
    F.fly_reference(OPEN, world, s2, c2, *args, np.random.default_rng(2), 1, DT)
    np.testing.assert_allclose(s1, s2, rtol=0, atol=1e-9)
    np.testing.assert_allclose(c1, c2, rtol=0, atol=1e-9)
    # some motors were commanded to a limit (the state's motors moved towards 0 or max)
    top = D.GENERIC.omega_max_rad_s
    decay = math.exp(-DT / D.GENERIC.motor_tau_s)
    commands = (s1[:, D.MOTOR] - state[:, D.MOTOR] * decay) / (1 - decay)
    assert np.isclose(commands, top).any() and np.isclose(commands, 0.0, atol=1e-6).any()


def _rollout(seed: int, n: int = 16):
    rng = np.random.default_rng(seed)
    state, ctrl, setpoints, noise = _random_setup(np.random.default_rng(99), n)
    world = np.zeros(n, dtype=np.int64)
    for _ in range(5):
        F.fly(OPEN, world, state, ctrl, setpoints, C.MODE_YAW_RATE, D.GENERIC,
              C.DEFAULT_CONTROLLER, noise, rng, 50, DT)  # fmt: skip
    return state, ctrl


def test_same_seed_same_rollout_on_one_and_two_threads():
    if numba.config.NUMBA_NUM_THREADS < 2:
        pytest.skip("NUMBA_NUM_THREADS=1: Numba has no second thread to compare with")
    before = numba.get_num_threads()
    try:
        numba.set_num_threads(1)
        one = _rollout(8)
        again = _rollout(8)
        numba.set_num_threads(2)
        assert numba.get_num_threads() == 2
        two = _rollout(8)
    finally:
        numba.set_num_threads(before)
    for a, b, c in zip(one, again, two, strict=True):
        np.testing.assert_array_equal(a, b)
        np.testing.assert_array_equal(a, c)
    other = _rollout(9)
    assert not np.array_equal(one[0], other[0])


def test_inactive_drones_are_left_alone():
    rng = np.random.default_rng(0)
    state, ctrl, setpoints, noise = _random_setup(rng, 4)
    active = np.array([True, False, True, False])
    s, c = state.copy(), ctrl.copy()
    F.fly(OPEN, np.zeros(4, np.int64), s, c, setpoints, C.MODE_ROLL, D.GENERIC,
          C.DEFAULT_CONTROLLER, noise, rng, 10, DT, active)  # fmt: skip
    np.testing.assert_array_equal(s[~active], state[~active])
    np.testing.assert_array_equal(c[~active], ctrl[~active])
    assert not np.array_equal(s[active], state[active])


def test_noise_switches_and_stationary_start():
    assert not C.NoiseConfig(enabled=False).active
    assert not C.NoiseConfig(motor_rel=0, gyro_std_rad_s=0, gyro_bias_std_rad_s=0).active
    noise = C.NoiseConfig(wind_std_m_s=2.0)
    ctrl = C.reset_controller(20_000, np.zeros(20_000), noise, np.random.default_rng(0))
    bias = ctrl[:, C.C_GYRO_BIAS : C.C_GYRO_BIAS + 3]
    wind = ctrl[:, C.C_WIND : C.C_WIND + 3]
    np.testing.assert_allclose(bias.std(axis=0), noise.gyro_bias_std_rad_s, rtol=0.03)
    np.testing.assert_allclose(wind.std(axis=0), [2.0, 2.0, 2.0 / 3.0], rtol=0.03)
    quiet = C.reset_controller(3, np.array([0.1, 0.2, 0.3]))
    np.testing.assert_array_equal(quiet[:, C.C_HEADING], [0.1, 0.2, 0.3])
    assert not quiet[:, 1:].any()
    with pytest.raises(QuaddqnError, match="wind_tau_s"):
        C.NoiseConfig(wind_tau_s=0.0)
    with pytest.raises(QuaddqnError, match="tilt_max_rad"):
        C.ControllerConfig(tilt_max_rad=2.0)


def test_wind_follows_its_stationary_law_across_calls(one_thread):
    noise = C.NoiseConfig(wind_std_m_s=1.5, wind_tau_s=1.0, motor_rel=0.0, gyro_std_rad_s=0.0)
    n = 2000
    state = D.hover_state(n, np.array([0.0, 0.0, 50.0]), np.zeros(n))
    ctrl = C.reset_controller(n, np.zeros(n))  # wind starts at zero
    rng = np.random.default_rng(1)
    for _ in range(25):  # 5 s = 5 correlation times
        F.fly(OPEN, np.zeros(n, np.int64), state, ctrl, np.tile([0.0, 0.0, 50.0], (n, 1)),
              C.MODE_YAW_RATE, D.GENERIC, C.DEFAULT_CONTROLLER, noise, rng, 100, DT)  # fmt: skip
    wind = ctrl[:, C.C_WIND : C.C_WIND + 3]
    expected = 1.5 * np.sqrt(1 - np.exp(-2 * 5.0)) * C.WIND_AXIS_SCALE
    np.testing.assert_allclose(wind.std(axis=0), expected, rtol=0.06)


def test_bench_physics_reports_its_figures():
    from quaddqn.bench.physics import run

    result = run(drones=4, seconds=0.2, arena="wobbles", zone="A")
    assert result["threads"] >= 1 and result["calls"] == 2
    assert result["substeps_per_s"] > 0 and result["reference_substeps_per_s"] > 0
    assert result["substeps_per_s_per_thread"] * result["threads"] == pytest.approx(
        result["substeps_per_s"]
    )
