"""Routes, reward terms and end rules, against hand-computed values."""

from __future__ import annotations

import numpy as np
import pytest

from quaddqn import tasks
from quaddqn.tasks import RewardWeights, Routes


def route_with_turn() -> Routes:
    """Start (0,0), checkpoint (10,0) r=1, goal (10,10) r=2; one route with no checkpoints."""
    routes = Routes(2, 3)
    routes.set(
        0, np.array([0.0, 0, 1]), np.array([[10.0, 0, 1, 1.0]]), np.array([10.0, 10, 1]), 2.0
    )
    routes.set(1, np.array([0.0, 0, 1]), np.zeros((0, 4)), np.array([20.0, 0, 1]), 1.5)
    return routes


def test_to_go_follows_the_route_not_the_crow_line():
    routes = route_with_turn()
    idx = np.arange(2)
    np.testing.assert_allclose(routes.start_to_go, [20.0, 20.0])
    p = np.array([[5.0, 0, 1], [5.0, 0, 1]])
    np.testing.assert_allclose(routes.to_go(p, idx), [15.0, 15.0])


def test_checkpoints_count_in_order_and_switch_the_target():
    routes = route_with_turn()
    idx = np.arange(2)
    passed, goal = routes.advance(np.array([[9.5, 0.5, 1], [9.5, 0.5, 1]]), idx)
    np.testing.assert_array_equal(passed, [1, 0])
    np.testing.assert_array_equal(goal, [False, False])
    np.testing.assert_allclose(routes.target(idx), [[10, 10, 1], [20, 0, 1]])
    np.testing.assert_array_equal(routes.checkpoints_reached(idx), [1, 0])
    # The jump in to-go on switching is downhill (triangle inequality).
    np.testing.assert_allclose(
        routes.to_go(np.array([[9.5, 0.5, 1]] * 2), idx)[0], np.hypot(0.5, 9.5)
    )
    passed, goal = routes.advance(np.array([[10.0, 8.5, 1], [19.0, 0.5, 1]]), idx)
    np.testing.assert_array_equal(goal, [True, True])


def test_off_route_is_distance_to_the_polyline():
    routes = route_with_turn()
    idx = np.arange(2)
    p = np.array([[12.0, 5.0, 1], [5.0, -3.0, 1]])
    np.testing.assert_allclose(routes.off_route(p, idx), [2.0, 3.0])


def test_avoid_only_routes_have_no_goal_terms():
    routes = Routes(1, 2)
    routes.set(0, np.array([1.0, 2, 3]), np.zeros((0, 4)), None, 1.0)
    idx = np.arange(1)
    assert not routes.has_goal(idx)[0]
    assert routes.to_go(np.zeros((1, 3)), idx)[0] == 0.0
    assert routes.off_route(np.zeros((1, 3)), idx)[0] == 0.0
    terms = tasks.reward_terms(
        np.array([3.0]),
        np.array([0.0]),
        np.array([0.0]),
        np.array([False]),
        np.array([False]),
        np.array([0]),
        np.array([False]),
    )
    assert terms["progress"][0] == 0.0 and terms["alive"][0] == 1.0


def test_weighted_reward_by_hand():
    terms = tasks.reward_terms(
        progress_m=np.array([0.4, 0.0]),
        off_route_m=np.array([1.0, 2.0]),
        sharpness=np.array([1.0, 0.5]),
        collided=np.array([False, True]),
        reached_goal=np.array([True, False]),
        checkpoints=np.array([1, 0]),
        has_goal=np.array([True, True]),
    )
    w = RewardWeights(
        progress=1.0,
        line=0.1,
        sharp_yaw=0.2,
        collision=10,
        goal=5,
        checkpoint=2,
        alive=0.3,
        step=0.01,
    )
    expected = [0.4 - 0.1 - 0.2 + 5 + 2 - 0.01, 0.0 - 0.2 - 0.2 * 0.25 - 10 - 0.01]
    np.testing.assert_allclose(tasks.weigh(terms, w), expected)


@pytest.mark.parametrize(
    ("collided", "goal", "off", "to_go", "expected"),
    [
        (True, True, 0.0, 0.0, tasks.END_COLLISION),
        (False, True, 0.0, 0.0, tasks.END_GOAL),
        (False, False, 9.0, 5.0, tasks.END_OFF_ROUTE),
        (False, False, 0.0, 31.0, tasks.END_TOO_FAR),
        (False, False, 7.9, 29.9, tasks.END_NONE),
    ],
)
def test_end_reasons(collided, goal, off, to_go, expected):
    reasons = tasks.end_reasons(
        np.array([collided]),
        np.array([goal]),
        np.array([off]),
        np.array([to_go]),
        np.array([20.0]),
        np.array([True]),
        off_route_limit_m=8.0,
        too_far_m=10.0,
    )
    assert reasons[0] == expected


