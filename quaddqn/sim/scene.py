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

import math
from dataclasses import dataclass, field

import numpy as np
from numba import njit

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
        # Each world's layout at time 0 and its movers, for the jitted placement.
        self._base_boxes = np.zeros((w, mb, 7))
        self._base_cylinders = np.zeros((w, mc, 5))
        self._movers = np.zeros((w, 1, 8))
        self._movers[:, :, 6] = 1.0  # padding rows: any period but 0
        self._n_movers = np.zeros(w, dtype=np.int64)
        self._phase = np.zeros((w, 1))
        self._box_offset = np.zeros((mb, 3))
        self._cylinder_offset = np.zeros((mc, 3))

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
        nm = len(scene.movers)
        if nm > self._movers.shape[1]:
            grown = np.zeros((self.n_worlds, nm, 8))
            grown[:, :, 6] = 1.0
            grown[:, : self._movers.shape[1]] = self._movers
            self._movers, self._phase = grown, np.zeros((self.n_worlds, nm))
        self._base_boxes[world, :nb] = scene.boxes
        self._base_cylinders[world, :nc] = scene.cylinders
        self._movers[world, :nm] = scene.movers
        self._movers[world, nm:] = 0.0
        self._movers[world, nm:, 6] = 1.0
        self._n_movers[world] = nm
        placed = scene.at_time(0.0)
        self.boxes[world, :nb] = placed.boxes
        self.cylinders[world, :nc] = placed.cylinders

    def advance(self, world: int, time_s: float) -> None:
        """Move ``world``'s movers to where they are at ``time_s`` (a no-op without movers)."""
        self.scene(world)
        self.advance_worlds(np.array([world], dtype=np.int64), np.array([float(time_s)]))

    def advance_worlds(self, worlds: np.ndarray, times_s: np.ndarray) -> None:
        """Move the movers of ``worlds`` (k,) int64 to where they are at ``times_s`` (k,) s.

        The same geometry as :meth:`Scene.at_time`, bit for bit: the phases are computed in
        the kernel's exact arithmetic, their sines by NumPy (as ``at_time`` takes them).
        """
        phase = self._phase
        _mover_phases(worlds, times_s, self._movers, self._n_movers, phase)
        np.sin(phase, out=phase)
        _place_movers(
            worlds,
            phase,
            self._movers,
            self._n_movers,
            self._base_boxes,
            self.n_boxes,
            self._base_cylinders,
            self.n_cylinders,
            self._box_offset,
            self._cylinder_offset,
            self.boxes,
            self.cylinders,
        )


@njit(cache=True)
def _mover_phases(worlds, times_s, movers, n_movers, phase):
    """``phase[w, m]`` = the sine's argument of mover ``m`` of each world in ``worlds`` at its
    time, as :meth:`Scene.displacements` computes it."""
    two_pi = 2.0 * np.pi
    for j in range(worlds.shape[0]):
        w = worlds[j]
        for m in range(n_movers[w]):
            phase[w, m] = two_pi * times_s[j] / movers[w, m, 6] + movers[w, m, 7]


@njit(cache=True)
def _place_movers(
    worlds, sines, movers, n_movers, base_boxes, n_boxes, base_cyls, n_cyls, box_off, cyl_off,
    boxes, cyls,
):  # fmt: skip
    """Every box and cylinder of ``worlds`` that has movers at its base position plus its
    movers' displacements (``amplitude * sine * axis``), in :meth:`Scene.at_time`'s order."""
    for j in range(worlds.shape[0]):
        w = worlds[j]
        if n_movers[w] == 0:
            continue
        nb, nc = n_boxes[w], n_cyls[w]
        box_off[:nb] = 0.0
        cyl_off[:nc] = 0.0
        for m in range(n_movers[w]):
            row = movers[w, m]
            s = row[5] * sines[w, m]
            target = box_off if int(row[0]) == KIND_BOX else cyl_off
            k = int(row[1])
            for a in range(3):
                target[k, a] += s * row[2 + a]
        for b in range(nb):
            boxes[w, b] = base_boxes[w, b]
            for a in range(3):
                boxes[w, b, a] = base_boxes[w, b, a] + box_off[b, a]
        for c in range(nc):
            cyls[w, c] = base_cyls[w, c]
            cyls[w, c, 0] = base_cyls[w, c, 0] + cyl_off[c, 0]
            cyls[w, c, 1] = base_cyls[w, c, 1] + cyl_off[c, 1]
            cyls[w, c, 3] = base_cyls[w, c, 3] + cyl_off[c, 2]
            cyls[w, c, 4] = base_cyls[w, c, 4] + cyl_off[c, 2]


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


#: Obstacles whose fast distance is within this of the nearest one's (m) are measured again
#: by the NumPy reference, so the result is the reference's bit for bit (the two differ by
#: rounding, many orders of magnitude less).
_NEAR_M = 1e-6


@njit(cache=True)
def _obstacle_distances(boxes, cylinders, px, py, pz, out):
    """:func:`box_distance` then :func:`cylinder_distance` of every row, up to rounding."""
    nb = boxes.shape[0]
    for b in range(nb):
        cx, cy, cz, hx, hy, hz, yaw = boxes[b]
        c, s = math.cos(yaw), math.sin(yaw)
        dx, dy, dz = px - cx, py - cy, pz - cz
        ox = max(abs(c * dx + s * dy) - hx, 0.0)
        oy = max(abs(-s * dx + c * dy) - hy, 0.0)
        oz = max(abs(dz) - hz, 0.0)
        out[b] = math.sqrt(ox * ox + oy * oy + oz * oz)
    for j in range(cylinders.shape[0]):
        cx, cy, radius, z0, z1 = cylinders[j]
        radial = max(math.hypot(px - cx, py - cy) - radius, 0.0)
        vertical = max(z0 - pz, pz - z1, 0.0)
        out[nb + j] = math.hypot(radial, vertical)


def distance_to_obstacles(scene: Scene, point: np.ndarray) -> float:
    """Distance (m) from ``point`` to the nearest box or cylinder (not the bounds); inf if none.

    The minimum of :func:`box_distance` and :func:`cylinder_distance` over the obstacles, bit
    for bit: a kernel measures them all, the references those that could be the nearest.
    """
    point = np.asarray(point, dtype=np.float64)
    nb = len(scene.boxes)
    n = nb + len(scene.cylinders)
    if n == 0:
        return np.inf
    fast = np.empty(n)
    px, py, pz = float(point[0]), float(point[1]), float(point[2])
    _obstacle_distances(scene.boxes, scene.cylinders, px, py, pz, fast)
    best = np.inf
    for j in np.flatnonzero(fast <= fast.min() + _NEAR_M).tolist():
        if j < nb:
            best = min(best, box_distance(scene.boxes[j], point))
        else:
            best = min(best, cylinder_distance(scene.cylinders[j - nb], point))
    return best
