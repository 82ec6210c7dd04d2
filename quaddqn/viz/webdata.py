"""What the 3D replay page shows, as plain JSON-able documents (``quaddqn.viz.web`` builds the
page around them).

Two kinds of document, both with the geometry of :func:`scene_doc`:

- :func:`episode_doc`: one recorded episode: its scene (movers as rows the page moves the way
  :meth:`~quaddqn.sim.scene.Scene.displacements` does), start, goal, checkpoints, and per step
  the drone's position, attitude (quaternion w x y z, and roll / pitch / yaw in degrees), the
  action, reward and return, the clearance to the nearest obstacle, and every depth frame.
- :func:`arena_doc`: an arena's zones: scenes (each distinct layout once), starts, goals, routes
  and checkpoints.

Depth frames travel as one grayscale PNG, a sheet of ``columns`` frames a row (frame ``k`` at
row ``k // columns``, column ``k % columns``), each pixel the depth quantised to 0-255 over
0 to ``max_range_m`` (:func:`quantise_depth`); the page colours them with :data:`COLORMAP`.
"""

from __future__ import annotations

import base64
import io
import math

import numpy as np

from quaddqn.recording import Recording
from quaddqn.sim.scene import Scene, distance_to_obstacles

#: The depth frames' colour map (as the GIF replay's): near yellow, far purple.
COLORMAP = "viridis_r"
#: Decimals kept in the page: positions (0.1 mm), quaternions, angles (deg), rewards.
POSITION_DECIMALS = 4
QUAT_DECIMALS = 5
ANGLE_DECIMALS = 2
REWARD_DECIMALS = 5


def _rounded(values, decimals: int) -> list:
    """A nested list of ``values`` rounded to ``decimals`` (non-finite values as ``None``)."""
    array = np.round(np.asarray(values, dtype=np.float64), decimals)
    listed = array.tolist()
    if np.all(np.isfinite(array)):
        return listed
    return _finite_or_none(listed)


def _finite_or_none(value):
    if isinstance(value, list):
        return [_finite_or_none(v) for v in value]
    return value if math.isfinite(value) else None


def scene_doc(scene: Scene) -> dict:
    """The scene's bounds, boxes, cylinders and movers (rows as :mod:`quaddqn.sim.scene`)."""
    return {
        "bounds": _rounded(scene.bounds, POSITION_DECIMALS),
        "boxes": _rounded(scene.boxes, 6),
        "cylinders": _rounded(scene.cylinders, 6),
        "movers": _rounded(scene.movers, 9),
    }


def colormap_lut(name: str = COLORMAP) -> list[list[int]]:
    """256 RGB triples (0-255) of the matplotlib colour map ``name``."""
    from matplotlib import colormaps

    rgb = colormaps[name](np.linspace(0.0, 1.0, 256))[:, :3]
    return np.rint(rgb * 255.0).astype(int).tolist()


def quantise_depth(depth_m: np.ndarray, max_range_m: float) -> np.ndarray:
    """Depth (m) as uint8: ``round(255 * clip(depth / max_range, 0, 1))`` (NaN as far)."""
    x = np.nan_to_num(np.asarray(depth_m, dtype=np.float64), nan=max_range_m, posinf=max_range_m)
    return np.rint(np.clip(x / max_range_m, 0.0, 1.0) * 255.0).astype(np.uint8)


def depth_sheet(frames: np.ndarray, columns: int | None = None) -> tuple[np.ndarray, int]:
    """Frames ``(n, h, w)`` uint8 tiled into one image, ``columns`` a row (about square by
    default); returns the image and the column count."""
    n, h, w = frames.shape
    if columns is None:
        columns = max(1, math.ceil(math.sqrt(n * h / w)))
    rows = math.ceil(n / columns)
    sheet = np.zeros((rows * h, columns * w), dtype=np.uint8)
    for k in range(n):
        r, c = divmod(k, columns)
        sheet[r * h : (r + 1) * h, c * w : (c + 1) * w] = frames[k]
    return sheet, columns


def sheet_frame(sheet: np.ndarray, k: int, columns: int, h: int, w: int) -> np.ndarray:
    """Frame ``k`` of a sheet written by :func:`depth_sheet`."""
    r, c = divmod(k, columns)
    return sheet[r * h : (r + 1) * h, c * w : (c + 1) * w]


def png_base64(image: np.ndarray) -> str:
    """A 2-D uint8 image as a grayscale PNG, base64 (PIL, which matplotlib depends on)."""
    from PIL import Image

    buffer = io.BytesIO()
    Image.fromarray(np.ascontiguousarray(image), mode="L").save(buffer, format="PNG", optimize=True)
    return base64.b64encode(buffer.getvalue()).decode("ascii")


def clearances(recording: Recording) -> np.ndarray:
    """Per step, the distance (m) from the drone to the nearest obstacle where it then was
    (movers moved), inf where the scene has none."""
    scene = recording.scene
    moving = len(scene.movers) > 0
    out = np.empty(len(recording))
    for t, position in enumerate(recording.positions):
        now = scene.at_time(t * recording.control_period_s) if moving else scene
        out[t] = distance_to_obstacles(now, position)
    return out


