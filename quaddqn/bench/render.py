"""``quaddqn bench render``: depth frames per second of the ray caster (:mod:`quaddqn.sim.raycast`).

Poses are random positions in the zone, 0.3 m clear of every obstacle, any yaw, roll and pitch
up to 10 deg: the attitudes of a flying drone. Each figure is the best of a few timing windows
(wall clock), taken in interleaved rounds, so that other load on a shared machine costs it as
little as possible; compare figures only within one run. The brute-force NumPy reference is
timed in the same run as the yardstick.

The obstacle scaling renders random forests of boxes and cylinders (footprints 0.3 to 1.2 m,
random yaw and height) with 50 and with 500 obstacles: at equal density (the 500 stand on ten
times the zone's floor area, so every frame sees a similar scene) and in the zone's own footprint
(ten times denser, so most rays end on an obstacle rather than a wall).
"""

from __future__ import annotations

import math
import os
import time

import numba
import numpy as np

from quaddqn import arena as arenas
from quaddqn.bench import numba_threads
from quaddqn.errors import QuaddqnError
from quaddqn.sim.raycast import Camera, DepthRenderer, render_reference
from quaddqn.sim.scene import Scene, SceneBatch, distance_to_obstacles

CLEARANCE_M = 0.3
MAX_TILT_DEG = 10.0
FEW, MANY = 50, 500


