"""``quaddqn eval``: fly a policy over fixed evaluation episodes and summarise them.

Episode ``j`` of an evaluation with seed ``s`` is reset with :func:`eval_seed` ``(s, j)``, a range
kept apart from training seeds, so results do not depend on how many drones fly at once and no
evaluation layout is one that training saw.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path

import numpy as np

from quaddqn.env import NavConfig, NavVectorEnv, euler_angles
from quaddqn.episodes import EpisodeStats
from quaddqn.recording import Recording
from quaddqn.seeds import eval_seed
from quaddqn.sim.scene import Scene
from quaddqn.tasks import END_COLLISION, END_GOAL, END_TIME_LIMIT

Policy = Callable[[dict[str, np.ndarray]], np.ndarray]

SUMMARY_KEYS = (
    "episodes",
    "success_rate",
    "collision_rate",
    "timeout_rate",
    "mean_return",
    "mean_length",
    "mean_path_ratio",
)


def run_episodes(
    config: NavConfig,
    policy: Policy,
    episodes: int,
    seed: int = 0,
    num_envs: int = 8,
    record_dir: Path | None = None,
    on_episode: Callable[[dict], None] | None = None,
    reset_seed: Callable[[int], int] | None = None,
) -> list[dict]:
    """Fly ``episodes`` episodes of ``policy``; one row of plain numbers per episode, in order.

    Episode ``j`` is reset with ``reset_seed(j)``, by default :func:`eval_seed` ``(seed, j)``.
    """
    if reset_seed is None:

        def reset_seed(j: int) -> int:
            return eval_seed(seed, j)

    n = max(1, min(num_envs, episodes))
    env = NavVectorEnv(n, config, autoreset=False)
    sim = env.sim
    bind = getattr(policy, "bind", None)
    if bind is not None:  # a policy that sees the map (quaddqn.planner)
        bind(sim)
    slot_episode = np.full(n, -1, dtype=np.int64)
    next_episode = 0
    rows: dict[int, dict] = {}
    stats = EpisodeStats(n, sim.actions.values_deg)
    returns = np.zeros(n)
    recordings: list[Recording | None] = [None] * n
    obs = None

    def start(mask: np.ndarray) -> dict:
        nonlocal next_episode
        seeds: list[int | None] = [None] * n
        for i in np.flatnonzero(mask):
            if next_episode < episodes:
                slot_episode[i] = next_episode
                seeds[i] = reset_seed(next_episode)
                next_episode += 1
            else:
                slot_episode[i] = -1
                seeds[i] = reset_seed(episodes + int(i))  # idle slot: keep it sane
        new_obs, _ = env.reset(seed=seeds, options={"reset_mask": mask})
        for i in np.flatnonzero(mask):
            stats.clear(int(i))
            returns[i] = 0.0
            if record_dir is not None and slot_episode[i] >= 0:
                recordings[i] = _new_recording(env, int(i))
        return new_obs

    obs = start(np.ones(n, dtype=bool))
    while len(rows) < episodes:
        actions = np.asarray(policy(obs), dtype=np.int64)
        obs, reward, terminated, truncated, info = env.step(actions)
        active = slot_episode >= 0
        stats.add(info, actions, active)
        returns[active] += reward[active]
        if record_dir is not None:
            _, _, yaw = euler_angles(sim.state[:, 6:10])
        for i in range(n):
            if recordings[i] is not None and active[i]:
                recordings[i].add(
                    sim.state[i, 0:3],
                    float(yaw[i]),
                    _depth_m(env, i),
                    int(actions[i]),
                    float(reward[i]),
                    sim.state[i, 6:10],
                )
        done = terminated | truncated
        for i in np.flatnonzero(done):
            if slot_episode[i] < 0:
                continue
            episode = int(slot_episode[i])
            row = _row(episode, reset_seed(episode), info, int(i), stats.row(int(i)), returns[i])
            rows[row["episode"]] = row
            if recordings[i] is not None:
                recordings[i].end_reason = row["end_reason"]
                recordings[i].save(Path(record_dir) / f"episode_{row['episode']:04d}.npz")
            if on_episode is not None:
                on_episode(row)
        if done.any():
            obs = start(done)
    return [rows[j] for j in range(episodes)]


def _row(episode: int, seed: int, info: dict, i: int, stats: dict, ret: float) -> dict:
    straight = float(info["straight_m"][i])
    path = float(info["path_length_m"][i])
    success = bool(info["is_success"][i])
    return {
        "episode": episode,
        "seed": seed,
        "zone": str(info["zone"][i]),
        "return": float(ret),
        "length": int(info["episode_step"][i]),
        "success": success,
        "collision": bool(info["collision"][i]),
        "end_reason": str(info["end_reason"][i]),
        "checkpoints": int(info["checkpoints_reached"][i]),
        "path_length_m": path,
        "straight_m": straight,
        "path_ratio": path / straight if success and straight > 0 else float("nan"),
        "min_clearance_m": float(info["min_clearance_m"][i]),
        **stats,
    }


def summarise(rows: list[dict]) -> dict:
    """The summary of episode rows: the keys of :data:`SUMMARY_KEYS`, then per-zone rates."""

    def mean(values):
        values = [v for v in values if not math.isnan(v)]
        return float(np.mean(values)) if values else None

    n = len(rows)
    reasons = [r["end_reason"] for r in rows]
    summary = {
        "episodes": n,
        "success_rate": sum(r == END_GOAL for r in reasons) / n if n else None,
        "collision_rate": sum(r == END_COLLISION for r in reasons) / n if n else None,
        "timeout_rate": sum(r == END_TIME_LIMIT for r in reasons) / n if n else None,
        "mean_return": mean([r["return"] for r in rows]),
        "mean_length": mean([float(r["length"]) for r in rows]),
        "mean_path_ratio": mean([r["path_ratio"] for r in rows]),
        "other_end_rate": sum(r not in (END_GOAL, END_COLLISION, END_TIME_LIMIT) for r in reasons)
        / n
        if n
        else None,
        "mean_checkpoints": mean([float(r["checkpoints"]) for r in rows]),
        "mean_roll_max_abs_deg": mean([r["roll_max_abs_deg"] for r in rows]),
        "mean_sharp_share": mean([r["sharp_share"] for r in rows]),
    }
    zones = sorted({r["zone"] for r in rows})
    if len(zones) > 1:
        summary["by_zone"] = {
            z: {
                k: v
                for k, v in summarise([r for r in rows if r["zone"] == z]).items()
                if k != "by_zone"
            }
            for z in zones
        }
    return summary


def _depth_m(env: NavVectorEnv, i: int) -> np.ndarray:
    sim = env.sim
    idx = np.array([i])
    return sim.renderer.render(idx, sim.state[idx, 0:3], sim.state[idx, 6:10])[0]


def _new_recording(env: NavVectorEnv, i: int) -> Recording:
    sim = env.sim
    routes = sim.routes
    k = int(routes.count[i])
    goal = routes.waypoints[i, k - 1].copy() if k else None
    checkpoints = np.hstack(
        [routes.waypoints[i, : max(k - 1, 0)], routes.radii[i, : max(k - 1, 0), None]]
    )
    scene: Scene = sim.batch.scene(i)
    rec = Recording(
        scene=scene,
        goal=goal,
        checkpoints=checkpoints,
        control_period_s=sim.config.control_period_s,
        max_range_m=sim.config.max_range_m,
        zone=sim.zone_names[sim.zone_of[i]],
        goal_radius_m=float(routes.radii[i, k - 1]) if k else 0.0,
        action_set=sim.config.action_set,
        hfov_deg=sim.config.hfov_deg,
    )
    _, _, yaw = euler_angles(sim.state[i : i + 1, 6:10])
    rec.add(sim.state[i, 0:3], float(yaw[0]), _depth_m(env, i), -1, 0.0, sim.state[i, 6:10])
    return rec


def format_table(summary: dict) -> str:
    """A small plain-text table of a summary (per zone if it has several)."""
    groups = dict(summary.get("by_zone", {}))
    groups["all"] = summary
    return _table("zone", groups)


def format_comparison(summaries: dict[str, dict]) -> str:
    """A table of several policies' summaries on the same episodes: a row a policy, or, where
    the episodes span zones, a row a zone and policy (``D network``, ``D reactive``, ...) and
    then each policy over every zone (``all network``, ...)."""
    zones = list(next(iter(summaries.values())).get("by_zone", {}))
    rows = {
        f"{z} {name}": s["by_zone"][z]
        for z in zones
        for name, s in summaries.items()
        if z in s.get("by_zone", {})
    }
    return _table("policy", rows | {(f"all {n}" if zones else n): s for n, s in summaries.items()})


def _table(label: str, groups: dict[str, dict]) -> str:
    cols = SUMMARY_KEYS
    head = [label] + [c.replace("_rate", "").replace("mean_", "") for c in cols]
    lines = [head]
    for name, s in groups.items():
        cells = [name]
        for c in cols:
            v = s.get(c)
            if v is None:
                cells.append("-")
            elif c.endswith("_rate"):
                cells.append(f"{100 * v:.1f}%")
            elif isinstance(v, float):
                cells.append(f"{v:.2f}")
            else:
                cells.append(str(v))
        lines.append(cells)
    widths = [max(len(row[j]) for row in lines) for j in range(len(head))]
    return "\n".join(
        "  ".join(cell.rjust(w) for cell, w in zip(row, widths, strict=True)) for row in lines
    )
