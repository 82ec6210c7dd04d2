"""Arena files: every validation rule, the built-in arenas' guarantees, layouts, export."""

from __future__ import annotations

import copy
import math
import subprocess
import sys
import tomllib
from collections import deque
from pathlib import Path

import numpy as np
import pytest
import trimesh

from quaddqn import arena
from quaddqn.errors import QuaddqnError
from quaddqn.sim.scene import Scene, distance_to_obstacles
from quaddqn.viz.mesh import arena_mesh, cylinder_sections, export_mesh, scene_mesh

ROOT = Path(__file__).resolve().parents[1]
#: The default drone's collision radius (m); the diameter is twice that.
DRONE_RADIUS_M = 0.25
DRONE_DIAMETER_M = 2 * DRONE_RADIUS_M

MINIMAL = {
    "name": "tiny",
    "bounds": {"min": [0.0, 0.0, 0.0], "max": [20.0, 10.0, 4.0]},
    "zones": {
        "A": {
            "start": [1.0, 5.0, 1.5],
            "goal": [18.0, 5.0, 1.5],
            "boxes": [{"center": [10.0, 5.0, 1.0], "size": [1.0, 2.0, 2.0], "yaw_deg": 30.0}],
            "cylinders": [{"center": [5.0, 2.0], "radius": 0.5, "top": 3.0}],
            "checkpoints": [{"position": [10.0, 8.0, 1.5], "radius_m": 1.0}],
        }
    },
}


def parse(doc: dict) -> arena.Arena:
    return arena.parse(doc, source="tiny.toml")


def mutated(path: list, value) -> dict:
    """A copy of MINIMAL with the item at ``path`` replaced (or deleted for value ``...``)."""
    doc = copy.deepcopy(MINIMAL)
    node = doc
    for key in path[:-1]:
        node = node[key]
    if value is ...:
        del node[path[-1]]
    else:
        node[path[-1]] = value
    return doc


def test_minimal_file_loads_with_half_sizes_and_radians():
    loaded = parse(MINIMAL)
    zone = loaded.zone("A")
    np.testing.assert_allclose(zone.scene.boxes[0], [10, 5, 1, 0.5, 1.0, 1.0, math.radians(30)])
    np.testing.assert_allclose(zone.scene.cylinders[0], [5, 2, 0.5, 0, 3])
    assert loaded.default_zone == "A"
    assert zone.has_goal


