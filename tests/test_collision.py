"""Sphere contacts with known answers, the NumPy references, and collisions while flying."""

from __future__ import annotations

import math

import numpy as np
import pytest

from quaddqn.sim import collision as K
from quaddqn.sim import control as C
from quaddqn.sim import dynamics as D
from quaddqn.sim import flight as F
from quaddqn.sim.scene import Scene, SceneBatch, box_distance, cylinder_distance

R = 0.25
BOUNDS = np.array([[0.0, 0.0, 0.0], [20.0, 10.0, 6.0]])
YAW = math.radians(30.0)
BOXES = np.array(
    [
        [5.0, 5.0, 1.0, 1.0, 0.5, 1.0, 0.0],  # axis-aligned, x 4..6, y 4.5..5.5, z 0..2
        [12.0, 5.0, 2.0, 1.0, 0.5, 0.75, YAW],  # rotated 30 deg, z 1.25..2.75
    ]
)
CYLINDERS = np.array([[16.0, 5.0, 0.5, 1.0, 3.0]])  # floating: z 1..3
SCENE = Scene(BOUNDS, BOXES, CYLINDERS)


def _contact(position):
    batch = SceneBatch.of([SCENE])
    out = K.contacts(batch, np.zeros(1, dtype=np.int64), np.asarray(position, float)[None], R)
    return out.hit[0], out.depth[0], out.point[0], out.normal[0]


def _rotated(local):
    """World point of the rotated box's local coordinates."""
    c, s = math.cos(YAW), math.sin(YAW)
    x, y, z = local
    return np.array([12.0 + c * x - s * y, 5.0 + s * x + c * y, 2.0 + z])


def _assert_contact(position, depth, point, normal):
    hit, got_depth, got_point, got_normal = _contact(position)
    assert hit
    assert got_depth == pytest.approx(depth, abs=1e-12)
    np.testing.assert_allclose(got_point, point, atol=1e-12)
    np.testing.assert_allclose(got_normal, normal, atol=1e-12)


@pytest.mark.parametrize(
    ("position", "point", "normal"),
    [
        ((10.0, 2.0, 0.2), (10.0, 2.0, 0.0), (0.0, 0.0, 1.0)),  # floor
        ((10.0, 2.0, 5.8), (10.0, 2.0, 6.0), (0.0, 0.0, -1.0)),  # ceiling
        ((0.2, 2.0, 2.5), (0.0, 2.0, 2.5), (1.0, 0.0, 0.0)),  # west wall
        ((19.8, 2.0, 2.5), (20.0, 2.0, 2.5), (-1.0, 0.0, 0.0)),  # east wall
        ((10.0, 0.2, 2.5), (10.0, 0.0, 2.5), (0.0, 1.0, 0.0)),  # south wall
        ((10.0, 9.8, 2.5), (10.0, 10.0, 2.5), (0.0, -1.0, 0.0)),  # north wall
    ],
)
def test_sphere_touching_the_enclosure(position, point, normal):
    _assert_contact(position, R - 0.2, point, normal)


def test_enclosure_corner_reports_the_nearer_face():
    _assert_contact((0.1, 0.2, 2.5), R - 0.1, (0.0, 0.2, 2.5), (1.0, 0.0, 0.0))


def test_box_faces():
    _assert_contact((6.2, 5.0, 1.0), R - 0.2, (6.0, 5.0, 1.0), (1.0, 0.0, 0.0))
    _assert_contact((5.0, 4.3, 1.0), R - 0.2, (5.0, 4.5, 1.0), (0.0, -1.0, 0.0))
    _assert_contact((5.5, 5.0, 2.1), R - 0.1, (5.5, 5.0, 2.0), (0.0, 0.0, 1.0))


def test_rotated_box_face_edge_and_corner():
    c, s = math.cos(YAW), math.sin(YAW)
    # face: 0.1 m off the local +x face
    _assert_contact(_rotated((1.1, 0.2, 0.0)), R - 0.1, _rotated((1.0, 0.2, 0.0)), (c, s, 0.0))
    # vertical edge at local (+1, +0.5): off it diagonally in the local xy plane
    off = 0.15 / math.sqrt(2)
    diagonal = np.array([c - s, s + c]) / math.sqrt(2)
    _assert_contact(
        _rotated((1.0 + off, 0.5 + off, 0.3)),
        R - 0.15,
        _rotated((1.0, 0.5, 0.3)),
        (diagonal[0], diagonal[1], 0.0),
    )
    # top corner at local (-1, -0.5, +0.75): off it along (-1, -1, 1) / sqrt 3
    off = 0.2 / math.sqrt(3)
    normal = np.array([-(c - s), -(s + c), 1.0]) / math.sqrt(3)
    _assert_contact(
        _rotated((-1.0 - off, -0.5 - off, 0.75 + off)),
        R - 0.2,
        _rotated((-1.0, -0.5, 0.75)),
        normal,
    )
    # horizontal top edge along local x at local y = +0.5
    off = 0.1 / math.sqrt(2)
    _assert_contact(
        _rotated((0.3, 0.5 + off, 0.75 + off)),
        R - 0.1,
        _rotated((0.3, 0.5, 0.75)),
        (-s / math.sqrt(2), c / math.sqrt(2), 1 / math.sqrt(2)),
    )


