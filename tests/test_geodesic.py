"""Occupancy grids, geodesic distance fields and reachability against plain references."""

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from quaddqn import geodesic
from quaddqn.sim.scene import Scene


def _grid(blocked: np.ndarray, res: float = 0.25) -> geodesic.Grid:
    return geodesic.Grid(np.array([0.0, 0.0]), res, blocked)


@st.composite
def random_grids(draw):
    h = draw(st.integers(2, 14))
    w = draw(st.integers(2, 14))
    seed = draw(st.integers(0, 2**31))
    density = draw(st.floats(0.0, 0.6))
    rng = np.random.default_rng(seed)
    blocked = rng.random((h, w)) < density
    res = draw(st.sampled_from([0.2, 0.25, 0.5]))
    point = rng.uniform([0.0, 0.0], [w * res, h * res])
    return _grid(blocked, res), np.array([point[0], point[1], 1.0])


@settings(max_examples=60, deadline=None)
@given(random_grids())
def test_distance_field_is_the_reference_dijkstra(case):
    grid, point = case
    fast = geodesic.distance_field(grid, point)
    slow = geodesic.distance_field_reference(grid, point)
    np.testing.assert_array_equal(fast, slow)
    assert np.isfinite(fast).all()


@settings(max_examples=60, deadline=None)
@given(random_grids(), st.integers(0, 2**31))
def test_reachable_is_the_reference_search(case, seed):
    grid, point = case
    h, w = grid.shape
    other = np.random.default_rng(seed).uniform([0, 0], [w * grid.resolution_m, h * 0.2])
    route = [point, np.array([other[0], other[1], 1.0])]
    assert geodesic.reachable(grid, route) == geodesic.reachable_reference(grid, route)


def test_an_empty_grid_gives_the_octile_distance():
    res = 0.5
    grid = _grid(np.zeros((9, 13), dtype=bool), res)
    point = np.array([0.25, 0.25, 1.0])  # the centre of cell (0, 0)
    field = geodesic.distance_field(grid, point)
    rows, cols = np.mgrid[0:9, 0:13]
    lo, hi = np.minimum(rows, cols), np.maximum(rows, cols)
    np.testing.assert_allclose(field, res * (hi - lo + math.sqrt(2) * lo), rtol=0, atol=1e-12)


def test_a_wall_makes_the_path_go_round_it():
    # a wall across all but the top row of a 5 x 9 grid of 1 m cells, in column 4
    blocked = np.zeros((5, 9), dtype=bool)
    blocked[:4, 4] = True
    grid = _grid(blocked, 1.0)
    start, goal = np.array([0.5, 0.5, 1.0]), np.array([8.5, 0.5, 1.0])
    field = geodesic.distance_field(grid, goal)
    # 3 diagonals up to (3, 3), a side step up beside the wall's end (no corner cutting), 2
    # sides through the gap, and the same down the other side: 2 (3 sqrt 2 + 1) + 2
    assert math.isclose(field[0, 0], 2 * (3 * math.sqrt(2) + 1) + 2, rel_tol=1e-12)
    assert geodesic.reachable(grid, [start, goal])
    closed = blocked.copy()
    closed[4, 4] = True
    assert not geodesic.reachable(_grid(closed, 1.0), [start, goal])
    # cells inside the wall still read a finite distance (through the nearest free cell)
    assert np.isfinite(geodesic.distance_field(_grid(closed, 1.0), goal)).all()


def test_sample_matches_its_reference_and_the_nodes():
    rng = np.random.default_rng(1)
    field = rng.uniform(0, 10, (6, 7))
    origin = np.array([2.0, -1.0])
    for _ in range(200):
        p = rng.uniform([0.0, -3.0], [6.0, 3.0])
        fast = geodesic.sample(field, 6, 7, origin[0], origin[1], 0.5, p[0], p[1])
        assert fast == geodesic.sample_reference(field, 6, 7, origin, 0.5, p)
    centre = origin + 0.5 * (np.array([3, 2]) + 0.5)
    assert geodesic.sample(field, 6, 7, origin[0], origin[1], 0.5, *centre) == field[2, 3]


def test_occupancy_blocks_obstacles_walls_and_sweeps():
    bounds = np.array([[0.0, 0.0, 0.0], [10.0, 4.0, 4.0]])
    pillar = np.array([[5.0, 2.0, 0.5, 0.0, 4.0]])
    low_box = np.array([[2.0, 2.0, 0.25, 0.5, 0.5, 0.25, 0.0]])  # under the flight altitude
    scene = Scene(bounds, low_box, pillar)
    grid = geodesic.occupancy(scene, 1.5, 0.25, 0.25)
    assert grid.shape == (16, 40)
    assert grid.blocked[grid.cell([5.0, 2.0])]  # the pillar
    assert grid.blocked[grid.cell([5.0, 2.6])]  # within radius + inflation
    assert not grid.blocked[grid.cell([5.0, 3.2])]
    assert not grid.blocked[grid.cell([2.0, 2.0])]  # the low box is below the drone
    assert grid.blocked[grid.cell([0.1, 2.0])]  # the wall
    moving = Scene(bounds, low_box, pillar, np.array([[1, 0, 0.0, 1.0, 0.0, 1.0, 4.0, 0.0]]))
    swept = geodesic.occupancy(moving, 1.5, 0.25, 0.25)
    assert swept.blocked[swept.cell([5.0, 3.2])]  # the pillar sways 1 m north and south