BAD_CASES = [
    (
        ["zones", "A", "boxes", 0, "size"],
        [1.0, -2.0, 2.0],
        "zones.A.boxes[0].size[1]: y size must be > 0",
    ),
    (
        ["zones", "A", "cylinders", 0, "radius"],
        -1,
        "zones.A.cylinders[0].radius: must be > 0, got -1",
    ),
    (["zones", "A", "cylinders", 0, "radius"], 0.0, "zones.A.cylinders[0].radius: must be > 0"),
    (["zones", "A", "cylinders", 0, "top"], -1.0, "zones.A.cylinders[0].top: must be > bottom"),
    (
        ["zones", "A", "cylinders", 0, "radius"],
        "big",
        "zones.A.cylinders[0].radius: must be a number",
    ),
    (
        ["zones", "A", "cylinders", 0, "radius"],
        True,
        "zones.A.cylinders[0].radius: must be a number",
    ),
    (
        ["zones", "A", "cylinders", 0, "radius"],
        math.inf,
        "zones.A.cylinders[0].radius: must be finite",
    ),
    (
        ["zones", "A", "cylinders", 0, "radius"],
        math.nan,
        "zones.A.cylinders[0].radius: must be finite",
    ),
    (["zones", "A", "boxes", 0, "colour"], "red", "zones.A.boxes[0].colour: unknown key"),
    (
        ["zones", "A", "boxes", 0, "center"],
        [1.0, 2.0],
        "zones.A.boxes[0].center: must be an array of 3",
    ),
    (["zones", "A", "boxes", 0, "center"], ..., "zones.A.boxes[0].center: is required"),
    (["zones", "A", "start"], ..., "zones.A.start: is required"),
    (["zones", "A", "start"], [10.0, 5.0, 1.0], "zones.A.start: (10, 5, 1) is inside or within"),
    (["zones", "A", "start"], [25.0, 5.0, 1.0], "zones.A.start: (25, 5, 1) is outside the bounds"),
    (["zones", "A", "goal"], [5.0, 2.0, 1.0], "zones.A.goal: (5, 2, 1) is inside or within"),
    (["zones", "A", "goal"], [18.0, 5.0, 9.0], "zones.A.goal: (18, 5, 9) is outside the bounds"),
    (
        ["zones", "A", "checkpoints", 0, "radius_m"],
        0,
        "zones.A.checkpoints[0].radius_m: must be > 0",
    ),
    (["zones", "A", "goals"], [[1.0, 1.0, 1.0]], "zones.A.goals: give either goal or goals"),
    (["bounds", "max"], [20.0, 0.0, 4.0], "bounds.max: y must be > min y"),
    (["bounds"], ..., "bounds: is required"),
    (["zones"], {}, "zones: must be a table with at least one zone"),
    (["zones", "A", "boxes"], {"center": [1, 1, 1]}, "zones.A.boxes: must be an array of tables"),
    (["zones", "A", "boxes", 0], 3, "zones.A.boxes[0]: must be a table"),
    (["default_zone"], "Q", "default_zone: names no zone: 'Q'"),
    (["extra"], 1, "extra: unknown key"),
    (
        ["zones", "A", "randomize"],
        {"start_xy_m": [-1.0, 0.0]},
        "zones.A.randomize.start_xy_m[0]: must be >= 0",
    ),
    (["zones", "A", "randomize"], {"obstacle_m": 1.0}, "zones.A.randomize.obstacle_m: unknown key"),
    (
        ["zones", "A", "cylinders", 0, "motion"],
        {"axis": [0, 0, 0], "amplitude": 1.0, "period": 2.0},
        "zones.A.cylinders[0].motion.axis: must not be the zero vector",
    ),
    (
        ["zones", "A", "cylinders", 0, "motion"],
        {"axis": [1, 0, 0], "amplitude": 1.0, "period": 0},
        "zones.A.cylinders[0].motion.period: must be > 0",
    ),
    (
        ["zones", "A", "boxes", 0, "center"],
        [50.0, 5.0, 1.0],
        "zones.A.boxes[0]: centre (50, 5, 1) is outside",
    ),
    (
        ["zones", "A", "bounds"],
        {"min": [0.0, 0.0, 0.0], "max": [30.0, 10.0, 4.0]},
        "zones.A.bounds: (0, 0, 0)..(30, 10, 4) reach outside the arena's bounds",
    ),
    (
        ["zones", "A", "cylinders"],
        [{"center": [1.0, 1.0], "radius": 0.1, "top": 1.0}] * 5001,
        "zones.A.cylinders: has 5001 entries; at most 5000",
    ),
]


@pytest.mark.parametrize(
    ("path", "value", "message"), BAD_CASES, ids=[c[2][:40] for c in BAD_CASES]
)
def test_every_validation_rule_names_file_and_key(path, value, message):
    with pytest.raises(QuaddqnError) as info:
        parse(mutated(path, value))
    text = str(info.value)
    assert text.startswith("tiny.toml: "), text
    assert message in text, text
    assert "\n" not in text


def test_unknown_zone_is_an_error_listing_the_zones():
    with pytest.raises(
        QuaddqnError, match=r"wobbles.toml: zones: unknown zone 'Z' \(this arena has: A, B, C, D\)"
    ):
        arena.load("wobbles").zone("Z")
    with pytest.raises(QuaddqnError, match="unknown zone 'E'"):
        arena.load("wobbles").zone_names("A,E")
    assert arena.load("wobbles").zone_names("all") == ["A", "B", "C", "D"]