def test_inside_a_box_pushes_out_through_the_nearest_face():
    # centre 0.1 m inside the +x face of the axis-aligned box
    _assert_contact((5.9, 5.0, 1.0), R + 0.1, (6.0, 5.0, 1.0), (1.0, 0.0, 0.0))


def test_cylinder_side_caps_and_rim():
    _assert_contact((16.7, 5.0, 2.0), R - 0.2, (16.5, 5.0, 2.0), (1.0, 0.0, 0.0))
    diag = np.array([1.0, 1.0, 0.0]) / math.sqrt(2)
    _assert_contact(
        np.array([16.0, 5.0, 2.0]) + 0.6 * diag, R - 0.1, np.array([16, 5, 2]) + 0.5 * diag, diag
    )
    _assert_contact((16.2, 5.1, 3.1), R - 0.1, (16.2, 5.1, 3.0), (0.0, 0.0, 1.0))  # top cap
    _assert_contact((15.8, 5.0, 0.8), R - 0.2, (15.8, 5.0, 1.0), (0.0, 0.0, -1.0))  # bottom cap
    off = 0.2 / math.sqrt(2)  # rim of the top cap
    _assert_contact(
        (16.5 + off, 5.0, 3.0 + off),
        R - 0.2,
        (16.5, 5.0, 3.0),
        (1 / math.sqrt(2), 0, 1 / math.sqrt(2)),
    )
    _assert_contact((16.0, 5.45, 2.0), R + 0.05, (16.0, 5.5, 2.0), (0.0, 1.0, 0.0))  # inside


@pytest.mark.parametrize(
    ("position", "distance"),
    [
        ((8.5, 8.5, 5.0 * R), 5.0 * R),  # floor
        ((6.0 + 5.0 * R, 5.0, 1.5), 5.0 * R),  # box face
        (tuple(_rotated((1.0 + 5.0 * R / math.sqrt(2), 0.5 + 5.0 * R / math.sqrt(2), 0.0))), 5 * R),
        ((16.5 + 5.0 * R, 5.0, 2.0), 5.0 * R),  # cylinder side
        ((16.0, 5.0, 3.0 + 5.0 * R), 5.0 * R),  # cylinder cap
    ],
)
def test_no_false_hit_at_a_gap_of_twice_the_diameter(position, distance):
    hit, depth, _, _ = _contact(position)
    assert not hit
    assert depth == 0.0 or depth < 0  # hit rows are the only non-zero ones
    batch = SceneBatch.of([SCENE])
    got = K.clearance(batch, np.zeros(1, dtype=np.int64), np.array([position]))[0]
    assert got == pytest.approx(distance, abs=1e-12)


def test_clearance_matches_scene_distances():
    rng = np.random.default_rng(3)
    points = rng.uniform(BOUNDS[0], BOUNDS[1], (400, 3))
    batch = SceneBatch.of([SCENE])
    got = K.clearance(batch, np.zeros(len(points), dtype=np.int64), points)
    for point, value in zip(points, got, strict=True):
        obstacles = min(
            [box_distance(b, point) for b in BOXES]
            + [cylinder_distance(c, point) for c in CYLINDERS]
        )
        walls = min(np.min(point - BOUNDS[0]), np.min(BOUNDS[1] - point))
        if obstacles > 0:
            assert value == pytest.approx(min(obstacles, walls), abs=1e-12)
        else:
            assert value <= 0.0


def test_contacts_match_numpy_reference():
    rng = np.random.default_rng(4)
    points = rng.uniform(BOUNDS[0], BOUNDS[1], (400, 3))
    batch = SceneBatch.of([SCENE])
    radius = 1.0  # large, so that many points touch something
    got = K.contacts(batch, np.zeros(len(points), dtype=np.int64), points, radius)
    assert 50 < got.hit.sum() < 400
    for i, point in enumerate(points):
        hit, depth, where, normal = K.contact_reference(BOUNDS, BOXES, CYLINDERS, point, radius)
        assert got.hit[i] == hit
        if hit:
            assert got.depth[i] == pytest.approx(depth, abs=1e-12)
            np.testing.assert_allclose(got.point[i], where, atol=1e-12)
            np.testing.assert_allclose(got.normal[i], normal, atol=1e-12)
            # the point is on the surface, one signed distance from the centre along the normal
            np.testing.assert_allclose(point - where, (radius - depth) * normal, atol=1e-12)


