"""What generated layouts cost the env: drawing a layout and its distance fields, against the
env time of an episode, and env steps/s on generated zones against Wobbles zone D.

For every zone of the ``fields`` arena, on one thread:

- ``draw_ms``: :func:`quaddqn.arena.sample_episode` (the obstacles, the feasibility check, the
  redraws), ``fields_ms``: the route's geodesic distance fields (one a waypoint), each the mean
  CPU time over ``--layouts`` seeds;
- ``step_ms``, ``reset_ms``: an env step (physics, depth frame, bookkeeping) and a reset (the
  layout, its fields, the first frames), CPU time, random actions;
- ``share``: ``(draw + fields) / (draw + fields + L * step)``, the layout's share of an
  episode's env time, where ``L`` is the fewest steps a flight to the goal can take (the
  straight start--goal distance over the forward speed and control period): real flights are
  longer, so the real share is smaller;
- ``steps_per_cpu_s`` of one env under random actions, resets included (random flight ends an
  episode every few dozen steps, so resets weigh far more than in training), its ratio to the
  same zone's layouts *frozen* (``--frozen`` layouts drawn once, written as a plain arena file
  as ``quaddqn arena generate`` does, flown as fixed zones: the same geometry, no drawing and
  no distance fields; ``vs_frozen``), and to Wobbles zone D's, all measured in the same run;
- ``vs_frozen_at_episode_steps``: the same ratio for episodes ``--episode-steps`` long (the
  length of training episodes rather than of random flight), from the measured step and reset
  costs of both.

CPU time (this process, ``time.process_time``) rather than wall time, so that other load on a
shared machine costs the figures little::

    .venv/bin/python benchmarks/bench_layouts.py --json runs/bench/layouts.json
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numba
import numpy as np
import tomli_w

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


def frozen_arena(zone_name: str, layouts: int, directory: Path) -> tuple[str, str]:
    """An arena file holding ``layouts`` layouts of ``fields`` zone ``zone_name`` frozen (seeds
    0, 1, ...), one fixed zone each; its path and the zone list that flies all of them."""
    zone = arenas.load("fields").zone(zone_name)
    docs = [
        arenas.zone_document(f"frozen-{zone_name}", arenas.freeze(zone, s)) for s in range(layouts)
    ]
    zones = {f"{zone_name}{s}": doc["zones"][zone_name] for s, doc in enumerate(docs)}
    document = {**docs[0], "zones": zones}
    path = directory / f"frozen-{zone_name}.toml"
    path.write_text(tomli_w.dumps(document))
    return str(path), ",".join(document["zones"])


def step_rate(arena_name: str, zone_name: str, seconds: float, blocks: int = 6) -> dict:
    """One env under random actions: steps per CPU second, resets included; the CPU ms of a
    step and of a reset apart (each the least of ``blocks`` blocks' means, so that another
    process's bursts cost little); the steps an episode lasts."""
    config = NavConfig(arena=arena_name, zone=zone_name)
    _, per_cpu_s = best_rates(SingleEnvSteps(config, seed=0), seconds)
    env = SingleEnvSteps(config, seed=1).env
    env.reset(seed=1)
    rng = np.random.default_rng(1)
    step_ms, reset_ms, lengths = [], [], []
    for _ in range(blocks):
        steps = resets = 0
        step_cpu = reset_cpu = 0.0
        while step_cpu + reset_cpu < seconds / blocks or resets == 0:
            begin = time.process_time()
            _, _, terminated, truncated, _ = env.step(int(rng.integers(env.action_space.n)))
            middle = time.process_time()
            step_cpu += middle - begin
            steps += 1
            if terminated or truncated:
                env.reset()
                reset_cpu += time.process_time() - middle
                resets += 1
        step_ms.append(1e3 * step_cpu / steps)
        reset_ms.append(1e3 * reset_cpu / resets)
        lengths.append(steps / resets)
    return {
        "steps_per_cpu_s": per_cpu_s,
        "step_ms": min(step_ms),
        "reset_ms": min(reset_ms),
        "steps_per_episode": float(np.mean(lengths)),
    }


def rate_at(row: dict, episode_steps: float) -> float:
    """Steps per CPU second of episodes ``episode_steps`` long, from a step's and a reset's
    measured cost."""
    return 1e3 * episode_steps / (episode_steps * row["step_ms"] + row["reset_ms"])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--layouts", type=int, default=50)
    parser.add_argument("--seconds", type=float, default=3.0)
    parser.add_argument("--frozen", type=int, default=8, help="frozen layouts a zone")
    parser.add_argument(
        "--episode-steps", type=float, default=90.0,
        help="training episode length for the second ratio (default: the generated families' "
        "mean in the general curriculum's third phase, seed 0)",
    )  # fmt: skip
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args()
    numba.set_num_threads(1)
    reference = step_rate("wobbles", "D", args.seconds)
    result = {
        "cpu": cpu_model(),
        "threads": 1,
        "frozen_layouts": args.frozen,
        "episode_steps": args.episode_steps,
        "wobbles_D": reference,
        "zones": {},
    }
    print(
        f"{result['cpu']}, one thread; Wobbles zone D: {reference['steps_per_cpu_s']:.0f} steps"
        " per CPU s under random actions"
    )
    zones = list(arenas.load("fields").zones)
    width = max(len(name) for name in zones) + 1
    print(
        f"{'zone':{width}s}  draw ms  fields ms  share  step ms (frozen)  reset ms (frozen)"
        f"  steps/ep  steps/cpu-s (frozen)  vs frozen  at {args.episode_steps:g} steps  vs D"
    )
    scratch = tempfile.TemporaryDirectory()
    for zone_name in zones:
        costs = layout_costs(zone_name, args.layouts)
        own = step_rate("fields", zone_name, args.seconds)
        frozen = step_rate(*frozen_arena(zone_name, args.frozen, Path(scratch.name)), args.seconds)
        layout_ms = costs["draw_ms"] + costs["fields_ms"]
        share = layout_ms / (layout_ms + costs["fewest_steps_to_goal"] * own["step_ms"])
        vs_frozen = own["steps_per_cpu_s"] / frozen["steps_per_cpu_s"]
        at_length = rate_at(own, args.episode_steps) / rate_at(frozen, args.episode_steps)
        vs_d = own["steps_per_cpu_s"] / reference["steps_per_cpu_s"]
        result["zones"][zone_name] = {
            **costs, **own, "share": share, "frozen": frozen, "vs_frozen": vs_frozen,
            "vs_frozen_at_episode_steps": at_length, "vs_wobbles_D": vs_d,
        }  # fmt: skip
        print(
            f"{zone_name:{width}s} {costs['draw_ms']:8.2f} {costs['fields_ms']:10.2f}"
            f" {100 * share:5.1f}% {own['step_ms']:8.3f} ({frozen['step_ms']:.3f})"
            f" {own['reset_ms']:9.2f}"
            f" ({frozen['reset_ms']:.2f}) {own['steps_per_episode']:9.1f}"
            f" {own['steps_per_cpu_s']:12.0f} ({frozen['steps_per_cpu_s']:.0f})"
            f" {vs_frozen:9.2f}x {at_length:13.2f}x {vs_d:5.2f}x"
        )
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(result, indent=2) + "\n")
        print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