def test_a_detour_round_a_wall_earns_progress_and_stays_on_the_route():
    from quaddqn.tasks import Routes

    # a wall across the straight line from start to goal, open at its north end
    bounds = np.array([[0.0, 0.0, 0.0], [20.0, 10.0, 4.0]])
    wall = np.array([[10.0, 4.0, 2.0, 0.2, 4.0, 2.0, 0.0]])  # y 0..8 at x = 10
    scene = Scene(bounds, wall)
    start, goal = np.array([5.0, 4.0, 1.5]), np.array([15.0, 4.0, 1.5])
    grid = geodesic.occupancy(scene, 1.5, geodesic.FIELD_RESOLUTION_M, 0.25)
    fields = geodesic.distance_field(grid, goal)[None]
    straight, along = Routes(1, 1), Routes(1, 1, grid.shape)
    straight.set(0, start, np.zeros((0, 4)), goal, 1.0)
    along.set(0, start, np.zeros((0, 4)), goal, 1.0, fields, grid.origin)
    idx = np.array([0])
    # up round the wall's end: about 2 * hypot(5, 4.5) = 13.5 m against 10 m
    assert along.start_to_go[0] > straight.start_to_go[0] + 3.0
    # fly north, towards the opening: the straight to-go grows, the path's shrinks
    north = np.array([[5.0, 7.0, 1.5]])
    assert straight.to_go(north, idx)[0] > straight.start_to_go[0]
    assert along.to_go(north, idx)[0] < along.start_to_go[0] - 1.0
    # 3 m off the straight line, but no step back along the path
    assert straight.off_route(north, idx)[0] == 3.0
    assert along.off_route(north, idx)[0] == 0.0
    along.keep_best(along.to_go(north, idx), idx)
    assert along.off_route(start[None], idx)[0] > 1.0  # back south is back along the path


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 2**31), st.sampled_from([0.2, 0.25]), st.floats(0.0, 0.6))
def test_occupancy_is_the_cell_by_cell_reference(seed, res, inflate):
    rng = np.random.default_rng(seed)
    bounds = np.array([[0.0, 0.0, 0.0], [8.0, 5.0, 4.0]])
    boxes = np.column_stack(
        [rng.uniform(0, 8, 4), rng.uniform(0, 5, 4), rng.uniform(0.5, 2.5, 4),
         rng.uniform(0.1, 1.2, (4, 2)), rng.uniform(0.2, 1.5, 4), rng.uniform(-3, 3, 4)]
    )  # fmt: skip
    cylinders = np.column_stack(
        [rng.uniform(0, 8, 3), rng.uniform(0, 5, 3), rng.uniform(0.1, 0.8, 3),
         np.zeros(3), rng.uniform(0.5, 4.0, 3)]
    )  # fmt: skip
    movers = np.array([[0, 1, 0.6, 0.8, 0.0, 0.7, 3.0, 0.0], [1, 2, 1.0, 0.0, 0.0, 0.4, 5.0, 1.0]])
    scene = Scene(bounds, boxes, cylinders, movers)
    fast = geodesic.occupancy(scene, 1.5, res, inflate)
    slow = geodesic.occupancy_reference(scene, 1.5, res, inflate)
    np.testing.assert_array_equal(fast.blocked, slow.blocked)


def test_a_search_that_outgrows_its_entries_stops_short_of_writing_past_them():
    grid = _grid(np.zeros((6, 6), dtype=bool))
    cells, values = geodesic._sources(grid, np.array([0.7, 0.7, 1.0]))
    few = 12  # room for the 9 sources and 3 relaxations: the search needs more
    work = (np.full(200, -1, dtype=np.int64), np.empty(few, dtype=np.int64),
            np.empty(few, dtype=np.int64), np.empty(few), np.empty(45, dtype=np.int64),
            np.empty(45))  # fmt: skip
    out = np.empty(grid.shape)
    args = (grid.blocked, grid.resolution_m, cells[:, 0], cells[:, 1], values)
    assert not geodesic._dijkstra(*args, geodesic._DR, geodesic._DC, out, work)
    full = geodesic.distance_field(grid, np.array([0.7, 0.7, 1.0]))  # its own scratch: whole
    assert np.isfinite(full).all()