def action_labels(action_set: str) -> list[str] | None:
    """Labels of an action set's commands (``+20 deg/s``), ``None`` for an unknown set."""
    from quaddqn.env import ACTION_SETS

    actions = ACTION_SETS.get(action_set)
    if actions is None:
        return None
    return actions.labels()


def episode_doc(recording: Recording, labels: list[str] | None = None) -> dict:
    """The page's document of one recorded episode (see the module docstring)."""
    from quaddqn.env import euler_angles

    n = len(recording)
    positions = np.asarray(recording.positions, dtype=np.float64).reshape(n, 3)
    quats = np.asarray(recording.quats, dtype=np.float64).reshape(n, 4)
    roll, pitch, yaw = euler_angles(quats)
    rewards = np.asarray(recording.rewards, dtype=np.float64)
    depths = np.stack([np.asarray(d, dtype=np.float32) for d in recording.depths])
    _, h, w = depths.shape
    sheet, columns = depth_sheet(quantise_depth(depths, recording.max_range_m))
    if labels is None:
        labels = action_labels(recording.action_set)
    goal = None if recording.goal is None else _rounded(recording.goal, POSITION_DECIMALS)
    return {
        "kind": "episode",
        "zone": recording.zone,
        "end_reason": recording.end_reason,
        "control_period_s": recording.control_period_s,
        "max_range_m": recording.max_range_m,
        "hfov_deg": recording.hfov_deg,
        "attitude_recorded": recording.attitude_recorded,
        "scene": scene_doc(recording.scene),
        "start": _rounded(positions[0], POSITION_DECIMALS),
        "goal": goal,
        "goal_radius_m": recording.goal_radius_m,
        "checkpoints": _rounded(recording.checkpoints, POSITION_DECIMALS),
        "action_labels": labels,
        "steps": {
            "count": n,
            "positions": _rounded(positions, POSITION_DECIMALS),
            "quats": _rounded(quats, QUAT_DECIMALS),
            "rpy_deg": _rounded(np.degrees(np.stack([roll, pitch, yaw], axis=1)), ANGLE_DECIMALS),
            "actions": [int(a) for a in recording.actions],
            "rewards": _rounded(rewards, REWARD_DECIMALS),
            "returns": _rounded(np.cumsum(rewards), REWARD_DECIMALS),
            "clearance_m": _rounded(clearances(recording), POSITION_DECIMALS),
        },
        "depth": {
            "height": h,
            "width": w,
            "columns": columns,
            "levels": 255,
            "colormap": colormap_lut(),
            "png": png_base64(sheet),
        },
    }


def distinct_scenes(scenes: list[Scene]) -> list[int]:
    """For each scene, the index of the first scene of the list with the same geometry."""
    firsts: list[int] = []
    for i, scene in enumerate(scenes):
        same = next(
            (
                j
                for j in range(i)
                if firsts[j] == j
                and np.array_equal(scenes[j].bounds, scene.bounds)
                and np.array_equal(scenes[j].boxes, scene.boxes)
                and np.array_equal(scenes[j].cylinders, scene.cylinders)
                and np.array_equal(scenes[j].movers, scene.movers)
            ),
            i,
        )
        firsts.append(same)
    return firsts


def arena_doc(arena, zones: list[str]) -> dict:
    """The page's document of ``zones`` of an :class:`~quaddqn.arena.Arena`: the distinct
    scenes, and per zone its start, goals, checkpoints and routes (start, checkpoints in order,
    then each goal)."""
    picked = [arena.zone(name) for name in zones]
    firsts = distinct_scenes([z.scene for z in picked])
    scene_of = {i: k for k, i in enumerate(sorted(set(firsts)))}
    docs = []
    for i, zone in enumerate(picked):
        checkpoints = np.asarray(zone.checkpoints, dtype=np.float64).reshape(-1, 4)
        route_head = [zone.start, *checkpoints[:, :3]]
        routes = [np.array([*route_head, goal]) for goal in zone.goals]
        if not routes and len(checkpoints):
            routes = [np.array(route_head)]
        docs.append(
            {
                "name": zone.name,
                "description": zone.description,
                "scene": scene_of[firsts[i]],
                "start": _rounded(zone.start, POSITION_DECIMALS),
                "start_yaw_rad": float(zone.start_yaw_rad),
                "goals": _rounded(np.asarray(zone.goals).reshape(-1, 3), POSITION_DECIMALS),
                "goal_radius_m": float(zone.goal_radius_m),
                "checkpoints": _rounded(checkpoints, POSITION_DECIMALS),
                "routes": [_rounded(r, POSITION_DECIMALS) for r in routes],
                "obstacles": len(zone.scene.boxes) + len(zone.scene.cylinders),
                "moving": len(zone.scene.movers),
            }
        )
    return {
        "kind": "arena",
        "name": arena.name,
        "description": arena.description,
        "scenes": [scene_doc(picked[i].scene) for i in sorted(set(firsts))],
        "zones": docs,
    }