def test_jitted_sphere_contact_for_one_world():
    hit, depth, point, normal = K.sphere_contact(
        BOUNDS, BOXES, 2, CYLINDERS, 1, np.array([6.2, 5.0, 1.0]), R
    )
    assert hit and depth == pytest.approx(0.05)
    np.testing.assert_allclose(point, [6.0, 5.0, 1.0])
    np.testing.assert_allclose(normal, [1.0, 0.0, 0.0])
    # capacity rows past n_boxes are ignored
    hit, *_ = K.sphere_contact(BOUNDS, BOXES, 0, CYLINDERS, 0, np.array([6.2, 5.0, 1.0]), R)
    assert not hit


def test_worlds_are_independent():
    empty = Scene(BOUNDS)
    batch = SceneBatch.of([empty, SCENE])
    points = np.array([[6.2, 5.0, 1.0], [6.2, 5.0, 1.0]])
    got = K.contacts(batch, np.array([0, 1]), points, R)
    np.testing.assert_array_equal(got.hit, [False, True])


# ------------------------------------------------------------------ while flying


def _flying_into(scene, start, yaw, speed=2.0, seconds=4.0):
    batch = SceneBatch.of([scene])
    state = D.hover_state(1, np.array([start]), np.array([yaw]), D.GENERIC)
    ctrl = C.reset_controller(1, np.array([yaw]))
    rng = np.random.default_rng(0)
    setpoint = np.array([[speed, 0.0, start[2]]])
    for step in range(int(seconds / 0.1)):
        contact = F.fly(
            batch, np.zeros(1, np.int64), state, ctrl, setpoint, C.MODE_YAW_RATE,
            D.GENERIC, C.DEFAULT_CONTROLLER, C.NOISE_OFF, rng, 50, 0.002,
        )  # fmt: skip
        if contact.hit[0]:
            return step, contact, state
    return None, contact, state


