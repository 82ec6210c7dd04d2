"""Rigid-body quadcopter against analytic values and the NumPy reference substep."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from quaddqn.errors import QuaddqnError
from quaddqn.sim import dynamics as D

G = D.GRAVITY_M_S2
DT = 0.002
STILL = dict(drag_lin=(0.0, 0.0, 0.0), drag_quad=(0.0, 0.0, 0.0))


@pytest.mark.parametrize("params", [D.GENERIC, D.CRAZYFLIE], ids=["generic", "crazyflie"])
def test_hover_trim_carries_the_weight(params):
    omega = params.hover_omega_rad_s
    assert 4 * params.k_f * omega**2 == pytest.approx(params.mass_kg * G, rel=1e-12)
    state = D.hover_state(3, np.array([[1.0, 2.0, 1.5]]), np.array([0.0, 1.0, -2.5]), params)
    start = state.copy()
    D.step(state, np.full((3, 4), omega), params, DT, n_substeps=1000)  # 2 s open loop
    np.testing.assert_allclose(state[:, D.POS], start[:, D.POS], atol=1e-9)
    np.testing.assert_allclose(state[:, D.VEL], 0.0, atol=1e-9)
    np.testing.assert_allclose(state[:, D.QUAT], start[:, D.QUAT], atol=1e-12)


def test_presets_match_their_sources():
    # AirSim generic quad: 4.179 N and 0.0556 N m a rotor at 6396.667 rpm
    omega_max = 6396.667 / 60 * 2 * math.pi
    assert D.GENERIC.k_f * omega_max**2 == pytest.approx(4.179446268, rel=1e-6)
    assert D.GENERIC.k_m * omega_max**2 == pytest.approx(0.055562, rel=1e-4)
    # Crazyflie: hover at about 14,500 rpm (Forster 2015), thrust-to-weight 2.25
    assert D.CRAZYFLIE.hover_omega_rad_s * 60 / (2 * math.pi) == pytest.approx(14477, rel=1e-3)
    assert D.CRAZYFLIE.max_thrust_n / (D.CRAZYFLIE.mass_kg * G) == pytest.approx(2.25, rel=1e-3)


def test_free_fall_at_g_with_motors_off():
    params = dataclasses.replace(D.GENERIC, **STILL)
    state = D.hover_state(1, np.array([0.0, 0.0, 100.0]), np.zeros(1), params)
    state[:, D.MOTOR] = 0.0
    n = 500
    D.step(state, np.zeros((1, 4)), params, DT, n_substeps=n)
    t = n * DT
    assert state[0, 5] == pytest.approx(-G * t, rel=1e-12)
    # semi-implicit Euler: z_n = z_0 - g dt^2 n (n + 1) / 2, within g dt t / 2 of the parabola
    assert state[0, 2] == pytest.approx(100.0 - G * DT**2 * n * (n + 1) / 2, rel=1e-12)
    assert abs(state[0, 2] - (100.0 - 0.5 * G * t**2)) <= 0.5 * G * DT * t + 1e-12
    np.testing.assert_allclose(state[0, [0, 1, 3, 4]], 0.0, atol=1e-15)


def test_falling_with_drag_reaches_terminal_speed():
    params = D.GENERIC
    state = D.hover_state(1, np.array([0.0, 0.0, 1000.0]), np.zeros(1), params)
    state[:, D.MOTOR] = 0.0
    D.step(state, np.zeros((1, 4)), params, DT, n_substeps=10_000)  # 20 s
    lin, quad = params.drag_lin[2], params.drag_quad[2]
    terminal = (-lin + math.sqrt(lin**2 + 4 * quad * params.mass_kg * G)) / (2 * quad)
    assert -state[0, 5] == pytest.approx(terminal, rel=1e-6)


def test_motor_lag_is_exact_first_order():
    params = dataclasses.replace(D.GENERIC, **STILL)
    state = D.hover_state(1, np.zeros(3), np.zeros(1), params)
    w0, w1 = params.hover_omega_rad_s, 600.0
    for n in (1, 3, 10):
        s = state.copy()
        D.step(s, np.full((1, 4), w1), params, DT, n_substeps=n)
        expected = w1 + (w0 - w1) * math.exp(-n * DT / params.motor_tau_s)
        np.testing.assert_allclose(s[0, D.MOTOR], expected, rtol=1e-12)


def test_collective_thrust_accelerates_upwards():
    params = dataclasses.replace(D.GENERIC, **STILL)
    state = D.hover_state(1, np.zeros(3), np.zeros(1), params)
    omega = 600.0
    state[:, D.MOTOR] = omega
    D.step(state, np.full((1, 4), omega), params, DT)
    accel = 4 * params.k_f * omega**2 / params.mass_kg - G
    assert state[0, 5] == pytest.approx(accel * DT, rel=1e-12)


def test_rotor_layout_gives_the_documented_torques():
    params = dataclasses.replace(D.GENERIC, **STILL)
    a = params.arm_m / math.sqrt(2)
    hover = params.hover_omega_rad_s
    cases = {
        # rotor speeds: which body axis accelerates, with which torque
        "roll": ([hover + 20, hover, hover, hover + 20], 0),  # left side up: +x
        "pitch": ([hover, hover, hover + 20, hover + 20], 1),  # rear up, nose down: +y
        "yaw": ([hover, hover + 20, hover, hover + 20], 2),  # clockwise rotors faster: +z
    }
    for omegas, axis in cases.values():
        omegas = np.array(omegas, dtype=float)
        t = params.k_f * omegas**2
        torque = [
            a * (t[0] - t[1] - t[2] + t[3]),
            a * (-t[0] - t[1] + t[2] + t[3]),
            params.k_m * np.dot(D.ROTOR_YAW_SIGN, omegas**2),
        ][axis]
        state = D.hover_state(1, np.zeros(3), np.zeros(1), params)
        state[:, D.MOTOR] = omegas
        D.step(state, omegas[None, :], params, DT)
        rates = state[0, D.RATE]
        assert torque > 0
        assert rates[axis] == pytest.approx(torque / params.inertia[axis] * DT, rel=1e-12)
        np.testing.assert_allclose(np.delete(rates, axis), 0.0, atol=1e-12)


def test_quaternion_follows_a_constant_body_rate():
    params = dataclasses.replace(D.GENERIC, **STILL)
    state = D.hover_state(1, np.zeros(3), np.array([0.3]), params)
    state[:, D.MOTOR] = 0.0
    rate = 1.7  # rad/s about body z, a principal axis: no gyroscopic coupling
    state[0, 12] = rate
    n = 1000
    D.step(state, np.zeros((1, 4)), params, DT, n_substeps=n)
    expected = math.atan2(math.sin(0.3 + rate * n * DT), math.cos(0.3 + rate * n * DT))
    assert D.yaw_of(state[0, D.QUAT]) == pytest.approx(expected, abs=1e-10)
    assert np.linalg.norm(state[0, D.QUAT]) == pytest.approx(1.0, abs=1e-14)


def _random_states(rng: np.random.Generator, n: int, params: D.QuadParams) -> np.ndarray:
    state = D.hover_state(n, rng.uniform(-5, 5, (n, 3)), rng.uniform(-3, 3, n), params)
    state[:, D.VEL] = rng.normal(0.0, 2.0, (n, 3))
    state[:, D.RATE] = rng.normal(0.0, 1.0, (n, 3))
    q = state[:, D.QUAT] + rng.normal(0.0, 0.2, (n, 4))
    state[:, D.QUAT] = q / np.linalg.norm(q, axis=1, keepdims=True)
    state[:, D.MOTOR] *= rng.uniform(0.5, 1.2, (n, 4))
    return state


@pytest.mark.parametrize("params", [D.GENERIC, D.CRAZYFLIE], ids=["generic", "crazyflie"])
def test_kernel_matches_numpy_reference(params):
    rng = np.random.default_rng(7)
    n = 32
    state = _random_states(rng, n, params)
    cmd = params.hover_omega_rad_s * rng.uniform(0.3, 1.3, (n, 4))
    wind = rng.normal(0.0, 2.0, (n, 3))
    expected = np.array([D.step_reference(state[i], cmd[i], params, DT, wind[i]) for i in range(n)])
    D.step(state, cmd, params, DT, wind=wind)
    np.testing.assert_allclose(state, expected, rtol=0, atol=1e-9)


def test_rotation_matrices_and_yaw():
    yaws = np.array([0.0, 0.5, -2.0, math.pi])
    q = D.yaw_quaternion(yaws)
    rot = D.rotation_matrices(q)
    np.testing.assert_allclose(rot[:, :2, 0], np.column_stack([np.cos(yaws), np.sin(yaws)]))
    np.testing.assert_allclose(D.yaw_of(q), np.arctan2(np.sin(yaws), np.cos(yaws)), atol=1e-12)
    np.testing.assert_allclose(
        rot @ rot.transpose(0, 2, 1), np.broadcast_to(np.eye(3), rot.shape), atol=1e-15
    )


def test_invalid_params_raise_project_error():
    with pytest.raises(QuaddqnError, match="mass_kg"):
        dataclasses.replace(D.GENERIC, mass_kg=0.0)
    with pytest.raises(QuaddqnError, match="omega_max_rad_s"):
        dataclasses.replace(D.GENERIC, omega_max_rad_s=100.0)
