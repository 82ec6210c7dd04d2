"""The depth camera against a brute-force NumPy reference, trimesh ray queries on the exported
mesh, and analytic depths."""

from __future__ import annotations

import math

import numpy as np
import pytest
from click.testing import CliRunner
from trimesh.ray.ray_triangle import RayMeshIntersector
from trimesh.transformations import quaternion_matrix

from quaddqn import arena
from quaddqn.cli import main
from quaddqn.errors import QuaddqnError
from quaddqn.sim.raycast import Camera, DepthNoise, DepthRenderer, render_reference, render_scene
from quaddqn.sim.scene import Scene, SceneBatch, distance_to_obstacles
from quaddqn.viz.mesh import TESSELLATION_TOLERANCE_M, scene_mesh

ATOL_M = 1e-5
SMALL = Camera(width=24, height=18)
#: Odd sizes put the centre column and row exactly on the optical axis.
ODD = Camera(width=9, height=7)


def quat(roll_deg: float = 0.0, pitch_deg: float = 0.0, yaw_deg: float = 0.0) -> np.ndarray:
    """Hamilton (w, x, y, z) of yaw about z, then pitch about y, then roll about x (body ZYX)."""
    r, p, y = (math.radians(a) / 2.0 for a in (roll_deg, pitch_deg, yaw_deg))
    cr, sr = math.cos(r), math.sin(r)
    cp, sp = math.cos(p), math.sin(p)
    cy, sy = math.cos(y), math.sin(y)
    return np.array(
        [
            cr * cp * cy + sr * sp * sy,
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
        ]
    )


def random_scene(rng: np.random.Generator, n_boxes: int, n_cylinders: int) -> Scene:
    """Rotated boxes and cylinders of random size and height, some poking through the walls."""
    lo = np.array([rng.uniform(-5, 5), rng.uniform(-5, 5), 0.0])
    hi = lo + [rng.uniform(8, 30), rng.uniform(8, 30), rng.uniform(3, 6)]
    centre = rng.uniform(lo - 1.0, hi + 1.0, (n_boxes, 3))
    half = rng.uniform(0.1, 2.0, (n_boxes, 3))
    boxes = np.column_stack([centre, half, rng.uniform(-np.pi, np.pi, n_boxes)])
    z0 = rng.uniform(lo[2] - 1.0, hi[2] - 1.0, n_cylinders)
    cylinders = np.column_stack(
        [
            rng.uniform(lo[0] - 1.0, hi[0] + 1.0, n_cylinders),
            rng.uniform(lo[1] - 1.0, hi[1] + 1.0, n_cylinders),
            rng.uniform(0.1, 1.5, n_cylinders),
            z0,
            z0 + rng.uniform(0.5, 5.0, n_cylinders),
        ]
    )
    return Scene(np.array([lo, hi]), boxes, cylinders)


def random_poses(
    rng: np.random.Generator, scene: Scene, n: int, tilt_deg: float = 60.0, free_m: float = -1.0
) -> tuple[np.ndarray, np.ndarray]:
    """Positions inside the bounds (clear of obstacles by ``free_m`` if >= 0), any attitude."""
    lo, hi = scene.bounds
    positions, quats = [], []
    while len(positions) < n:
        p = rng.uniform(lo, hi)
        if free_m >= 0 and distance_to_obstacles(scene, p) <= free_m:
            continue
        positions.append(p)
        roll, pitch = rng.uniform(-tilt_deg, tilt_deg, 2)
        quats.append(quat(roll, pitch, rng.uniform(-180, 180)))
    return np.array(positions), np.array(quats)


def render(scene: Scene, positions, quats, camera: Camera = SMALL) -> np.ndarray:
    positions = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
    quats = np.asarray(quats, dtype=np.float64).reshape(-1, 4)
    renderer = DepthRenderer(SceneBatch.of([scene]), camera)
    return renderer.render(np.zeros(len(positions), dtype=np.int64), positions, quats)


