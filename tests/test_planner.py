"""The planner that sees the map: its kernel against a NumPy reference, its movers against the
scene's own distances, and what it flies from the CLI."""

import json

import numpy as np
import pytest
from click.testing import CliRunner

from quaddqn import arena as arenas
from quaddqn.cli import main
from quaddqn.env import NavConfig, NavVectorEnv
from quaddqn.errors import QuaddqnError
from quaddqn.planner import PlannerPolicy, _Map
from quaddqn.sim.scene import KIND_BOX, box_distance, cylinder_distance


def _bound(zone: str, arena: str = "fields", n: int = 2):
    config = NavConfig(arena=arena, zone=zone)
    env = NavVectorEnv(n, config, autoreset=False)
    env.reset(seed=list(range(n)))
    planner = PlannerPolicy(config)
    planner.bind(env.sim)
    return config, env, planner


@pytest.mark.parametrize("zone", ["mix", "slalom"])
def test_the_kernel_picks_the_best_rollout_of_the_numpy_reference(zone):
    _, env, planner = _bound(zone)
    sim = env.sim
    rng = np.random.default_rng(3)
    world = planner._map(0)
    lo, hi = world.grid.origin, world.grid.origin + np.array(world.grid.blocked.shape[::-1]) * 0.25
    for _ in range(40):
        xy = rng.uniform(lo + 1.0, hi - 1.0)
        yaw, time_s = rng.uniform(-np.pi, np.pi), rng.uniform(0.0, 30.0)
        k = int(rng.integers(len(world.fields)))
        scores = planner.scores_reference(world, k, xy, yaw, time_s)
        chosen = planner._choose(world, k, xy, yaw, time_s)
        best = scores.min()
        # the kernel's sequence starts with ``chosen`` and scores the reference's best
        firsts = planner.sequences[np.flatnonzero(np.abs(scores - best) <= 1e-6), 0]
        assert chosen in firsts
    assert sim.n == 2


def test_movers_are_where_the_scene_puts_them():
    zone = arenas.load("fields").zone("mix")
    for seed in range(6):
        episode = arenas.sample_episode(zone, np.random.default_rng(seed))
        scene = episode.scene
        if not len(scene.movers):
            continue
        route = np.vstack([episode.checkpoints[:, :3], episode.goal[None]])
        world = _Map.of(scene, 1.5, route, 0.25, 0.25)
        rng = np.random.default_rng(seed)
        x = rng.uniform(0, 45, (60, 1))
        y = rng.uniform(78, 92, (60, 1))
        for time_s in (0.0, 1.7, 6.3):
            near = world.near_movers(x, y, np.array([time_s]), 0.5)[:, 0]
            now = scene.at_time(time_s)
            expected = np.zeros(len(x), dtype=bool)
            for kind, index, *_ in scene.movers:
                for j, (px, py) in enumerate(zip(x[:, 0], y[:, 0], strict=True)):
                    point = np.array([px, py, 1.5])
                    if int(kind) == KIND_BOX:
                        d = box_distance(now.boxes[int(index)], point)
                    else:
                        d = cylinder_distance(now.cylinders[int(index)], point)
                    expected[j] |= d < 0.5
            np.testing.assert_array_equal(near, expected)


def test_the_planner_needs_yaw_rate_actions():
    with pytest.raises(QuaddqnError, match="action_set"):
        PlannerPolicy(NavConfig(action_set="roll3"))


def test_the_planner_flies_slalom_and_rooms_from_the_cli(tmp_path):
    out = tmp_path / "planner.json"
    args = ["eval", "--policy", "planner", "--arena", "fields", "--zone", "slalom,rooms",
            "--episodes", "8", "--json", str(out)]  # fmt: skip
    result = CliRunner().invoke(main, args)
    assert result.exit_code == 0, result.output
    summary = json.loads(out.read_text())
    assert summary["success_rate"] == 1.0, result.output
    # it is a policy like any other: the same episodes fly the same way again
    again = CliRunner().invoke(main, args[:-2] + ["--json", str(tmp_path / "again.json")])
    assert again.exit_code == 0
    assert json.loads((tmp_path / "again.json").read_text())["rows"] == summary["rows"]


def test_a_new_route_on_the_same_layout_gets_a_new_map():
    _, env, planner = _bound("goals", arena="blocks", n=1)
    sim = env.sim
    first = planner._map(0)
    assert planner._map(0) is first  # made once a layout
    count = int(sim.routes.count[0])
    sim.routes.waypoints[0, count - 1, :2] += 5.0  # the same scene, another goal
    second = planner._map(0)
    assert second is not first
    assert not np.array_equal(second.fields[-1], first.fields[-1])
