"""Arena geometry as flat arrays: what the ray caster, collision and the env consume.

A :class:`Scene` is one concrete layout (one zone, obstacles already randomised). A
:class:`SceneBatch` packs one scene per world (per drone of a batched env) into fixed-capacity
arrays that jitted kernels index by world.

Array layouts (float64, SI units, world frame x east, y north, z up):

- ``bounds``: ``(2, 3)`` min and max corner of the walled volume: floor ``bounds[0, 2]``,
  ceiling ``bounds[1, 2]``, walls at ``x = bounds[:, 0]`` and ``y = bounds[:, 1]``. The drone
  flies inside it; every face is solid.
- ``boxes``: ``(nb, 7)`` columns :data:`BOX_COLUMNS`: centre (m), half-size (m), yaw (rad,
  rotation about +z). Boxes are vertical extrusions of a rotated rectangle.
- ``cylinders``: ``(nc, 5)`` columns :data:`CYLINDER_COLUMNS`: centre x, y (m), radius (m), bottom
  and top z (m). Cylinders are vertical.
- ``movers``: ``(nm, 8)`` columns :data:`MOVER_COLUMNS`: obstacle kind (:data:`KIND_BOX` or
  :data:`KIND_CYLINDER`), its row index, unit axis (3), amplitude (m), period (s), phase (rad).
  A mover's obstacle is displaced by ``axis * amplitude * sin(2 pi t / period + phase)``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

BOX_COLUMNS = ("cx", "cy", "cz", "hx", "hy", "hz", "yaw")
CYLINDER_COLUMNS = ("cx", "cy", "radius", "z_bottom", "z_top")
MOVER_COLUMNS = ("kind", "index", "ax", "ay", "az", "amplitude", "period", "phase")
KIND_BOX = 0
KIND_CYLINDER = 1


def _empty(cols: int) -> np.ndarray:
    return np.zeros((0, cols), dtype=np.float64)


@dataclass
class Scene:
    """One concrete layout of obstacles inside walled bounds (see the module docstring)."""

    bounds: np.ndarray
    boxes: np.ndarray = field(default_factory=lambda: _empty(len(BOX_COLUMNS)))
    cylinders: np.ndarray = field(default_factory=lambda: _empty(len(CYLINDER_COLUMNS)))
    movers: np.ndarray = field(default_factory=lambda: _empty(len(MOVER_COLUMNS)))

    def __post_init__(self) -> None:
        self.bounds = np.ascontiguousarray(self.bounds, dtype=np.float64).reshape(2, 3)
        self.boxes = np.ascontiguousarray(self.boxes, dtype=np.float64).reshape(-1, 7)
        self.cylinders = np.ascontiguousarray(self.cylinders, dtype=np.float64).reshape(-1, 5)
        self.movers = np.ascontiguousarray(self.movers, dtype=np.float64).reshape(-1, 8)

    def displacements(self, time_s: float) -> tuple[np.ndarray, np.ndarray]:
        """Offsets of every box ``(nb, 3)`` and cylinder ``(nc, 3)`` at ``time_s``."""
        box_offset = np.zeros((len(self.boxes), 3))
        cyl_offset = np.zeros((len(self.cylinders), 3))
        for kind, index, ax, ay, az, amp, period, phase in self.movers:
            s = amp * np.sin(2.0 * np.pi * time_s / period + phase)
            target = box_offset if int(kind) == KIND_BOX else cyl_offset
            target[int(index)] += s * np.array([ax, ay, az])
        return box_offset, cyl_offset

    def sweeps(self) -> tuple[np.ndarray, np.ndarray]:
        """Largest absolute displacement per axis of every box ``(nb, 3)`` and cylinder ``(nc, 3)``.

        A spatial index that inflates each obstacle by its sweep never needs rebuilding while
        the movers move.
        """
        box_sweep = np.zeros((len(self.boxes), 3))
        cyl_sweep = np.zeros((len(self.cylinders), 3))
        for kind, index, ax, ay, az, amp, _period, _phase in self.movers:
            target = box_sweep if int(kind) == KIND_BOX else cyl_sweep
            target[int(index)] += np.abs(amp * np.array([ax, ay, az]))
        return box_sweep, cyl_sweep

    def at_time(self, time_s: float) -> Scene:
        """A copy with every mover displaced to where it is at ``time_s``."""
        box_offset, cyl_offset = self.displacements(time_s)
        boxes = self.boxes.copy()
        boxes[:, 0:3] += box_offset
        cylinders = self.cylinders.copy()
        cylinders[:, 0:2] += cyl_offset[:, 0:2]
        cylinders[:, 3:5] += cyl_offset[:, 2:3]
        return Scene(self.bounds.copy(), boxes, cylinders, self.movers.copy())


class SceneBatch:
    """One scene per world in fixed-capacity arrays, for kernels that index by world.

    Attributes (``W`` worlds, capacity ``MB`` boxes and ``MC`` cylinders a world):

    - ``bounds`` ``(W, 2, 3)``; ``boxes`` ``(W, MB, 7)`` and ``n_boxes`` ``(W,)``;
      ``cylinders`` ``(W, MC, 5)`` and ``n_cylinders`` ``(W,)``: the geometry *now* (movers
      displaced by the last :meth:`advance`).
    - ``box_sweep`` ``(W, MB, 3)``, ``cylinder_sweep`` ``(W, MC, 3)``: movers' reach per axis.
    - ``version`` ``(W,)``: bumped by :meth:`set_world`, so a spatial index knows which worlds to
      rebuild. :meth:`advance` does not bump it: movers stay inside their sweeps.
    """

    def __init__(self, n_worlds: int, max_boxes: int, max_cylinders: int) -> None:
        w, mb, mc = n_worlds, max(max_boxes, 1), max(max_cylinders, 1)
        self.n_worlds = w
        self.bounds = np.zeros((w, 2, 3))
        self.bounds[:, 1, :] = 1.0
        self.boxes = np.zeros((w, mb, 7))
        self.n_boxes = np.zeros(w, dtype=np.int64)
        self.cylinders = np.zeros((w, mc, 5))
        self.n_cylinders = np.zeros(w, dtype=np.int64)
        self.box_sweep = np.zeros((w, mb, 3))
        self.cylinder_sweep = np.zeros((w, mc, 3))
        self.version = np.zeros(w, dtype=np.int64)
        self._scenes: list[Scene | None] = [None] * w

    @classmethod
    def of(cls, scenes: list[Scene], max_boxes: int = 0, max_cylinders: int = 0) -> SceneBatch:
        """A batch holding ``scenes``, with room for at least the given capacities."""
        mb = max([max_boxes] + [len(s.boxes) for s in scenes])
        mc = max([max_cylinders] + [len(s.cylinders) for s in scenes])
        batch = cls(len(scenes), mb, mc)
        for w, scene in enumerate(scenes):
            batch.set_world(w, scene)
        return batch

    def scene(self, world: int) -> Scene:
        """The scene last set for ``world`` (movers at their base positions)."""
        scene = self._scenes[world]
        if scene is None:
            raise IndexError(f"world {world} has no scene")
        return scene

    def set_world(self, world: int, scene: Scene) -> None:
        """Put ``scene`` into slot ``world`` (at time 0) and bump its version."""
        nb, nc = len(scene.boxes), len(scene.cylinders)
        if nb > self.boxes.shape[1] or nc > self.cylinders.shape[1]:
            raise ValueError(
                f"scene has {nb} boxes and {nc} cylinders; capacity is "
                f"{self.boxes.shape[1]} and {self.cylinders.shape[1]}"
            )
        self._scenes[world] = scene
        self.bounds[world] = scene.bounds
        self.n_boxes[world] = nb
        self.n_cylinders[world] = nc
        box_sweep, cyl_sweep = scene.sweeps()
        self.box_sweep[world, :nb] = box_sweep
        self.cylinder_sweep[world, :nc] = cyl_sweep
        self.version[world] += 1
        self._place(world, scene.at_time(0.0))

    def advance(self, world: int, time_s: float) -> None:
        """Move ``world``'s movers to where they are at ``time_s`` (a no-op without movers)."""
        scene = self.scene(world)
        if len(scene.movers):
            self._place(world, scene.at_time(time_s))

    def _place(self, world: int, scene: Scene) -> None:
        nb, nc = len(scene.boxes), len(scene.cylinders)
        self.boxes[world, :nb] = scene.boxes
        self.cylinders[world, :nc] = scene.cylinders