def pixel_tangents(camera: Camera) -> tuple[np.ndarray, np.ndarray]:
    """Image-left and image-up tangents ``(H, W)`` of every pixel centre of a front camera."""
    focal = (camera.width / 2) / math.tan(math.radians(camera.hfov_deg) / 2)
    left = -(np.arange(camera.width) + 0.5 - camera.width / 2) / focal
    up = -(np.arange(camera.height) + 0.5 - camera.height / 2) / focal
    return np.broadcast_to(left, (camera.height, camera.width)), np.broadcast_to(
        up[:, None], (camera.height, camera.width)
    )


# ------------------------------------------------------------------ against the NumPy reference


@pytest.mark.parametrize(
    "camera",
    [SMALL, Camera(width=20, height=12, planar=True), Camera(width=16, height=10, rig="wide"),
     Camera(width=15, height=15, hfov_deg=120.0, max_range_m=8.0, near_m=0.5)],
    ids=["perspective", "planar", "wide", "wide-fov-short-range"],
)  # fmt: skip
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_matches_reference_on_random_scenes(camera: Camera, seed: int) -> None:
    rng = np.random.default_rng(seed)
    scenes = [random_scene(rng, 6, 6), random_scene(rng, 0, 12), random_scene(rng, 15, 0)]
    batch = SceneBatch.of(scenes, max_boxes=20, max_cylinders=20)
    renderer = DepthRenderer(batch, camera)
    worlds = rng.integers(0, len(scenes), 12)
    poses = [random_poses(rng, scenes[w], 1) for w in worlds]
    positions = np.concatenate([p for p, _ in poses])
    quats = np.concatenate([q for _, q in poses])
    frames = renderer.render(worlds, positions, quats)
    for n, w in enumerate(worlds):
        expected = render_reference(scenes[w], positions[n], quats[n], camera)[0]
        np.testing.assert_allclose(frames[n], expected, rtol=0, atol=ATOL_M)


def test_matches_reference_at_full_size_on_wobbles() -> None:
    rng = np.random.default_rng(7)
    scene = arena.load("wobbles").zone("D").scene
    positions, quats = random_poses(rng, scene, 6, tilt_deg=30.0, free_m=0.2)
    frames = render(scene, positions, quats, Camera())
    np.testing.assert_allclose(
        frames, render_reference(scene, positions, quats, Camera()), rtol=0, atol=ATOL_M
    )


def test_vertical_and_steep_rays_match_reference() -> None:
    """Straight down and up (every azimuth in view), and rays exactly vertical."""
    rng = np.random.default_rng(3)
    scene = random_scene(rng, 8, 8)
    positions, _ = random_poses(rng, scene, 6)
    quats = [quat(0, 90, 0), quat(0, -90, 30), quat(90, 0, 0), quat(0, 89.9, 10),
             quat(45, 80, 0), quat(180, 0, 0)]  # fmt: skip
    for camera in (ODD, SMALL):
        np.testing.assert_allclose(
            render(scene, positions, quats, camera),
            render_reference(scene, positions, quats, camera),
            rtol=0,
            atol=ATOL_M,
        )


