"""Arena geometry as triangle meshes (trimesh): for export and as an independent ray reference."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import trimesh

from quaddqn.arena import Arena
from quaddqn.errors import QuaddqnError
from quaddqn.sim.scene import Scene

#: Largest gap (m) between a true cylinder and its tessellation (the polygon's sagitta).
TESSELLATION_TOLERANCE_M = 0.004
MESH_SUFFIXES = (".glb", ".gltf", ".obj", ".stl", ".ply", ".off")


def cylinder_sections(radius_m: float, tolerance_m: float = TESSELLATION_TOLERANCE_M) -> int:
    """Polygon sides so that ``radius * (1 - cos(pi / n)) <= tolerance``; at least 16."""
    ratio = min(tolerance_m / radius_m, 1.0)
    return max(16, math.ceil(math.pi / math.acos(1.0 - ratio)))


def _box_transform(cx: float, cy: float, cz: float, yaw: float) -> np.ndarray:
    transform = trimesh.transformations.rotation_matrix(yaw, [0.0, 0.0, 1.0])
    transform[:3, 3] = [cx, cy, cz]
    return transform


def scene_mesh(scene: Scene, tolerance_m: float = TESSELLATION_TOLERANCE_M) -> trimesh.Trimesh:
    """One mesh of ``scene``: its enclosure (normals facing in), boxes and cylinders."""
    lo, hi = scene.bounds
    enclosure = trimesh.creation.box(extents=hi - lo)
    enclosure.apply_translation((lo + hi) / 2.0)
    enclosure.invert()
    parts = [enclosure]
    for cx, cy, cz, hx, hy, hz, yaw in scene.boxes:
        parts.append(
            trimesh.creation.box(
                extents=[2 * hx, 2 * hy, 2 * hz], transform=_box_transform(cx, cy, cz, yaw)
            )
        )
    for cx, cy, radius, z0, z1 in scene.cylinders:
        cylinder = trimesh.creation.cylinder(
            radius=radius, height=z1 - z0, sections=cylinder_sections(radius, tolerance_m)
        )
        cylinder.apply_translation([cx, cy, (z0 + z1) / 2.0])
        parts.append(cylinder)
    return trimesh.util.concatenate(parts)


def _distinct_scenes(arena: Arena, zones: list[str]) -> list[Scene]:
    scenes: list[Scene] = []
    for name in zones:
        scene = arena.zone(name).scene
        same = any(
            np.array_equal(s.bounds, scene.bounds)
            and np.array_equal(s.boxes, scene.boxes)
            and np.array_equal(s.cylinders, scene.cylinders)
            for s in scenes
        )
        if not same:
            scenes.append(scene)
    return scenes


def arena_mesh(arena: Arena, zones: list[str]) -> trimesh.Trimesh:
    """The mesh of ``zones`` of ``arena`` (zones sharing one geometry appear once)."""
    return trimesh.util.concatenate([scene_mesh(s) for s in _distinct_scenes(arena, zones)])


def export_mesh(arena: Arena, zones: list[str], out: Path) -> trimesh.Trimesh:
    """Write the mesh of ``zones`` to ``out``; the format follows the suffix."""
    out = Path(out)
    if out.suffix.lower() not in MESH_SUFFIXES:
        raise QuaddqnError(
            f"{out}: --out: unknown mesh format {out.suffix!r} "
            f"(use one of {', '.join(MESH_SUFFIXES)})"
        )
    mesh = arena_mesh(arena, zones)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(f".{out.name}.tmp")
    try:
        mesh.export(tmp, file_type=out.suffix.lower().lstrip("."))
        tmp.replace(out)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        raise QuaddqnError(f"{out}: cannot write: {exc.strerror}") from None
    return mesh
