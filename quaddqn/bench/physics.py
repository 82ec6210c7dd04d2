"""``quaddqn bench physics``: drone-substeps per second of :func:`quaddqn.sim.flight.fly`.

Each drone flies its own randomised layout of an arena zone (collision against its boxes,
cylinders and walls every substep) at 2 m/s under random yaw-rate commands of up to 45 deg/s,
changed every control period, with controller noise on: the work of the env's physics. A drone
that collides is put back at its start between calls. Only the ``fly`` calls are timed; the
figure counts the substeps actually integrated. The plain NumPy reference
(:func:`quaddqn.sim.flight.fly_reference`) is timed in the same run as the yardstick.
"""

from __future__ import annotations

import math
import time

import numpy as np

from quaddqn import arena as arenas
from quaddqn.bench import numba_threads
from quaddqn.errors import QuaddqnError
from quaddqn.sim import control, dynamics, flight
from quaddqn.sim.scene import SceneBatch

MAX_YAW_RATE_RAD_S = math.radians(45.0)
SPEED_M_S = 2.0
REFERENCE_DRONES = 2


def _setup(zone: arenas.Zone, n: int, rng: np.random.Generator):
    episodes = [arenas.sample_episode(zone, rng) for _ in range(n)]
    batch = SceneBatch.of([e.scene for e in episodes])
    starts = np.array([e.start for e in episodes])
    yaws = np.array([e.start_yaw_rad for e in episodes])
    return batch, starts, yaws


def run(
    drones: int = 1024,
    seconds: float = 2.0,
    arena: str = "blocks",
    zone: str | None = None,
    physics_hz: float = 500.0,
    control_period_s: float = 0.1,
    seed: int = 0,
) -> dict:
    """Fly ``drones`` drones for ``seconds`` of simulated time; returns the figures.

    ``substeps_per_s`` (drone-substeps per wall-clock second, all threads),
    ``substeps_per_s_per_thread``, ``threads``, ``reference_substeps_per_s`` (the NumPy
    reference on one thread), ``speedup`` (their ratio), and the run's shape.
    """
    if drones < 1 or not seconds > 0 or not physics_hz > 0 or not control_period_s > 0:
        raise QuaddqnError("bench physics: --drones and --seconds: must be > 0")
    loaded = arenas.load(arena)
    chosen = loaded.zone(zone)
    rng = np.random.default_rng(seed)
    params, controller, noise = dynamics.GENERIC, control.DEFAULT_CONTROLLER, control.NoiseConfig()
    substeps = max(1, round(physics_hz * control_period_s))
    dt = control_period_s / substeps
    calls = max(1, round(seconds / control_period_s))

    batch, starts, yaws = _setup(chosen, drones, rng)
    world = np.arange(drones, dtype=np.int64)
    state = dynamics.hover_state(drones, starts, yaws, params)
    ctrl = control.reset_controller(drones, yaws, noise, rng)
    setpoints = np.column_stack([np.full(drones, SPEED_M_S), np.zeros(drones), starts[:, 2]])

    def call(n_substeps: int) -> flight.Contact:
        return flight.fly(
            batch, world, state, ctrl, setpoints, control.MODE_YAW_RATE, params, controller,
            noise, rng, n_substeps, dt,
        )  # fmt: skip

    call(1)  # compile (or load the cache) outside the timing
    elapsed, integrated, collisions = 0.0, 0, 0
    for _ in range(calls):
        setpoints[:, 1] = rng.uniform(-MAX_YAW_RATE_RAD_S, MAX_YAW_RATE_RAD_S, drones)
        begin = time.perf_counter()
        contact = call(substeps)
        elapsed += time.perf_counter() - begin
        integrated += int(np.where(contact.hit, contact.substep + 1, substeps).sum())
        hit = np.flatnonzero(contact.hit)
        collisions += len(hit)
        if len(hit):
            state[hit] = dynamics.hover_state(len(hit), starts[hit], yaws[hit], params)
            ctrl[hit] = control.reset_controller(len(hit), yaws[hit], noise, rng)

    n_ref = min(REFERENCE_DRONES, drones)
    ref_state, ref_ctrl = state[:n_ref].copy(), ctrl[:n_ref].copy()
    begin = time.perf_counter()
    flight.fly_reference(
        batch, world[:n_ref], ref_state, ref_ctrl, setpoints[:n_ref], control.MODE_YAW_RATE,
        params, controller, noise, rng, substeps, dt,
    )  # fmt: skip
    reference = n_ref * substeps / (time.perf_counter() - begin)

    threads = numba_threads()
    rate = integrated / elapsed
    return {
        "substeps_per_s": rate,
        "substeps_per_s_per_thread": rate / threads,
        "threads": threads,
        "reference_substeps_per_s": reference,
        "speedup": rate / reference,
        "drones": drones,
        "substeps_per_call": substeps,
        "calls": calls,
        "collisions": collisions,
        "arena": loaded.name,
        "zone": chosen.name,
    }