def _random_routes(rng: np.random.Generator, n: int, scene=None) -> Routes:
    """Routes of 0 to 3 checkpoints (drone 0 avoid-only), waypoints a few metres apart; with a
    ``scene``, every other drone's route is geodesic (distance fields around its obstacles)."""
    from quaddqn import geodesic

    grid = None
    if scene is not None:
        grid = geodesic.occupancy(scene, 1.0, geodesic.FIELD_RESOLUTION_M, 0.2)
    routes = Routes(n, 4, (1, 1) if grid is None else grid.shape)
    for i in range(n):
        start = np.array([0.0, 0.0, 1.0])
        if i == 0:
            routes.set(i, start, np.zeros((0, 4)), None, 1.0)
            continue
        c = int(rng.integers(0, 4))
        points = np.cumsum(rng.uniform(1.0, 3.0, (c + 1, 3)) * [1, 1, 0], axis=0) + start
        checkpoints = np.column_stack([points[:c], rng.uniform(0.5, 1.5, c)])
        fields = origin = None
        if grid is not None and i % 2 == 0:
            fields = np.stack([geodesic.distance_field(grid, p) for p in points])
            origin = grid.origin
        routes.set(i, start, checkpoints, points[c], float(rng.uniform(0.5, 1.5)), fields, origin)
    return routes


@pytest.mark.parametrize("geodesic", [False, True], ids=["straight", "geodesic"])
def test_bookkeeping_kernel_matches_the_numpy_task_functions_bit_for_bit(geodesic):
    from quaddqn import stepping
    from quaddqn.sim.scene import Scene, SceneBatch

    rng = np.random.default_rng(4)
    n, weights = 64, np.array(list(RewardWeights(step=0.3).as_dict().values()))
    scene = Scene(np.array([[-5.0, -5, 0], [15, 15, 4]]), np.array([[4.0, 4, 1, 0.5, 0.5, 1, 0.3]]))
    batch = SceneBatch.of([scene] * n)
    world = np.arange(n, dtype=np.int64)
    routed = scene if geodesic else None
    fast_routes = _random_routes(rng, n, routed)
    slow_routes = _random_routes(np.random.default_rng(4), n, routed)
    out = stepping.StepBuffers(n)
    counters = (
        np.zeros(n),
        np.zeros(n, np.int64),
        np.full(n, 5),
        np.zeros(n),
        np.full(n, np.inf),
        np.zeros(n),
    )
    state = np.zeros((n, 17))
    state[:, 6] = 1.0
    positions = np.zeros((n, 3)) + [0.0, 0.0, 1.0]
    path_m, clearance_m, seen = np.zeros(n), np.full(n, np.inf), set()
    for step in range(8):
        before = positions.copy()
        positions = before + rng.normal(0.0, 1.5, (n, 3)) * [1, 1, 0.1]
        state[:, 0:3] = positions
        hit = rng.random(n) < 0.1
        setpoints = np.column_stack([np.ones(n), rng.choice([-0.7, 0.0, 0.35], n), np.ones(n)])
        out.before[:] = before
        out.bad[:] = False
        stepping.bookkeep(
            state, hit, 0.7, setpoints, batch, world, 0.2, fast_routes, weights, 3.0, 1.0, 0.2,
            counters, out,
        )  # fmt: skip
        ref = stepping.bookkeep_reference(
            positions, before, hit, np.abs(setpoints[:, 1]) / 0.7,
            stepping.clearance_reference(batch, world, positions, 0.2), slow_routes, weights,
            3.0, 1.0, counters[1], counters[2],
        )  # fmt: skip
        np.testing.assert_array_equal(out.reward, ref["reward"])
        terms = out.floats[:, stepping.F_TERMS :]
        assert terms.tobytes() == ref["terms"].tobytes()  # signed zeros too
        np.testing.assert_array_equal(stepping.REASONS[out.reason], ref["reasons"])
        for key in ("terminated", "truncated", "reached", "checkpoints"):
            np.testing.assert_array_equal(getattr(out, key), ref[key])
        np.testing.assert_array_equal(fast_routes.next, slow_routes.next)
        path_m += ref["path_step_m"]
        clearance_m = np.minimum(clearance_m, ref["clearance_m"])
        np.testing.assert_array_equal(counters[3], path_m)
        np.testing.assert_array_equal(counters[4], clearance_m)
        np.testing.assert_array_equal(counters[1], step + 1)
        seen |= set(ref["reasons"])
    assert seen == {"", "collision", "goal", "off_route", "too_far", "time_limit"}
    assert (fast_routes.next > 0).any()
    np.testing.assert_array_equal(fast_routes.best_to_go, slow_routes.best_to_go)
    assert fast_routes.geodesic.any() == geodesic