def test_file_errors(tmp_path):
    bad = tmp_path / "broken.toml"
    bad.write_text("name = [unclosed\n")
    with pytest.raises(QuaddqnError, match=r"^broken.toml: not valid TOML"):
        arena.load(bad)
    with pytest.raises(QuaddqnError, match="no such arena file or built-in arena"):
        arena.load(tmp_path / "missing.toml")
    binary = tmp_path / "binary.toml"
    binary.write_bytes(b"\xff\xfe\x00garbage")
    with pytest.raises(QuaddqnError, match=r"^binary.toml: "):
        arena.load(binary)


def test_cli_prints_one_line_and_exits_2(tmp_path):
    doc = mutated(["zones", "A", "cylinders", 0, "radius"], -1)
    path = tmp_path / "user.toml"
    path.write_text(_to_toml(doc))
    result = subprocess.run(
        [
            sys.executable,
            "-m",
            "quaddqn.cli",
            "arena",
            "show",
            str(path),
            "--out",
            str(tmp_path / "map.png"),
        ],
        capture_output=True,
        text=True,
    )
    assert result.returncode == 2
    lines = result.stderr.strip().splitlines()
    assert lines == ["quaddqn: error: user.toml: zones.A.cylinders[0].radius: must be > 0, got -1"]
    assert not (tmp_path / "map.png").exists()


def _to_toml(doc: dict) -> str:
    """A tiny TOML writer for the test documents (tables, arrays of tables, numbers, strings)."""

    def value(v):
        if isinstance(v, str):
            return f'"{v}"'
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, list):
            return "[" + ", ".join(value(x) for x in v) + "]"
        if isinstance(v, dict):
            return "{ " + ", ".join(f"{k} = {value(x)}" for k, x in v.items()) + " }"
        return repr(float(v))

    lines: list[str] = []

    def table(prefix: str, node: dict):
        scalars = {
            k: v
            for k, v in node.items()
            if not isinstance(v, dict)
            and not (isinstance(v, list) and v and isinstance(v[0], dict))
        }
        if prefix:
            lines.append(f"[{prefix}]")
        lines.extend(f"{k} = {value(v)}" for k, v in scalars.items())
        for k, v in node.items():
            key = f"{prefix}.{k}" if prefix else k
            if isinstance(v, dict):
                table(key, v)
            elif isinstance(v, list) and v and isinstance(v[0], dict):
                for item in v:
                    lines.append(f"[[{key}]]")
                    lines.extend(f"{ik} = {value(iv)}" for ik, iv in item.items())

    table("", doc)
    return "\n".join(lines) + "\n"


def test_toml_writer_round_trips_the_minimal_document():
    assert tomllib.loads(_to_toml(MINIMAL)) == MINIMAL


# --------------------------------------------------------------------------- built-in arenas


def builtin_zones():
    return [(name, zone) for name in arena.builtin_names() for zone in arena.load(name).zones]


def test_builtin_arenas_are_the_papers():
    assert arena.builtin_names() == ["blocks", "fields", "wobbles"]
    wobbles = arena.load("wobbles")
    assert list(wobbles.zones) == ["A", "B", "C", "D"]
    assert len(wobbles.zone("A").scene.cylinders) >= 5 and len(wobbles.zone("A").scene.boxes) == 0
    assert len(wobbles.zone("B").scene.boxes) >= 3 and len(wobbles.zone("B").scene.cylinders) == 0
    d = wobbles.zone("D")
    assert len(d.scene.boxes) >= 3 and len(d.scene.cylinders) >= 5 and len(d.checkpoints) >= 3
    assert len(d.scene.movers) >= 1
    blocks = arena.load("blocks")
    assert not blocks.zone("avoid").has_goal
    goals = blocks.zone("goals")
    assert len(goals.goals) > 1
    np.testing.assert_allclose(goals.start[:2], (blocks.bounds[0, :2] + blocks.bounds[1, :2]) / 2)