def test_grazing_rays_and_rays_along_faces_and_grid_lines() -> None:
    """Rays tangent to cylinders, along box faces, along the culling grid's cell boundaries
    (multiples of 2.5 m here) and along azimuth-wedge boundaries (multiples of 45 deg)."""
    cylinders = np.array([[10.0, 5.0, 1.0, 0.0, 3.0], [10.0, 12.5, 0.5, 1.0, 2.0]])
    boxes = np.array([[5.0, 15.0, 1.5, 1.0, 0.5, 1.5, 0.0], [15.0, 15.0, 1.5, 1.0, 1.0, 1.5, 0.0],
                      [17.5, 7.5, 1.5, 1.0, 1.0, 1.5, math.pi / 4]])  # fmt: skip
    scene = Scene(np.array([[0.0, 0.0, 0.0], [20.0, 20.0, 3.0]]), boxes, cylinders)
    positions = [
        [2.0, 6.0, 1.5],  # centre column tangent to cylinder 0 (y = 5 + 1) at yaw 0
        [2.0, 4.0, 1.5],  # ... and at y = 5 - 1
        [2.0, 15.5, 1.5],  # along the face y = 15.5 of box 0
        [2.0, 14.5, 1.5],  # along the face y = 14.5
        [5.0, 10.0, 3.0],  # on the ceiling plane, on a grid line x = 5
        [7.5, 12.5, 1.5],  # on a grid corner
        [10.0, 12.6, 0.9],  # below cylinder 1, under its bottom cap
        [10.45, 12.95, 1.5],  # inside cylinder 1's bounding square, outside the cylinder
        [16.0, 9.0, 1.5],  # looking at the rotated box's edge
    ]
    quats = [quat(0.0, pitch, yaw) for yaw in (0, 45, 90, 135, 180, -90, -45) for pitch in (0, 45)]
    for position in positions:
        np.testing.assert_allclose(
            render(scene, [position] * len(quats), quats, ODD),
            render_reference(scene, [position] * len(quats), quats, ODD),
            rtol=0,
            atol=ATOL_M,
        )


def test_poses_at_the_arena_edge() -> None:
    rng = np.random.default_rng(5)
    scene = random_scene(rng, 5, 5)
    lo, hi = scene.bounds
    mid = (lo + hi) / 2
    positions = [lo, hi, [lo[0], mid[1], mid[2]], [mid[0], hi[1], mid[2]], [mid[0], mid[1], lo[2]],
                 [lo[0] + 1e-9, mid[1], mid[2]], [hi[0] - 1e-6, lo[1] + 1e-6, mid[2]]]  # fmt: skip
    quats = [quat(*rng.uniform(-45, 45, 2), rng.uniform(-180, 180)) for _ in positions]
    np.testing.assert_allclose(
        render(scene, positions, quats),
        render_reference(scene, positions, quats, SMALL),
        rtol=0,
        atol=ATOL_M,
    )


def test_camera_in_a_solid_reads_near() -> None:
    scene = Scene(
        np.array([[0.0, 0.0, 0.0], [10.0, 10.0, 4.0]]),
        np.array([[3.0, 3.0, 1.0, 0.5, 0.5, 1.0, 0.3]]),
        np.array([[7.0, 7.0, 0.5, 0.0, 2.0]]),
    )
    positions = [[3.1, 2.9, 1.0], [7.2, 6.9, 1.0], [-1.0, 5.0, 2.0], [5.0, 5.0, 4.5]]
    frames = render(scene, positions, [quat(10, 20, 30)] * 4)
    assert np.all(frames == np.float32(SMALL.near_m))


# ------------------------------------------------------------------ analytic depths


@pytest.mark.parametrize("roll_deg", [0.0, 30.0])
def test_wall_facing_the_camera(roll_deg: float) -> None:
    """A wall at distance d: perspective depth d / cos(angle to the axis); planar depth d."""
    d = 4.0
    scene = Scene(np.array([[-50.0, -50.0, -50.0], [d, 50.0, 50.0]]))
    camera = Camera(width=16, height=12, hfov_deg=90.0)
    left, up = pixel_tangents(camera)
    q = quat(roll_deg, 0.0, 0.0)
    perspective = render(scene, [0.0, 0.0, 0.0], q, camera)[0]
    planar = render(scene, [0.0, 0.0, 0.0], q, Camera(width=16, height=12, planar=True))[0]
    np.testing.assert_allclose(perspective, d * np.sqrt(1 + left**2 + up**2), rtol=1e-6)
    np.testing.assert_allclose(planar, np.full_like(planar, d), rtol=1e-6)