def sample_poses(scene: Scene, n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """``n`` positions ``(n, 3)`` clear of obstacles and attitudes ``(n, 4)`` (w, x, y, z)."""
    lo, hi = scene.bounds
    margin = np.minimum(0.5, (hi - lo) / 4)
    positions = []
    for _ in range(1000 * n):
        p = rng.uniform(lo + margin, hi - margin)
        if distance_to_obstacles(scene, p) > CLEARANCE_M:
            positions.append(p)
            if len(positions) == n:
                break
    else:
        raise QuaddqnError(f"bench render: no room for {n} camera poses in this zone")
    roll, pitch = np.radians(rng.uniform(-MAX_TILT_DEG, MAX_TILT_DEG, (2, n)))
    yaw = rng.uniform(-math.pi, math.pi, n)
    cr, sr = np.cos(roll / 2), np.sin(roll / 2)
    cp, sp = np.cos(pitch / 2), np.sin(pitch / 2)
    cy, sy = np.cos(yaw / 2), np.sin(yaw / 2)
    quats = np.column_stack(
        [
            cr * cp * cy + sr * sp * sy,
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
        ]
    )
    return np.array(positions), quats


def forest(bounds: np.ndarray, n: int, rng: np.random.Generator) -> Scene:
    """``n`` random obstacles (half boxes, half cylinders) standing on the floor of ``bounds``."""
    lo, hi = bounds
    n_boxes, n_cylinders = n // 2, n - n // 2
    tops = lo[2] + rng.uniform(0.4, 0.9, n) * (hi[2] - lo[2])
    boxes = np.column_stack(
        [
            rng.uniform(lo[0], hi[0], n_boxes),
            rng.uniform(lo[1], hi[1], n_boxes),
            (lo[2] + tops[:n_boxes]) / 2,
            rng.uniform(0.15, 0.6, (n_boxes, 2)),
            (tops[:n_boxes] - lo[2]) / 2,
            rng.uniform(-math.pi, math.pi, n_boxes),
        ]
    )
    cylinders = np.column_stack(
        [
            rng.uniform(lo[0], hi[0], n_cylinders),
            rng.uniform(lo[1], hi[1], n_cylinders),
            rng.uniform(0.15, 0.6, n_cylinders),
            np.full(n_cylinders, lo[2]),
            tops[n_boxes:],
        ]
    )
    return Scene(bounds, boxes, cylinders)


def _window(work, frames_per_call: int, window_s: float) -> float:
    """Frames per wall-clock second of ``work()`` over one window of ``window_s``."""
    calls, begin = 0, time.perf_counter()
    while True:
        work()
        calls += 1
        elapsed = time.perf_counter() - begin
        if elapsed >= window_s:
            return calls * frames_per_call / elapsed


def _best_rates(measures: dict, window_s: float, repeats: int) -> dict:
    """The best of ``repeats`` windows of each measure ``name: (threads, work, frames)``.

    Rounds interleave the measures, so that a burst of other load on the machine spoils one
    window of each rather than every window of one.
    """
    best = dict.fromkeys(measures, 0.0)
    threads = numba_threads()
    try:
        for round_ in range(repeats + 1):
            for name, (n_threads, work, frames) in measures.items():
                numba.set_num_threads(n_threads)
                if round_ == 0:
                    work()  # compile (or load the cache) and warm up outside the timing
                else:
                    best[name] = max(best[name], _window(work, frames, window_s))
    finally:
        numba.set_num_threads(threads)
    return best


class _Bench:
    """One scene and pose set, timed in batches of ``poses`` or one pose per call."""

    def __init__(self, scene: Scene, n: int, camera: Camera, rng: np.random.Generator) -> None:
        self.renderer = DepthRenderer(SceneBatch.of([scene]), camera)
        self.positions, self.quats = sample_poses(scene, n, rng)
        self.world = np.zeros(n, dtype=np.int64)
        self.out = np.empty((n, *camera.image_shape), dtype=np.float32)
        self.one = np.zeros(1, dtype=np.int64)
        self.next = 0

    def batched(self) -> None:
        self.renderer.render(self.world, self.positions, self.quats, self.out)

    def single(self) -> None:
        i = self.next = (self.next + 1) % len(self.world)
        self.renderer.render(
            self.one, self.positions[i : i + 1], self.quats[i : i + 1], self.out[i : i + 1]
        )


def run(
    arena: str = "wobbles",
    zone: str | None = "D",
    poses: int = 16,
    window_s: float = 0.3,
    repeats: int = 3,
    seed: int = 0,
) -> dict:
    """Time the depth camera (84x84, 90 deg) on ``arena``'s ``zone``; returns the figures.

    ``frames_per_s`` (``poses`` per call, on ``threads`` threads), ``frames_per_s_n1`` (one pose
    per call, as the env renders each drone), the same two on one thread, ``speedup_2threads``
    (``poses`` per call, 2 threads over 1; absent on fewer than 2), ``obstacle_cost_ratio`` and
    ``obstacle_cost_ratio_same_room`` (time per frame with 500 obstacles over 50, one thread),
    ``reference_frames_per_s`` (the NumPy reference), ``load_avg_1min`` (the machine's load
    when done: figures from a busy machine are low, threaded ones very much so) and the OpenMP
    wait settings the threads ran under.
    """
    if poses < 1 or not window_s > 0 or repeats < 1:
        raise QuaddqnError("bench render: --poses: must be >= 1")
    rng = np.random.default_rng(seed)
    camera = Camera()
    zone_scene = arenas.load(arena).zone(zone).scene
    bench = _Bench(zone_scene, poses, camera, rng)
    threads = numba_threads()
    lo, hi = zone_scene.bounds
    spread_hi = lo + (hi - lo) * [math.sqrt(MANY / FEW), math.sqrt(MANY / FEW), 1.0]
    few = _Bench(forest(zone_scene.bounds, FEW, rng), poses, camera, rng)
    spread = _Bench(forest(np.array([lo, spread_hi]), MANY, rng), poses, camera, rng)
    dense = _Bench(forest(zone_scene.bounds, MANY, rng), poses, camera, rng)
    n_reference = min(poses, 4)
    measures = {
        "frames_per_s": (threads, bench.batched, poses),
        "frames_per_s_n1": (threads, bench.single, 1),
        "frames_per_s_1thread": (1, bench.batched, poses),
        "frames_per_s_1thread_n1": (1, bench.single, 1),
        "few": (1, few.batched, poses),
        "spread": (1, spread.batched, poses),
        "dense": (1, dense.batched, poses),
    }
    if numba.config.NUMBA_NUM_THREADS >= 2:
        measures["two"] = (2, bench.batched, poses)
    rates = _best_rates(measures, window_s, repeats)

    def reference() -> None:
        render_reference(zone_scene, bench.positions[:n_reference], bench.quats[:n_reference])

    result: dict = {"arena": arena, "zone": zone, "poses": poses, "image": "84x84"}
    result["threads"] = threads
    result.update((key, rates[key]) for key in measures if key.startswith("frames_per_s"))
    if "two" in rates:
        result["speedup_2threads"] = rates["two"] / rates["frames_per_s_1thread"]
    result["obstacle_cost_ratio"] = rates["few"] / rates["spread"]
    result["obstacle_cost_ratio_same_room"] = rates["few"] / rates["dense"]
    result["reference_frames_per_s"] = _best_rates(
        {"reference": (1, reference, n_reference)}, window_s, 1
    )["reference"]
    result["load_avg_1min"] = os.getloadavg()[0]
    # How idle OpenMP workers wait decides what a short parallel call costs (see the README).
    result["omp_wait_policy"] = os.environ.get("OMP_WAIT_POLICY", "")
    result["gomp_spincount"] = os.environ.get("GOMP_SPINCOUNT", "")
    return result
