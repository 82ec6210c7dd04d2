"""Top-down map pictures of arenas: obstacles, start, goals, checkpoints, movers' paths."""

from __future__ import annotations

import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.patches import Circle, Polygon, Rectangle  # noqa: E402

from quaddqn.arena import Arena, Zone  # noqa: E402
from quaddqn.files import atomic_write  # noqa: E402
from quaddqn.sim.scene import KIND_BOX, Scene  # noqa: E402

OBSTACLE_COLOR = "#555555"
MOVER_COLOR = "#d62728"


def box_corners(box: np.ndarray) -> np.ndarray:
    """The four xy corners ``(4, 2)`` of a box row (7,), counter-clockwise."""
    cx, cy, _cz, hx, hy, _hz, yaw = box
    c, s = math.cos(yaw), math.sin(yaw)
    local = np.array([[-hx, -hy], [hx, -hy], [hx, hy], [-hx, hy]])
    return local @ np.array([[c, s], [-s, c]]) + np.array([cx, cy])


def draw_scene(ax: plt.Axes, scene: Scene) -> None:
    """Draw bounds, boxes, cylinders and movers' paths of ``scene`` on ``ax``."""
    lo, hi = scene.bounds
    ax.add_patch(Rectangle(lo[:2], *(hi - lo)[:2], fill=False, lw=2.0, ec="black"))
    moving = {(int(m[0]), int(m[1])) for m in scene.movers}
    for i, box in enumerate(scene.boxes):
        color = MOVER_COLOR if (KIND_BOX, i) in moving else OBSTACLE_COLOR
        ax.add_patch(Polygon(box_corners(box), closed=True, fc=color, ec="none"))
    for i, (cx, cy, radius, _z0, _z1) in enumerate(scene.cylinders):
        color = MOVER_COLOR if (1 - KIND_BOX, i) in moving else OBSTACLE_COLOR
        ax.add_patch(Circle((cx, cy), radius, fc=color, ec="none"))
    for kind, index, axx, axy, _axz, amp, _period, _phase in scene.movers:
        rows = scene.boxes if int(kind) == KIND_BOX else scene.cylinders
        cx, cy = rows[int(index), 0], rows[int(index), 1]
        ax.plot(
            [cx - amp * axx, cx + amp * axx],
            [cy - amp * axy, cy + amp * axy],
            color=MOVER_COLOR,
            ls="--",
            lw=1.0,
        )


def draw_zone(ax: plt.Axes, zone: Zone) -> None:
    """Draw a zone: its scene, start pose, goal(s) and numbered checkpoints."""
    draw_scene(ax, zone.scene)
    sx, sy = zone.start[:2]
    ax.plot(sx, sy, "o", color="tab:green", ms=6)
    ax.arrow(
        sx,
        sy,
        2.0 * math.cos(zone.start_yaw_rad),
        2.0 * math.sin(zone.start_yaw_rad),
        color="tab:green",
        width=0.15,
        length_includes_head=True,
    )
    for goal in zone.goals:
        ax.add_patch(Circle(goal[:2], zone.goal_radius_m, fc="none", ec="tab:blue", lw=1.5))
        ax.plot(goal[0], goal[1], "*", color="tab:blue", ms=10)
    for k, (x, y, _z, radius) in enumerate(zone.checkpoints, start=1):
        ax.add_patch(Circle((x, y), radius, fc="none", ec="tab:orange", ls=":", lw=1.5))
        ax.text(x, y, str(k), color="tab:orange", ha="center", va="center", fontsize=8)
    lo, hi = zone.scene.bounds
    ax.text(lo[0] + 0.5, hi[1] - 0.5, zone.name, va="top", fontsize=10, weight="bold")


def draw_map(arena: Arena, zones: list[str], out: Path) -> None:
    """Write a top-down PNG map of ``zones`` of ``arena`` to ``out``."""
    lo = np.min([arena.zone(z).scene.bounds[0] for z in zones], axis=0)
    hi = np.max([arena.zone(z).scene.bounds[1] for z in zones], axis=0)
    width, height = (hi - lo)[:2]
    scale = 10.0 / max(width, height)
    fig, ax = plt.subplots(figsize=(max(width * scale, 3.0) + 1, max(height * scale, 3.0) + 1))
    drawn: list[Scene] = []
    for name in zones:
        zone = arena.zone(name)
        if not any(zone.scene is s for s in drawn):
            draw_zone(ax, zone)
            drawn.append(zone.scene)
    ax.set_xlim(lo[0] - 1, hi[0] + 1)
    ax.set_ylim(lo[1] - 1, hi[1] + 1)
    ax.set_aspect("equal")
    ax.set_xlabel("x east (m)")
    ax.set_ylabel("y north (m)")
    title = arena.name if len(zones) > 1 else f"{arena.name} zone {zones[0]}"
    ax.set_title(title)
    fig.tight_layout()
    save_figure(fig, Path(out))


def save_figure(fig: plt.Figure, out: Path) -> None:
    """Save ``fig`` as PNG atomically (write a temporary file, then rename) and close it."""
    try:
        with atomic_write(out) as handle:
            fig.savefig(handle, dpi=110, format="png")
    finally:
        plt.close(fig)