def box_distance(box: np.ndarray, point: np.ndarray) -> float:
    """Distance (m) from ``point`` (3,) to a box row (7,); 0 inside. NumPy reference."""
    cx, cy, cz, hx, hy, hz, yaw = box
    c, s = np.cos(yaw), np.sin(yaw)
    dx, dy, dz = point[0] - cx, point[1] - cy, point[2] - cz
    local = np.array([c * dx + s * dy, -s * dx + c * dy, dz])
    outside = np.maximum(np.abs(local) - np.array([hx, hy, hz]), 0.0)
    return float(np.linalg.norm(outside))


def cylinder_distance(cylinder: np.ndarray, point: np.ndarray) -> float:
    """Distance (m) from ``point`` (3,) to a cylinder row (5,); 0 inside. NumPy reference."""
    cx, cy, radius, z0, z1 = cylinder
    radial = max(float(np.hypot(point[0] - cx, point[1] - cy)) - radius, 0.0)
    vertical = max(z0 - point[2], point[2] - z1, 0.0)
    return float(np.hypot(radial, vertical))


def distance_to_obstacles(scene: Scene, point: np.ndarray) -> float:
    """Distance (m) from ``point`` to the nearest box or cylinder (not the bounds); inf if none."""
    point = np.asarray(point, dtype=np.float64)
    best = np.inf
    for box in scene.boxes:
        best = min(best, box_distance(box, point))
    for cylinder in scene.cylinders:
        best = min(best, cylinder_distance(cylinder, point))
    return best
