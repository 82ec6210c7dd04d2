"""``quaddqn bench env``: env steps per second of one :class:`~quaddqn.env.QuadNavEnv` and of the
batched :class:`~quaddqn.env.NavVectorEnv`.

Both fly the same arena zone under uniformly random actions (drawn before the timing) at the
env's defaults: 0.2 s a step, 500 Hz physics (100 substeps), 84x84 depth, controller noise on.
Autoreset is included: the single env is reset when an episode ends, the vector env resets its
drones inside ``step``, so the figures carry the cost of drawing and building new layouts as
often as random flight ends episodes (every 20 steps or so in Wobbles zone D). The batched
figure counts drone-steps (``drones`` per ``step``). Each figure is the best of a few timing
windows (wall clock), so that other load on a shared machine costs it as little as possible;
compare figures only within one run.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable

import numba
import numpy as np

from quaddqn.bench import numba_threads
from quaddqn.env import NavConfig, NavVectorEnv, QuadNavEnv
from quaddqn.errors import QuaddqnError

REPEATS = 3  # timing windows per figure
ACTION_BLOCK = 4096  # random actions drawn ahead, used in turn


def best_rates(
    work: Callable[[], int], seconds: float, repeats: int = REPEATS
) -> tuple[float, float]:
    """Units per wall-clock second and per CPU second of this process (all its threads) of
    ``work()``, which returns the units it did: the best of ``repeats`` windows of ``seconds /
    repeats`` each, after one untimed call (compilation, caches, first allocations).

    On a machine shared with other processes the CPU figure is what the process would reach
    with the cores to itself, as long as it does not wait on its own threads.
    """
    work()
    window = seconds / repeats
    best_wall = best_cpu = 0.0
    for _ in range(repeats):
        done, begin, cpu = 0, time.perf_counter(), time.process_time()
        while True:
            done += work()
            elapsed = time.perf_counter() - begin
            if elapsed >= window:
                break
        best_wall = max(best_wall, done / elapsed)
        best_cpu = max(best_cpu, done / max(time.process_time() - cpu, 1e-9))
    return best_wall, best_cpu


class SingleEnvSteps:
    """One env stepped ``calls`` times a call, reset at every episode end."""

    def __init__(self, config: NavConfig, seed: int, calls: int = 25) -> None:
        self.env = QuadNavEnv(config)
        self.env.reset(seed=seed)
        rng = np.random.default_rng(seed)
        self.actions = rng.integers(0, self.env.action_space.n, ACTION_BLOCK).tolist()
        self.calls, self.next, self.episodes = calls, 0, 0

    def __call__(self) -> int:
        env, actions = self.env, self.actions
        for _ in range(self.calls):
            self.next = (self.next + 1) % ACTION_BLOCK
            _, _, terminated, truncated, _ = env.step(actions[self.next])
            if terminated or truncated:
                env.reset()
                self.episodes += 1
        return self.calls


class BatchedEnvSteps:
    """``drones`` drones stepped together; the vector env resets finished drones itself."""

    def __init__(self, config: NavConfig, drones: int, seed: int, calls: int = 4) -> None:
        self.env = NavVectorEnv(drones, config)
        self.env.reset(seed=seed)
        rng = np.random.default_rng(seed)
        self.actions = rng.integers(0, self.env.single_action_space.n, (ACTION_BLOCK, drones))
        self.drones, self.calls, self.next, self.episodes = drones, calls, 0, 0

    def __call__(self) -> int:
        for _ in range(self.calls):
            self.next = (self.next + 1) % ACTION_BLOCK
            _, _, terminated, truncated, _ = self.env.step(self.actions[self.next])
            self.episodes += int(np.count_nonzero(terminated | truncated))
        return self.calls * self.drones


def run(
    arena: str = "wobbles",
    zone: str | None = "D",
    drones: int = 16,
    seconds: float = 3.0,
    seed: int = 0,
) -> dict:
    """Time the envs on ``arena``'s ``zone`` for about ``seconds`` each; returns the figures.

    ``steps_per_s`` (= ``batched_steps_per_s``: drone-steps per second of the vector env with
    ``drones`` drones, on ``threads`` Numba threads), ``single_steps_per_s`` (one QuadNavEnv;
    a one-drone step runs on the calling thread), ``batched_steps_per_s_1thread`` (the vector
    env on one thread, and ``..._per_cpu_s_1thread``; absent when ``threads`` is 1),
    ``batching_gain`` (batched over single),
    ``single_steps_per_cpu_s`` and ``batched_steps_per_cpu_s`` (per CPU second of this process:
    the rates with the cores to itself; spinning thread-team workers count as CPU), the
    episodes each finished (warm-up included), the step's shape, the threading layer and OpenMP
    wait policy, and the 1-minute load average before and after (other processes share the
    cores).
    """
    if drones < 1 or not seconds > 0:
        raise QuaddqnError("bench env: --drones and --seconds: must be > 0")
    load_before = os.getloadavg()[0]
    config = NavConfig.from_dict({**NavConfig().to_dict(), "arena": arena, "zone": zone})
    threads = numba_threads()
    single = SingleEnvSteps(config, seed)
    batched = BatchedEnvSteps(config, drones, seed)
    result: dict = {
        "arena": single.env.sim.arena.name,
        "zone": zone,
        "drones": drones,
        "threads": threads,
        "control_period_s": config.control_period_s,
        "physics_hz": config.physics_hz,
        "substeps_per_step": config.substeps,
        "image": f"{config.height}x{config.width}",
        "omp_wait_policy": os.environ.get("OMP_WAIT_POLICY", "unset"),
    }
    single_wall, single_cpu = best_rates(single, seconds)
    batched_wall, batched_cpu = best_rates(batched, seconds)
    result["single_steps_per_s"] = single_wall
    result["batched_steps_per_s"] = batched_wall
    result["steps_per_s"] = batched_wall
    result["batching_gain"] = batched_wall / single_wall
    result["single_steps_per_cpu_s"] = single_cpu
    result["batched_steps_per_cpu_s"] = batched_cpu
    if threads > 1:
        try:
            numba.set_num_threads(1)
            wall, cpu = best_rates(batched, seconds)
            result["batched_steps_per_s_1thread"] = wall
            result["batched_steps_per_cpu_s_1thread"] = cpu
        finally:
            numba.set_num_threads(threads)
    result["threading_layer"] = numba.threading_layer()
    result["single_episodes"] = single.episodes
    result["batched_episodes"] = batched.episodes
    result["load_avg_1min_before"] = load_before
    result["load_avg_1min_after"] = os.getloadavg()[0]
    return result