def test_flying_into_a_wall_stops_at_the_contact():
    step, contact, state = _flying_into(Scene(BOUNDS), (15.0, 5.0, 1.5), 0.0)
    assert step is not None
    assert contact.substep[0] >= 0
    np.testing.assert_allclose(contact.normal[0], [-1.0, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(contact.point[0], [20.0, state[0, 1], state[0, 2]], atol=1e-12)
    # found at the first substep inside: no deeper than one substep of travel
    assert 0 < contact.depth[0] <= 2.5 * 0.002
    assert state[0, 0] == pytest.approx(20.0 - R + contact.depth[0], abs=1e-12)


def test_flying_into_a_rotated_box_and_a_moving_one():
    scene = Scene(BOUNDS, BOXES[1:2])
    start = _rotated((-4.0, 0.0, 0.0))
    _, contact, _ = _flying_into(scene, tuple(start), YAW)
    assert contact.hit[0]
    np.testing.assert_allclose(contact.normal[0], [-math.cos(YAW), -math.sin(YAW), 0.0], atol=1e-9)
    # a box that moves into a hovering drone
    mover = np.array([[0, 0, 1.0, 0.0, 0.0, 2.0, 4.0, 0.0]])  # +x, 2 m amplitude, 4 s period
    scene = Scene(BOUNDS, np.array([[5.0, 5.0, 1.5, 0.5, 0.5, 1.5, 0.0]]), movers=mover)
    batch = SceneBatch.of([scene])
    state = D.hover_state(1, np.array([[6.5, 5.0, 1.5]]), np.zeros(1))
    ctrl = C.reset_controller(1, np.zeros(1))
    hits = []
    for step in range(10):
        batch.advance(0, 0.1 * step)
        contact = F.fly(
            batch, np.zeros(1, np.int64), state, ctrl, np.array([[0.0, 0.0, 1.5]]),
            C.MODE_YAW_RATE, D.GENERIC, C.DEFAULT_CONTROLLER, C.NOISE_OFF,
            np.random.default_rng(0), 50, 0.002,
        )  # fmt: skip
        hits.append(bool(contact.hit[0]))
    # the face, x = 5.5 + 2 sin(2 pi t / 4), reaches 6.25 at t = 0.245 s: first at the 0.3 s call
    assert hits.index(True) == 3


def test_broadphase_finds_the_same_contacts_as_scanning_every_substep():
    batch = SceneBatch.of([SCENE])
    rng = np.random.default_rng(11)
    n = 8
    starts = np.column_stack(
        [rng.uniform(2, 18, n), rng.uniform(2, 8, n), rng.uniform(1.0, 3.0, n)]
    )
    state = D.hover_state(n, starts, rng.uniform(-math.pi, math.pi, n))
    state[:, D.VEL] = rng.normal(0, 3.0, (n, 3))
    ctrl = C.reset_controller(n, D.yaw_of(state[:, D.QUAT]))
    setpoints = np.column_stack([np.full(n, 3.0), rng.uniform(-1, 1, n), starts[:, 2]])
    world = np.zeros(n, dtype=np.int64)
    s1, c1, s2, c2 = state.copy(), ctrl.copy(), state.copy(), ctrl.copy()
    noise = C.NoiseConfig()
    args = (setpoints, C.MODE_YAW_RATE, D.GENERIC, C.DEFAULT_CONTROLLER, noise)
    fast = F.fly(batch, world, s1, c1, *args, np.random.default_rng(1), 400, 0.002)
    slow = F.fly_reference(batch, world, s2, c2, *args, np.random.default_rng(1), 400, 0.002)
    assert fast.hit.sum() >= 2
    np.testing.assert_array_equal(fast.hit, slow.hit)
    np.testing.assert_array_equal(fast.substep, slow.substep)
    np.testing.assert_allclose(fast.normal, slow.normal, atol=1e-6)
    np.testing.assert_allclose(s1, s2, rtol=1e-7, atol=1e-7)


def test_batched_mover_placement_is_scene_at_time_bit_for_bit():
    rng = np.random.default_rng(5)
    boxes = np.column_stack(
        [rng.uniform(2, 18, (4, 3)), rng.uniform(0.2, 1, (4, 3)), rng.uniform(-3, 3, 4)]
    )
    cyls = np.column_stack(
        [rng.uniform(2, 18, (3, 2)), rng.uniform(0.2, 1, 3), np.zeros(3), np.full(3, 2.0)]
    )
    # Two movers on box 1 (their offsets add), one on cylinder 2, one on box 3.
    movers = np.array(
        [
            [0, 1, 1.0, 0.0, 0.0, 2.0, 4.0, 0.3],
            [0, 1, 0.0, 0.6, 0.8, 0.5, 1.3, -1.0],
            [1, 2, 0.0, 0.0, 1.0, 0.7, 2.2, 2.0],
            [0, 3, 0.0, 1.0, 0.0, 1.1, 3.1, 0.0],
        ]
    )
    scenes = [
        Scene(BOUNDS, boxes, cyls, movers),
        Scene(BOUNDS, boxes[:2]),
        Scene(BOUNDS, boxes, cyls, movers[2:]),
    ]
    batch = SceneBatch.of(scenes)
    for t in (0.0, 0.2, 1.7, 33.3):
        batch.advance_worlds(np.arange(3, dtype=np.int64), np.full(3, t))
        for w, scene in enumerate(scenes):
            expected = scene.at_time(t) if len(scene.movers) else scene.at_time(0.0)
            np.testing.assert_array_equal(batch.boxes[w, : len(scene.boxes)], expected.boxes)
            np.testing.assert_array_equal(
                batch.cylinders[w, : len(scene.cylinders)], expected.cylinders
            )


def test_distance_to_obstacles_is_the_references_minimum_bit_for_bit():
    from quaddqn.sim.scene import distance_to_obstacles

    rng = np.random.default_rng(2)
    for point in rng.uniform([-2, -2, -1], [22, 12, 4], (300, 3)):
        expected = min(
            [box_distance(b, point) for b in BOXES]
            + [cylinder_distance(c, point) for c in CYLINDERS]
        )
        assert distance_to_obstacles(SCENE, point) == expected
    assert distance_to_obstacles(Scene(BOUNDS), np.zeros(3)) == np.inf


def test_prepared_flight_reuses_its_buffers_and_flies_like_fly():
    batch = SceneBatch.of([SCENE])
    world = np.zeros(2, dtype=np.int64)
    state = D.hover_state(2, np.array([[3.0, 5.0, 1.5], [10.0, 2.0, 1.0]]), np.zeros(2))
    ctrl = C.reset_controller(2, np.zeros(2))
    setpoints = np.array([[3.0, 0.4, 1.5], [2.0, -0.3, 1.0]])
    args = (C.MODE_YAW_RATE, D.GENERIC, C.DEFAULT_CONTROLLER, C.NoiseConfig(), 100, 0.002)
    prepared = F.Flight(2, *args)
    s1, c1, s2, c2 = state.copy(), ctrl.copy(), state.copy(), ctrl.copy()
    for step in range(6):
        a = F.fly(
            batch, world, s1, c1, setpoints, *args[:4], np.random.default_rng(step), *args[4:]
        )
        b = prepared(batch, world, s2, c2, setpoints, np.random.default_rng(step))
        np.testing.assert_array_equal(s1, s2)
        np.testing.assert_array_equal(c1, c2)
        for field in ("hit", "point", "normal", "depth", "substep"):
            np.testing.assert_array_equal(getattr(a, field), getattr(b, field))
    assert b is prepared.contact
