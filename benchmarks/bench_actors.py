"""Ape-X-style collection on local Ray actors: env steps per second that K actors, each
stepping a batched env with its own copy of the Q-network, deliver to one learner process.

Each actor (one CPU, one torch and one Numba thread) owns a :class:`quaddqn.env.NavVectorEnv`
of ``--drones`` drones and a :class:`quaddqn.dqn.DQNLearner` of the default config; a call of
``collect`` acts epsilon-greedily for ``--chunk`` steps of every drone and returns the
transitions (uint8 depth stacks, goals, actions, rewards, ends) through Ray's object store to
the driver, which stands for the learner: it receives them and drops them. Timed: the transitions
the driver has received per second of wall-clock, over ``--seconds``, for K = 1 ... ``--actors``
(actors pipelined: each has its next call in flight while the driver takes the last one).

Beside it, the learner's bound on this machine: ``1000 / update_ms`` Double DQN updates per
second (batch 32, :func:`quaddqn.dqn.measure_update_ms`), times ``train_freq / gradient_steps``
(4 with the defaults) env steps an update: the collection rate past which a learner on this CPU
is the bottleneck. On a GPU, take the update time from ``quaddqn bench train`` on that machine.

::

    .venv/bin/python benchmarks/bench_actors.py --actors 2 --json runs/bench/actors.json
    .venv/bin/python benchmarks/bench_actors.py --actors 1 --seconds 2   # a quick check it works
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import sys
import time
from pathlib import Path

import numpy as np


def cpu_model() -> str:
    """The CPU, as quaddqn labels its figures: model and instruction set."""
    from quaddqn.machine import detect

    return detect().kind


class Collector:
    """An actor: a batched env and a copy of the network, stepping epsilon-greedily."""

    def __init__(self, seed: int, drones: int, arena: str, zone: str, frames: int) -> None:
        from quaddqn.dqn import DQNConfig, DQNLearner
        from quaddqn.env import NavConfig, NavVectorEnv
        from quaddqn.train import set_threads

        set_threads(1, 1)
        self.env = NavVectorEnv(drones, NavConfig(arena=arena, zone=zone, frame_stack=frames))
        frames_in, *hw = self.env.single_observation_space["depth"].shape
        n_actions = int(self.env.single_action_space.n)
        self.learner = DQNLearner(
            n_actions, DQNConfig(precision="fp32"), tuple(hw), goal_dim=3, in_frames=frames_in
        )
        self.rng = np.random.default_rng(seed)
        self.obs, _ = self.env.reset(seed=seed)

    def set_weights(self, state: dict) -> bool:
        self.learner.online.load_state_dict(state)
        return True

    def collect(self, chunk: int, epsilon: float = 0.1) -> dict:
        depth, goal, action, reward, end = [], [], [], [], []
        for _ in range(chunk):
            act = self.learner.act(self.obs, epsilon, self.rng)
            obs, r, terminated, truncated, _ = self.env.step(act)
            depth.append(self.obs["depth"])
            goal.append(self.obs["goal"])
            action.append(act)
            reward.append(r)
            end.append(terminated | truncated)
            self.obs = obs
        return {
            "depth": np.concatenate(depth),
            "goal": np.concatenate(goal),
            "action": np.concatenate(action),
            "reward": np.concatenate(reward),
            "end": np.concatenate(end),
        }


def measure(ray, actors: int, args) -> dict:
    remote = ray.remote(num_cpus=1)(Collector)
    pool = [
        remote.remote(k, args.drones, args.arena, args.zone, args.frames) for k in range(actors)
    ]
    ray.get([a.collect.remote(2) for a in pool])  # warm: JIT, oneDNN kernels
    inflight = {a.collect.remote(args.chunk): a for a in pool}
    steps = nbytes = 0
    started = time.perf_counter()
    while time.perf_counter() - started < args.seconds:
        (done,), _ = ray.wait(list(inflight), num_returns=1)
        actor = inflight.pop(done)
        batch = ray.get(done)
        steps += len(batch["action"])
        nbytes += sum(v.nbytes for v in batch.values())
        inflight[actor.collect.remote(args.chunk)] = actor
    elapsed = time.perf_counter() - started
    ray.get(list(inflight))
    for actor in pool:
        ray.kill(actor)
    return {
        "actors": actors,
        "env_steps_per_s": round(steps / elapsed, 1),
        "per_actor": round(steps / elapsed / actors, 1),
        "mb_per_s": round(nbytes / elapsed / 1e6, 2),
    }


def learner_bound(frames: int) -> dict:
    from quaddqn.dqn import DQNConfig, measure_update_ms
    from quaddqn.train import set_threads

    set_threads(max(1, len(os.sched_getaffinity(0))))
    ms = measure_update_ms(frames=frames, variants={"fp32_channels_last_ms": ("fp32", True)})[
        "fp32_channels_last_ms"
    ]
    config = DQNConfig()
    per_update = config.train_freq / config.gradient_steps
    return {
        "update_ms": round(ms, 2),
        "updates_per_s": round(1e3 / ms, 1),
        "env_steps_per_s": round(1e3 / ms * per_update, 1),
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--actors", type=int, default=2, help="the most actors measured")
    parser.add_argument("--drones", type=int, default=16, help="drones of each actor's env")
    parser.add_argument("--chunk", type=int, default=16, help="steps of every drone a call")
    parser.add_argument("--frames", type=int, default=4)
    parser.add_argument("--arena", default="wobbles")
    parser.add_argument("--zone", default="D")
    parser.add_argument("--seconds", type=float, default=20.0, help="timed per K")
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args()
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    import ray

    ray.init(
        num_cpus=args.actors,
        include_dashboard=False,
        log_to_driver=False,
        logging_level=logging.WARNING,
        object_store_memory=200 * 1024**2,
    )
    try:
        rows = [measure(ray, k, args) for k in range(1, args.actors + 1)]
    finally:
        ray.shutdown()
    bound = learner_bound(args.frames)
    result = {
        "cpu": cpu_model(),
        "drones_per_actor": args.drones,
        "frames": args.frames,
        "zone": f"{args.arena} {args.zone}",
        "actors": rows,
        "learner_bound": bound,
    }
    for row in rows:
        print(
            f"{row['actors']} actor(s) x {args.drones} drones: {row['env_steps_per_s']:,.0f} env "
            f"steps/s at the learner ({row['per_actor']:,.0f} an actor, {row['mb_per_s']} MB/s)"
        )
    print(
        f"learner on this CPU: {bound['update_ms']} ms an update, {bound['updates_per_s']} "
        f"updates/s: {bound['env_steps_per_s']:,.0f} env steps/s at the default replay ratio; "
        f"cpu {result['cpu']}"
    )
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(result, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