def _free_grid(scene: Scene, z: float, margin: float, cell: float):
    """Occupancy of the flight slice at height ``z``: True where a sphere of ``margin`` fits."""
    lo, hi = scene.bounds
    xs = np.arange(lo[0] + cell / 2, hi[0], cell)
    ys = np.arange(lo[1] + cell / 2, hi[1], cell)
    free = np.zeros((len(xs), len(ys)), dtype=bool)
    for i, x in enumerate(xs):
        for j, y in enumerate(ys):
            p = np.array([x, y, z])
            inside = np.all(p - lo >= margin) and np.all(hi - p >= margin)
            free[i, j] = inside and distance_to_obstacles(scene, p) >= margin
    return xs, ys, free


def _reachable(free: np.ndarray, start: tuple, goal_mask: np.ndarray) -> np.ndarray:
    """Cells of ``goal_mask`` reachable from ``start`` through free cells (4-connected)."""
    seen = np.zeros_like(free)
    queue = deque([start])
    seen[start] = True
    while queue:
        i, j = queue.popleft()
        for di, dj in ((1, 0), (-1, 0), (0, 1), (0, -1)):
            a, b = i + di, j + dj
            if 0 <= a < free.shape[0] and 0 <= b < free.shape[1] and free[a, b] and not seen[a, b]:
                seen[a, b] = True
                queue.append((a, b))
    return seen & goal_mask


@pytest.mark.parametrize(("name", "zone_name"), builtin_zones())
def test_every_zone_has_a_route_with_twice_the_drone_diameter_of_clearance(name, zone_name):
    """A corridor of width 2 x diameter: route points keep one diameter from every surface."""
    zone = arena.load(name).zone(zone_name)
    z = zone.start[2]
    xs, ys, free = _free_grid(zone.scene, z, margin=DRONE_DIAMETER_M, cell=0.25)

    def cell(p):
        return int(np.argmin(np.abs(xs - p[0]))), int(np.argmin(np.abs(ys - p[1])))

    def disk(p, r):
        gx, gy = np.meshgrid(xs, ys, indexing="ij")
        return free & ((gx - p[0]) ** 2 + (gy - p[1]) ** 2 <= r**2)

    waypoints = [(p[:3], p[3]) for p in zone.checkpoints]
    waypoints += [(g, zone.goal_radius_m) for g in zone.goals[:1]]
    if not waypoints:  # avoid-only: enough free room around the start to circle
        assert disk(zone.start, 3.0).sum() > 0.8 * math.pi * 9 / 0.25**2
        return
    here = cell(zone.start)
    assert free[here], "the start itself lacks clearance"
    for point, radius in waypoints:
        reached = _reachable(free, here, disk(point, radius))
        assert reached.any(), f"no route with clearance to {point}"
        here = tuple(np.argwhere(reached)[0])
    for goal in zone.goals[1:]:
        assert _reachable(free, cell(zone.start), disk(goal, zone.goal_radius_m)).any()


def _segment_blocked(scene: Scene, a: np.ndarray, b: np.ndarray, radius: float) -> bool:
    return any(
        distance_to_obstacles(scene, a + t * (b - a)) < radius for t in np.linspace(0.0, 1.0, 400)
    )


@pytest.mark.parametrize("zone_name", ["B", "D"])
def test_straight_line_from_start_to_goal_is_blocked(zone_name):
    zone = arena.load("wobbles").zone(zone_name)
    assert _segment_blocked(zone.scene, zone.start, zone.goals[0], DRONE_RADIUS_M)
    rng = np.random.default_rng(7)
    for _ in range(20):
        episode = arena.sample_episode(zone, rng)
        assert _segment_blocked(episode.scene, episode.start, episode.goal, DRONE_RADIUS_M)


