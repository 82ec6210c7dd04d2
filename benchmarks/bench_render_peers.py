"""Depth frames per second of quaddqn's ray caster beside its peers, on one exported scene.

All on one thread, 84x84, 90 deg field of view, Wobbles zone D, the same camera poses:

- quaddqn: :class:`quaddqn.sim.raycast.DepthRenderer` (Numba), one pose per call and ``--poses``
  per call;
- trimesh with the embreex backend (Intel Embree), every ray of ``--poses`` frames in one query,
  on :func:`quaddqn.viz.mesh.scene_mesh` (cylinders tessellated to 4 mm);
- trimesh's own ray-triangle engine (NumPy + rtree) on the same mesh;
- pybullet's ``getCameraImage`` with its TinyRenderer (what gym-pybullet-drones renders with),
  one frame per call, on the same mesh exported as OBJ.

Each peer's depth is checked against quaddqn's (median absolute difference), so that every one
draws the same picture. Run with the ``peers`` extra installed::

    .venv/bin/python benchmarks/bench_render_peers.py [--poses 16] [--json FILE]

A peer that is not installed is reported as missing and skipped.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import numba
import numpy as np

from quaddqn import arena
from quaddqn.bench import report
from quaddqn.bench.render import sample_poses
from quaddqn.sim.raycast import Camera, DepthRenderer
from quaddqn.sim.scene import SceneBatch
from quaddqn.viz.mesh import scene_mesh


def best_rate(work, frames_per_call: int, window_s: float, repeats: int = 3) -> float:
    """Frames per wall-clock second of ``work()``, best of ``repeats`` windows."""
    work()
    best = 0.0
    for _ in range(repeats):
        calls, begin = 0, time.perf_counter()
        while True:
            work()
            calls += 1
            elapsed = time.perf_counter() - begin
            if elapsed >= window_s:
                break
        best = max(best, calls * frames_per_call / elapsed)
    return best


def world_rays(camera: Camera, quats: np.ndarray) -> np.ndarray:
    """Unit pixel rays ``(N, H*W, 3)`` in the world frame for attitudes ``(N, 4)``."""
    from trimesh.transformations import quaternion_matrix

    body = camera.rays()[0].reshape(-1, 3)
    return np.stack([body @ quaternion_matrix(q)[:3, :3].T for q in quats])


def trimesh_depth(intersector, positions, dirs, camera: Camera) -> np.ndarray:
    """Perspective depth ``(N, H*W)`` of the first hits of every ray of N frames, one query."""
    origins = np.repeat(positions, dirs.shape[1], axis=0)
    flat = dirs.reshape(-1, 3)
    locations, rays, _ = intersector.intersects_location(origins, flat, multiple_hits=False)
    depth = np.full(len(flat), camera.max_range_m)
    depth[rays] = np.linalg.norm(locations - origins[rays], axis=1)
    return np.clip(depth, camera.near_m, camera.max_range_m).reshape(dirs.shape[:2])


class Bullet:
    """pybullet in DIRECT mode with the scene mesh loaded as one visual shape."""

    def __init__(self, mesh, camera: Camera) -> None:
        import pybullet

        self.p = pybullet
        self.client = pybullet.connect(pybullet.DIRECT)
        self.folder = tempfile.TemporaryDirectory()
        obj = Path(self.folder.name) / "scene.obj"
        mesh.export(obj)
        visual = pybullet.createVisualShape(
            pybullet.GEOM_MESH, fileName=str(obj), physicsClientId=self.client
        )
        pybullet.createMultiBody(baseVisualShapeIndex=visual, physicsClientId=self.client)
        self.camera = camera
        self.projection = pybullet.computeProjectionMatrixFOV(
            camera.vfov_deg, camera.width / camera.height, camera.near_m, camera.max_range_m
        )

    def planar_depth(self, position: np.ndarray, rotation: np.ndarray) -> np.ndarray:
        """Planar depth ``(H, W)`` (m) from the OpenGL depth buffer of one frame."""
        forward, up = rotation[:, 0], rotation[:, 2]
        view = self.p.computeViewMatrix(position, position + forward, up)
        _, _, _, zbuffer, _ = self.p.getCameraImage(
            self.camera.width,
            self.camera.height,
            view,
            self.projection,
            renderer=self.p.ER_TINY_RENDERER,
            physicsClientId=self.client,
        )
        near, far = self.camera.near_m, self.camera.max_range_m
        z = np.reshape(zbuffer, (self.camera.height, self.camera.width))
        return far * near / (far - (far - near) * z)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--poses", type=int, default=16, help="Poses (frames) per batched call.")
    parser.add_argument("--window", type=float, default=0.5, help="Seconds per timing window.")
    parser.add_argument("--json", type=Path, default=None, help="Also write figures here.")
    args = parser.parse_args()

    numba.set_num_threads(1)
    camera = Camera()
    scene = arena.load("wobbles").zone("D").scene
    positions, quats = sample_poses(scene, args.poses, np.random.default_rng(0))
    renderer = DepthRenderer(SceneBatch.of([scene]), camera)
    world = np.zeros(args.poses, dtype=np.int64)
    ours = renderer.render(world, positions, quats).reshape(args.poses, -1)
    index = iter(range(10**12))

    def ours_single() -> None:
        i = next(index) % args.poses
        renderer.render(world[:1], positions[i : i + 1], quats[i : i + 1])

    result: dict = {"scene": "wobbles D", "image": "84x84", "poses": args.poses, "threads": 1}
    result["quaddqn_frames_per_s"] = best_rate(
        lambda: renderer.render(world, positions, quats), args.poses, args.window
    )
    result["quaddqn_frames_per_s_n1"] = best_rate(ours_single, 1, args.window)
    mesh = scene_mesh(scene)
    result["mesh_triangles"] = len(mesh.faces)
    dirs = world_rays(camera, quats)
    missing = []
    engines = [("embree", "trimesh.ray.ray_pyembree"), ("trimesh", "trimesh.ray.ray_triangle")]
    for name, module in engines:
        try:
            intersector = __import__(module, fromlist=["RayMeshIntersector"]).RayMeshIntersector(
                mesh
            )
        except ImportError as exc:
            missing.append(f"{name} ({exc})")
            continue
        frames = 1 if name == "trimesh" else args.poses  # the NumPy engine is slow: one frame
        depth = trimesh_depth(intersector, positions[:frames], dirs[:frames], camera)
        result[f"{name}_median_abs_diff_m"] = float(np.median(np.abs(depth - ours[:frames])))
        result[f"{name}_frames_per_s"] = best_rate(
            lambda i=intersector, f=frames: trimesh_depth(i, positions[:f], dirs[:f], camera),
            frames,
            args.window,
            repeats=1 if name == "trimesh" else 3,
        )
        result[f"quaddqn_over_{name}"] = (
            result["quaddqn_frames_per_s"] / result[f"{name}_frames_per_s"]
        )
    try:
        bullet = Bullet(mesh, camera)
    except ImportError as exc:
        missing.append(f"pybullet ({exc})")
    else:
        from trimesh.transformations import quaternion_matrix

        rotations = [quaternion_matrix(q)[:3, :3] for q in quats]
        planar = DepthRenderer(SceneBatch.of([scene]), Camera(planar=True))
        ours_planar = planar.render(world, positions, quats)
        diffs = [
            np.median(np.abs(bullet.planar_depth(p, r) - ours_planar[i]))
            for i, (p, r) in enumerate(zip(positions, rotations, strict=True))
        ]
        result["pybullet_median_abs_diff_m"] = float(np.median(diffs))
        index_b = iter(range(10**12))

        def bullet_frame() -> None:
            i = next(index_b) % args.poses
            bullet.planar_depth(positions[i], rotations[i])

        result["pybullet_tinyrenderer_frames_per_s"] = best_rate(bullet_frame, 1, args.window)
        result["quaddqn_over_pybullet"] = (
            result["quaddqn_frames_per_s"] / result["pybullet_tinyrenderer_frames_per_s"]
        )
    if missing:
        result["missing"] = missing
    result["load_avg_1min"] = os.getloadavg()[0]
    report(result, args.json)
    return 0


if __name__ == "__main__":
    sys.exit(main())