def test_floor_seen_by_a_pitched_camera() -> None:
    """Pitched 30 deg nose down at height h, a ray with world dz < 0 meets the floor at h / -dz;
    row 0 is the top of the image and looks up, above the horizon."""
    h, pitch = 2.0, math.radians(30.0)
    scene = Scene(np.array([[-1e3, -1e3, 0.0], [1e3, 1e3, 1e3]]))
    camera = Camera(width=12, height=16, hfov_deg=100.0, max_range_m=20.0)
    left, up = pixel_tangents(camera)
    # Body ray (1, left, up) pitched down: z = -sin(pitch) + cos(pitch) * up.
    dz = (-math.sin(pitch) + math.cos(pitch) * up) / np.sqrt(1 + left**2 + up**2)
    with np.errstate(divide="ignore"):
        expected = np.where(dz < 0, np.minimum(h / -dz, 20.0), 20.0)
    depth = render(scene, [0.0, 0.0, h], quat(0.0, 30.0, 0.0), camera)[0]
    np.testing.assert_allclose(depth, expected, rtol=1e-6)
    assert depth[0].min() == 20.0 and depth[-1].max() < 20.0


def test_left_of_the_image_is_body_left() -> None:
    """A wall 2 m to the body's left (+y) is seen in the left columns; yawed 90 deg to face it,
    it is 2 m ahead on the optical axis."""
    scene = Scene(np.array([[-30.0, -30.0, -30.0], [30.0, 2.0, 30.0]]))
    depth = render(scene, [0.0, 0.0, 0.0], quat(), ODD)[0]
    assert depth[:, 0].max() < 5.0 and depth[:, -1].min() == ODD.max_range_m
    depth = render(scene, [0.0, 0.0, 0.0], quat(0, 0, 90), ODD)[0]
    assert depth[3, 4] == pytest.approx(2.0)


def test_wide_rig_is_left_front_right() -> None:
    rng = np.random.default_rng(11)
    scene = random_scene(rng, 6, 6)
    positions, quats = random_poses(rng, scene, 3, tilt_deg=20.0, free_m=0.1)
    wide = render(scene, positions, quats, Camera(width=10, height=8, rig="wide"))
    front = Camera(width=10, height=8)
    for n, (p, q) in enumerate(zip(positions, quats, strict=True)):
        for block, yaw in enumerate((90.0, 0.0, -90.0)):
            turned = quat_multiply(q, quat(0.0, 0.0, yaw))
            np.testing.assert_allclose(
                wide[n, :, 10 * block : 10 * (block + 1)],
                render(scene, p, turned, front)[0],
                rtol=0,
                atol=ATOL_M,
            )


def quat_multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = b
    return np.array([
        w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
        w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
        w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
        w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
    ])  # fmt: skip


def test_range_and_near_clamps() -> None:
    scene = Scene(np.array([[-100.0, -100.0, -100.0], [100.0, 0.05, 100.0]]))
    depth = render(scene, [0.0, 0.0, 0.0], quat(0, 0, 90), ODD)[0]  # a wall 5 cm ahead
    assert np.all(depth == np.float32(ODD.near_m))
    depth = render(scene, [0.0, 0.0, 0.0], quat(0, 0, -90), ODD)[0]  # nothing within 20 m
    assert np.all(depth == np.float32(ODD.max_range_m))


# ------------------------------------------------------------------ against trimesh


