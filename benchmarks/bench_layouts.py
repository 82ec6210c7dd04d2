"""What generated layouts cost the env: drawing a layout and its distance fields, against the
env time of an episode, and env steps/s on generated zones against Wobbles zone D.

For every zone of the ``fields`` arena, on one thread:

- ``draw_ms``: :func:`quaddqn.arena.sample_episode` (the obstacles, the feasibility check, the
  redraws), ``fields_ms``: the route's geodesic distance fields (one a waypoint), each the mean
  CPU time over ``--layouts`` seeds;
- ``step_ms``: an env step (physics, depth frame, bookkeeping; CPU time, random actions);
- ``share``: ``(draw + fields) / (draw + fields + L * step)``, the layout's share of an
  episode's env time, where ``L`` is the fewest steps a flight to the goal can take (the
  straight start--goal distance over the forward speed and control period): real flights are
  longer, so the real share is smaller;
- ``steps_per_cpu_s`` of one env under random actions, resets included (random flight ends an
  episode every few dozen steps, so resets weigh far more than in training), and its ratio to
  Wobbles zone D's measured in the same run.

CPU time (this process, ``time.process_time``) rather than wall time, so that other load on a
shared machine costs the figures little::

    .venv/bin/python benchmarks/bench_layouts.py --json runs/bench/layouts.json
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numba
import numpy as np

from quaddqn import arena as arenas
from quaddqn.bench.env import SingleEnvSteps, best_rates
from quaddqn.env import NavConfig, NavSimulator


def cpu_model() -> str:
    """The CPU, as quaddqn labels its figures: model and instruction set."""
    from quaddqn.machine import detect

    return detect().kind


def layout_costs(zone_name: str, layouts: int) -> dict:
    config = NavConfig(arena="fields", zone=zone_name)
    sim = NavSimulator(config, 1)
    zone = sim.zones[0]
    sim.reset_drone(0)  # compiles
    draw = fields = 0.0
    for seed in range(layouts):
        rng = np.random.default_rng(seed)
        begin = time.process_time()
        episode = arenas.sample_episode(zone, rng)
        middle = time.process_time()
        sim._route_fields(episode)
        fields += time.process_time() - middle
        draw += middle - begin
    fewest_steps = float(np.linalg.norm(zone.goals[0] - zone.start)) / (
        config.forward_speed_m_s * config.control_period_s
    )
    return {
        "draw_ms": 1e3 * draw / layouts,
        "fields_ms": 1e3 * fields / layouts,
        "fewest_steps_to_goal": fewest_steps,
    }


def step_rate(arena_name: str, zone_name: str, seconds: float) -> tuple[float, float]:
    """Steps per CPU second of one env under random actions, resets included, and the CPU
    milliseconds of one step without resets."""
    config = NavConfig(arena=arena_name, zone=zone_name)
    _, per_cpu_s = best_rates(SingleEnvSteps(config, seed=0), seconds)
    env = SingleEnvSteps(config, seed=1).env
    env.reset(seed=1)
    steps, cpu = 0, 0.0
    rng = np.random.default_rng(1)
    while cpu < seconds:
        begin = time.process_time()
        _, _, terminated, truncated, _ = env.step(int(rng.integers(env.action_space.n)))
        cpu += time.process_time() - begin
        steps += 1
        if terminated or truncated:
            env.reset()
    return per_cpu_s, 1e3 * cpu / steps


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--layouts", type=int, default=50)
    parser.add_argument("--seconds", type=float, default=3.0)
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args()
    numba.set_num_threads(1)
    reference, reference_step_ms = step_rate("wobbles", "D", args.seconds)
    result = {
        "cpu": cpu_model(),
        "threads": 1,
        "wobbles_D_steps_per_cpu_s": reference,
        "wobbles_D_step_ms": reference_step_ms,
        "zones": {},
    }
    print(f"{result['cpu']}, one thread; Wobbles zone D: {reference:.0f} steps per CPU s")
    print("zone      draw ms  fields ms  step ms  share  steps/cpu-s  vs D")
    for zone_name in arenas.load("fields").zones:
        costs = layout_costs(zone_name, args.layouts)
        rate, step_ms = step_rate("fields", zone_name, args.seconds)
        layout_ms = costs["draw_ms"] + costs["fields_ms"]
        share = layout_ms / (layout_ms + costs["fewest_steps_to_goal"] * step_ms)
        row = {**costs, "step_ms": step_ms, "share": share, "steps_per_cpu_s": rate,
               "vs_wobbles_D": rate / reference}  # fmt: skip
        result["zones"][zone_name] = row
        print(
            f"{zone_name:9s} {costs['draw_ms']:7.2f} {costs['fields_ms']:10.2f} {step_ms:8.2f}"
            f" {100 * share:5.1f}% {rate:12.0f} {rate / reference:5.2f}x"
        )
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(result, indent=2) + "\n")
        print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