@pytest.mark.parametrize(("name", "zone_name"), builtin_zones())
def test_layouts_are_reproducible_and_keep_clearance(name, zone_name):
    zone = arena.load(name).zone(zone_name)
    first = [arena.sample_episode(zone, np.random.default_rng(3)) for _ in range(2)]
    np.testing.assert_array_equal(first[0].scene.boxes, first[1].scene.boxes)
    np.testing.assert_array_equal(first[0].start, first[1].start)
    rng = np.random.default_rng(11)
    layouts = [arena.sample_episode(zone, rng) for _ in range(30)]
    for ep in layouts:
        assert distance_to_obstacles(ep.scene, ep.start) >= arena.POINT_CLEARANCE_M
        if ep.goal is not None:
            assert distance_to_obstacles(ep.scene, ep.goal) >= arena.POINT_CLEARANCE_M
    starts = np.array([ep.start for ep in layouts])
    if max(zone.randomize.start_xy_m) > 0:
        assert starts[:, :2].std(axis=0).max() > 0.05, "the start should vary between episodes"


# --------------------------------------------------------------------------- mesh export


@pytest.mark.parametrize(("name", "zone_name"), builtin_zones())
def test_mesh_bounds_equal_the_zone_bounds(name, zone_name):
    zone = arena.load(name).zone(zone_name)
    mesh = scene_mesh(zone.scene)
    np.testing.assert_allclose(mesh.bounds, zone.scene.bounds, atol=1e-9)


def test_cylinder_tessellation_error_is_under_a_centimetre():
    for radius in (0.05, 0.3, 0.6, 2.0, 10.0):
        n = cylinder_sections(radius)
        assert radius * (1 - math.cos(math.pi / n)) <= 0.01


@pytest.mark.parametrize("suffix", [".glb", ".obj", ".stl"])
def test_export_round_trip(tmp_path, suffix):
    loaded = arena.load("wobbles")
    out = tmp_path / f"wobbles{suffix}"
    exported = export_mesh(loaded, list(loaded.zones), out)
    back = trimesh.load(out, force="mesh")
    np.testing.assert_allclose(back.bounds, loaded.bounds, atol=1e-5)
    assert len(back.faces) == len(exported.faces)
    assert not list(tmp_path.glob(".*.tmp"))


def test_export_rejects_unknown_format(tmp_path):
    with pytest.raises(QuaddqnError, match=r"wobbles.fbx: --out: unknown mesh format"):
        export_mesh(arena.load("wobbles"), ["A"], tmp_path / "wobbles.fbx")


def test_zones_sharing_geometry_export_once():
    blocks = arena.load("blocks")
    both = arena_mesh(blocks, ["goals", "avoid"])
    one = arena_mesh(blocks, ["goals"])
    assert len(both.faces) == len(one.faces)


# --------------------------------------------------------------------------- installed copy


def test_builtin_arenas_load_by_name_from_an_installed_copy(tmp_path):
    """A plain (non-editable) install carries the arena files as package data."""
    target = tmp_path / "site"
    subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "install",
            "--quiet",
            "--no-deps",
            "--target",
            str(target),
            str(ROOT),
        ],
        check=True,
        capture_output=True,
    )
    assert (target / "quaddqn" / "arenas" / "wobbles.toml").is_file()
    code = (
        "import quaddqn.arena as a; print(a.builtin_dir()); "
        "print(sorted(a.load('wobbles').zones), sorted(a.load('blocks').zones))"
    )
    result = subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        cwd=tmp_path,
        env={"PYTHONPATH": str(target), "PATH": "/usr/bin:/bin"},
        check=True,
    )
    first, second = result.stdout.strip().splitlines()
    assert first.startswith(str(target))
    assert second == "['A', 'B', 'C', 'D'] ['avoid', 'goals']"