def mesh_depth(scene: Scene, position, q, camera: Camera) -> tuple[np.ndarray, np.ndarray]:
    """Distance to the first triangle of ``scene_mesh`` along each pixel ray, and the cosine of
    the incidence there, from trimesh's own ray-triangle engine."""
    mesh = scene_mesh(scene)
    dirs = camera.rays()[0].reshape(-1, 3) @ quaternion_matrix(q)[:3, :3].T
    origins = np.tile(position, (len(dirs), 1))
    faces, rays, locations = RayMeshIntersector(mesh).intersects_id(
        origins, dirs, multiple_hits=True, return_locations=True
    )
    distance = np.full(len(dirs), np.inf)
    cosine = np.ones(len(dirs))
    along = np.linalg.norm(locations - origins[rays], axis=1)
    for ray in np.unique(rays):
        hits = np.flatnonzero(rays == ray)
        first = hits[np.argmin(along[hits])]
        distance[ray] = along[first]
        cosine[ray] = abs(mesh.face_normals[faces[first]] @ dirs[ray])
    return np.clip(distance, camera.near_m, camera.max_range_m), cosine


def near_a_cylinder_silhouette(
    scene: Scene, position, q, camera: Camera, band: float
) -> np.ndarray:
    """Rays whose line passes within ``band`` of a cylinder's side or rim, where polygon and
    circle may disagree on hit or miss."""
    dirs = camera.rays()[0].reshape(-1, 3) @ quaternion_matrix(q)[:3, :3].T
    near = np.zeros(len(dirs), dtype=bool)
    for cx, cy, radius, z0, z1 in scene.cylinders:
        v = np.array([cx, cy]) - np.asarray(position)[:2]
        h = np.hypot(dirs[:, 0], dirs[:, 1])
        with np.errstate(invalid="ignore", divide="ignore"):
            miss_distance = np.abs(v[0] * dirs[:, 1] - v[1] * dirs[:, 0]) / h
        near |= np.abs(miss_distance - radius) < band
        for z in (z0, z1):
            with np.errstate(divide="ignore", invalid="ignore"):
                t = (z - position[2]) / dirs[:, 2]
                rim = np.hypot(position[0] + t * dirs[:, 0] - cx, position[1] + t * dirs[:, 1] - cy)
            near |= (t > 0) & (np.abs(rim - radius) < band)
    return near


def test_matches_trimesh_within_tessellation_error() -> None:
    rng = np.random.default_rng(21)
    camera = Camera(width=32, height=24)
    scenes = [arena.load("wobbles").zone("D").scene, random_scene(rng, 6, 6)]
    compared = 0
    for scene in scenes:
        positions, quats = random_poses(rng, scene, 2, tilt_deg=25.0, free_m=0.3)
        for p, q in zip(positions, quats, strict=True):
            ours = render(scene, p, q, camera)[0].reshape(-1)
            theirs, cosine = mesh_depth(scene, p, q, camera)
            keep = ~near_a_cylinder_silhouette(scene, p, q, camera, 2 * TESSELLATION_TOLERANCE_M)
            bound = TESSELLATION_TOLERANCE_M / np.maximum(cosine, 0.05) + 1e-4
            assert np.all(np.abs(ours - theirs)[keep] <= bound[keep])
            assert keep.mean() > 0.95
            compared += keep.sum()
    assert compared > 0.9 * 4 * camera.width * camera.height


# ------------------------------------------------------------------ moving obstacles


