"""Episode pictures: a top-down view with the trajectory beside the drone's depth image.

Used by ``QuadNavEnv.render()`` (``rgb_array``) and by ``quaddqn replay``. An
:class:`EpisodeView` draws the static arena once and updates only what moves each frame.
"""

from __future__ import annotations

import math

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.patches import Circle, Polygon  # noqa: E402

from quaddqn.sim.scene import KIND_BOX, KIND_CYLINDER, Scene  # noqa: E402
from quaddqn.viz.maps import MOVER_COLOR, box_corners, draw_scene  # noqa: E402


class EpisodeView:
    """Draws frames of one episode in ``scene`` (movers are redrawn at their current place)."""

    def __init__(
        self,
        scene: Scene,
        goal: np.ndarray | None,
        checkpoints: np.ndarray,
        max_range_m: float,
        image_shape: tuple[int, int],
    ) -> None:
        self.fig, (self.ax_map, self.ax_depth) = plt.subplots(
            1, 2, figsize=(9.6, 4.8), gridspec_kw={"width_ratios": [1.4, 1.0]}
        )
        static = Scene(scene.bounds, scene.boxes, scene.cylinders, np.zeros((0, 8)))
        movers = {(int(m[0]), int(m[1])) for m in scene.movers}
        keep_boxes = [i for i in range(len(scene.boxes)) if (KIND_BOX, i) not in movers]
        keep_cyls = [i for i in range(len(scene.cylinders)) if (KIND_CYLINDER, i) not in movers]
        static = Scene(scene.bounds, scene.boxes[keep_boxes], scene.cylinders[keep_cyls])
        draw_scene(self.ax_map, static)
        self.mover_patches = []
        for kind, index in sorted(movers):
            if kind == KIND_BOX:
                patch = Polygon(box_corners(scene.boxes[index]), closed=True, fc=MOVER_COLOR)
            else:
                patch = Circle(
                    scene.cylinders[index, :2], scene.cylinders[index, 2], fc=MOVER_COLOR
                )
            self.ax_map.add_patch(patch)
            self.mover_patches.append((kind, index, patch))
        for x, y, _z, r in checkpoints:
            self.ax_map.add_patch(Circle((x, y), r, fc="none", ec="tab:orange", ls=":"))
        if goal is not None:
            self.ax_map.plot(goal[0], goal[1], "*", color="tab:blue", ms=12)
        lo, hi = scene.bounds
        self.ax_map.set_xlim(lo[0] - 0.5, hi[0] + 0.5)
        self.ax_map.set_ylim(lo[1] - 0.5, hi[1] + 0.5)
        self.ax_map.set_aspect("equal")
        self.ax_map.set_xticks([])
        self.ax_map.set_yticks([])
        (self.path_line,) = self.ax_map.plot([], [], "-", color="tab:green", lw=1.5)
        (self.drone_dot,) = self.ax_map.plot([], [], "o", color="tab:green", ms=5)
        (self.heading,) = self.ax_map.plot([], [], "-", color="tab:green", lw=2)
        self.image = self.ax_depth.imshow(
            np.zeros(image_shape), cmap="viridis_r", vmin=0.0, vmax=max_range_m
        )
        self.ax_depth.set_xticks([])
        self.ax_depth.set_yticks([])
        self.fig.colorbar(self.image, ax=self.ax_depth, fraction=0.046, pad=0.04, label="depth (m)")
        self.text = self.fig.text(0.01, 0.01, "", fontsize=9, family="monospace")
        self.fig.tight_layout()

    def frame(
        self,
        trajectory: np.ndarray,
        yaw_rad: float,
        depth_m: np.ndarray,
        scene_now: Scene | None = None,
        caption: str = "",
    ) -> np.ndarray:
        """One RGB frame ``(H, W, 3)`` uint8 for the drone at the end of ``trajectory``."""
        self.path_line.set_data(trajectory[:, 0], trajectory[:, 1])
        x, y = trajectory[-1, 0], trajectory[-1, 1]
        self.drone_dot.set_data([x], [y])
        self.heading.set_data([x, x + 1.5 * math.cos(yaw_rad)], [y, y + 1.5 * math.sin(yaw_rad)])
        if scene_now is not None:
            for kind, index, patch in self.mover_patches:
                if kind == KIND_BOX:
                    patch.set_xy(box_corners(scene_now.boxes[index]))
                else:
                    patch.set_center(scene_now.cylinders[index, :2])
        self.image.set_data(depth_m)
        self.text.set_text(caption)
        self.fig.canvas.draw()
        return np.asarray(self.fig.canvas.buffer_rgba())[:, :, :3].copy()

    def close(self) -> None:
        """Free the figure."""
        plt.close(self.fig)