def test_moving_obstacles_after_advance_without_rebuild() -> None:
    """Movers that travel far (10 m) beside a short-range camera (3 m) are found at their
    current place after batch.advance, without a version bump."""
    # Box 0 sweeps along x, cylinder 1 along y and z.
    movers = np.array([[0, 0, 1.0, 0.0, 0.0, 10.0, 4.0, 0.0], [1, 1, 0.0, 0.6, 0.8, 5.0, 3.0, 1.0]])
    scene = Scene(
        np.array([[0.0, 0.0, 0.0], [40.0, 20.0, 8.0]]),
        np.array([[20.0, 10.0, 2.0, 0.5, 2.0, 2.0, 0.4], [5.0, 5.0, 1.0, 1.0, 1.0, 1.0, 0.0]]),
        np.array([[30.0, 15.0, 0.7, 0.0, 3.0], [12.0, 10.0, 1.0, 1.0, 3.0]]),
        movers,
    )
    other = random_scene(np.random.default_rng(2), 3, 3)
    batch = SceneBatch.of([other, scene], max_boxes=4, max_cylinders=4)
    camera = Camera(width=24, height=18, max_range_m=3.0)
    renderer = DepthRenderer(batch, camera)
    version = batch.version.copy()
    for time_s in (0.0, 0.7, 1.3, 2.9, 11.0):
        batch.advance(1, time_s)
        moved = scene.at_time(time_s)
        box, cylinder = moved.boxes[0, :3], moved.cylinders[1, [0, 1, 3]] + [0.0, 0.0, 1.0]
        # Look at each mover from 2.5 m west of it, and from two fixed places.
        positions = np.array([box - [2.5, 0, 0], cylinder - [2.5, 0, 0], [15, 10, 2], [8, 9, 2]])
        quats = [quat(0, 5, 0), quat(5, 0, 10), quat(0, 0, 0), quat(0, 0, 180)]
        frames = renderer.render(np.ones(4, dtype=np.int64), positions, quats)
        expected = render_reference(moved, positions, quats, camera)
        np.testing.assert_allclose(frames, expected, rtol=0, atol=ATOL_M)
        assert frames[:2].min() < 2.6  # both movers are in view
    assert np.array_equal(batch.version, version)
    batch.set_world(1, other)  # a new layout in the same slot is picked up
    positions, quats = random_poses(np.random.default_rng(4), other, 4)
    np.testing.assert_allclose(
        renderer.render(np.ones(4, dtype=np.int64), positions, quats),
        render_reference(other, positions, quats, camera),
        rtol=0,
        atol=ATOL_M,
    )


def test_render_checks_its_arguments() -> None:
    scene = random_scene(np.random.default_rng(0), 1, 1)
    renderer = DepthRenderer(SceneBatch.of([scene]), SMALL)
    with pytest.raises(ValueError, match="world indices"):
        renderer.render(np.array([1]), np.zeros((1, 3)), np.array([[1.0, 0, 0, 0]]))
    with pytest.raises(ValueError, match="positions"):
        renderer.render(np.array([0, 0]), np.zeros((1, 3)), np.array([[1.0, 0, 0, 0]]))
    with pytest.raises(ValueError, match="out"):
        renderer.render(np.array([0]), np.zeros((1, 3)), np.array([[1.0, 0, 0, 0]]), np.zeros(3))


@pytest.mark.parametrize(
    "kwargs, key",
    [({"width": 0}, "width"), ({"hfov_deg": 180.0}, "hfov_deg"), ({"near_m": 30.0}, "near_m"),
     ({"rig": "fisheye"}, "rig")],
)  # fmt: skip
def test_camera_rejects_bad_settings(kwargs: dict, key: str) -> None:
    with pytest.raises(QuaddqnError, match=key):
        Camera(**kwargs)


def test_camera_shapes() -> None:
    assert Camera().image_shape == (84, 84)
    assert Camera(rig="wide").image_shape == (84, 252)
    assert Camera(width=160, height=90).vfov_deg == pytest.approx(
        2 * math.degrees(math.atan(90 / 160))
    )


# ------------------------------------------------------------------ noise


def test_noise_is_reproducible_from_the_seed() -> None:
    depth = np.linspace(0.5, 19.0, 84 * 84, dtype=np.float32).reshape(84, 84)
    noise = DepthNoise(sigma_rel=0.05, dropout=0.1)
    a = noise.apply(depth, np.random.default_rng(3), Camera())
    b = noise.apply(depth, np.random.default_rng(3), Camera())
    c = noise.apply(depth, np.random.default_rng(4), Camera())
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    assert a.dtype == np.float32 and a.shape == depth.shape


def test_noise_statistics_and_clipping() -> None:
    depth = np.full((200, 200), 5.0, dtype=np.float32)
    camera = Camera()
    noisy = DepthNoise(sigma_rel=0.1).apply(depth, np.random.default_rng(0), camera)
    assert np.std(noisy / 5.0 - 1.0) == pytest.approx(0.1, rel=0.05)
    dropped = DepthNoise(dropout=0.2).apply(depth, np.random.default_rng(0), camera)
    assert np.mean(dropped == camera.max_range_m) == pytest.approx(0.2, abs=0.01)
    clipped = DepthNoise(range_m=4.0).apply(depth, np.random.default_rng(0), camera)
    assert np.all(clipped == 4.0)
    zeroed = DepthNoise(dropout=1.0, dropout_m=0.0).apply(depth, np.random.default_rng(0), camera)
    assert np.all(zeroed == np.float32(camera.near_m))


def test_noise_off_draws_nothing() -> None:
    rng = np.random.default_rng(9)
    state = rng.bit_generator.state
    depth = np.full((4, 4), 3.0, dtype=np.float32)
    assert np.array_equal(DepthNoise().apply(depth, rng, Camera()), depth)
    assert rng.bit_generator.state == state


# ------------------------------------------------------------------ CLI


def test_cli_depth_writes_png_and_npy(tmp_path) -> None:
    runner = CliRunner()
    png, npy = tmp_path / "d.png", tmp_path / "d.npy"
    pose = ["--pose", "2,68,1.5,30"]
    result = runner.invoke(main, ["arena", "depth", "wobbles", "--zone", "D", *pose, "--out", png])
    assert result.exit_code == 0, result.output
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    result = runner.invoke(main, ["arena", "depth", "wobbles", "--zone", "D", *pose, "--out", npy])
    assert result.exit_code == 0, result.output
    depth = np.load(npy)
    scene = arena.load("wobbles").zone("D").scene
    assert depth.shape == (84, 84) and depth.dtype == np.float32
    np.testing.assert_array_equal(depth, render_scene(scene, [2, 68, 1.5], quat(0, 0, 30)))


@pytest.mark.parametrize(
    "args, flag",
    [(["--pose", "1,2,3", "--out", "d.npy"], "--pose"),
     (["--pose", "1,2,3,x", "--out", "d.npy"], "--pose"),
     (["--pose", "2,68,1.5,0", "--out", "d.jpg"], "--out")],
)  # fmt: skip
def test_cli_depth_rejects_bad_flags(tmp_path, args: list[str], flag: str) -> None:
    args = [str(tmp_path / a) if a.startswith("d.") else a for a in args]
    result = CliRunner().invoke(main, ["arena", "depth", "wobbles", "--zone", "D", *args])
    assert result.exit_code == 2
    assert flag in result.output


def test_threaded_and_single_thread_paths_agree() -> None:
    rng = np.random.default_rng(8)
    scene = random_scene(rng, 5, 5)
    positions, quats = random_poses(rng, scene, 5)
    batch = SceneBatch.of([scene])
    world = np.zeros(5, dtype=np.int64)
    threaded = DepthRenderer(batch, SMALL, parallel_min_poses=1)
    alone = DepthRenderer(batch, SMALL, parallel_min_poses=99)
    for n in (1, 5):  # bands of rows of one frame, whole frames a thread
        np.testing.assert_array_equal(
            threaded.render(world[:n], positions[:n], quats[:n]),
            alone.render(world[:n], positions[:n], quats[:n]),
        )


# ------------------------------------------------------------------ bench


def test_bench_render_reports_its_figures() -> None:
    from quaddqn.bench.render import run

    result = run(poses=2, window_s=0.01, repeats=1)
    keys = ["frames_per_s", "frames_per_s_n1", "frames_per_s_1thread", "threads"]
    keys += ["obstacle_cost_ratio", "obstacle_cost_ratio_same_room", "reference_frames_per_s"]
    assert all(result[key] > 0 for key in keys)
