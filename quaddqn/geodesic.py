"""Occupancy grids of a layout and geodesic distance fields on them.

A :class:`Grid` is a horizontal slice of a :class:`~quaddqn.sim.scene.Scene` at the flight
altitude: cell ``(row, col)`` covers ``x`` in ``origin[0] + [col, col + 1) * resolution_m`` and
``y`` in ``origin[1] + [row, row + 1) * resolution_m``; it is *blocked* when its centre lies
inside or within ``inflate_m`` of an obstacle that reaches the altitude band, of a mover
anywhere along its sweep, or of the bounds' walls.

:func:`distance_field` is the geodesic distance (m) from every cell to a point: Dijkstra (on a
bucket queue, see :func:`_settle`) on the 8-connected grid (steps of one cell or one diagonal, a
diagonal only where both cells beside it are free), over free cells first; cells it cannot reach
that way (blocked ones, enclosed pockets) then take the distance to the nearest reached cell plus
that cell's value, so a field has no infinities and a drone grazing an obstacle still reads a
sensible distance. The kernel has a plain-Python reference (:func:`distance_field_reference`,
``heapq``) that the tests hold it to.

:func:`reachable` answers the feasibility question of a generated layout: is there a path of
free cells from one point to another (4-connected breadth-first search)?
"""

from __future__ import annotations

import heapq
import math
import threading
from dataclasses import dataclass

import numpy as np
from numba import njit

from quaddqn.sim.scene import Scene

#: Cell size (m) of the route's distance fields.
FIELD_RESOLUTION_M = 0.25

_SQRT2 = math.sqrt(2.0)
# Neighbour offsets (row, col): the 4 sides, then the 4 diagonals.
_DR = np.array([-1, 1, 0, 0, -1, -1, 1, 1], dtype=np.int64)
_DC = np.array([0, 0, -1, 1, -1, 1, -1, 1], dtype=np.int64)


@dataclass(frozen=True)
class Grid:
    """A blocked/free slice of a scene (see the module docstring)."""

    origin: np.ndarray  # (2,) x, y (m) of the grid's lower corner
    resolution_m: float  # cell size (m)
    blocked: np.ndarray  # (H, W) bool, rows along y, columns along x

    @property
    def shape(self) -> tuple[int, int]:
        return self.blocked.shape

    def cell(self, point: np.ndarray) -> tuple[int, int]:
        """The ``(row, col)`` of the cell holding ``point`` (x, y, ...), clamped into the grid."""
        h, w = self.blocked.shape
        col = int(np.floor((point[0] - self.origin[0]) / self.resolution_m))
        row = int(np.floor((point[1] - self.origin[1]) / self.resolution_m))
        return min(max(row, 0), h - 1), min(max(col, 0), w - 1)


def grid_shape(bounds: np.ndarray, resolution_m: float) -> tuple[int, int]:
    """``(H, W)`` of a grid over ``bounds`` (2, 3) at ``resolution_m``."""
    size = bounds[1, :2] - bounds[0, :2]
    return int(math.ceil(size[1] / resolution_m)), int(math.ceil(size[0] / resolution_m))


@njit(cache=True)
def _rasterise(boxes, box_reach, cylinders, cyl_reach, bounds, z, res, inflate, out):
    # The walls over the whole grid, then each obstacle over the cells of its bounding box.
    h, w = out.shape
    x0, y0 = bounds[0, 0], bounds[0, 1]
    z_lo, z_hi = z - inflate, z + inflate
    for r in range(h):
        py = y0 + (r + 0.5) * res
        for c in range(w):
            px = x0 + (c + 0.5) * res
            wall = min(px - bounds[0, 0], bounds[1, 0] - px, py - bounds[0, 1], bounds[1, 1] - py)
            out[r, c] = wall < inflate
    for b in range(boxes.shape[0]):
        cx, cy, cz, hx, hy, hz, yaw = boxes[b]
        if cz + hz < z_lo or cz - hz > z_hi:
            continue
        co, si = math.cos(yaw), math.sin(yaw)
        reach = inflate + box_reach[b]
        ex = abs(co) * hx + abs(si) * hy + reach
        ey = abs(si) * hx + abs(co) * hy + reach
        c0, c1 = _span(cx - ex, cx + ex, x0, res, w)
        r0, r1 = _span(cy - ey, cy + ey, y0, res, h)
        for r in range(r0, r1):
            py = y0 + (r + 0.5) * res
            for c in range(c0, c1):
                if out[r, c]:
                    continue
                px = x0 + (c + 0.5) * res
                dx, dy = px - cx, py - cy
                ox = max(abs(co * dx + si * dy) - hx, 0.0)
                oy = max(abs(-si * dx + co * dy) - hy, 0.0)
                d = math.sqrt(ox * ox + oy * oy)
                out[r, c] = d < reach or d == 0.0
    for j in range(cylinders.shape[0]):
        cx, cy, radius, zb, zt = cylinders[j]
        if zt < z_lo or zb > z_hi:
            continue
        reach = inflate + cyl_reach[j]
        e = radius + reach
        c0, c1 = _span(cx - e, cx + e, x0, res, w)
        r0, r1 = _span(cy - e, cy + e, y0, res, h)
        for r in range(r0, r1):
            py = y0 + (r + 0.5) * res
            for c in range(c0, c1):
                if not out[r, c]:
                    px = x0 + (c + 0.5) * res
                    d = max(math.hypot(px - cx, py - cy) - radius, 0.0)
                    out[r, c] = d < reach or d == 0.0


@njit(cache=True, inline="always")
def _span(lo, hi, origin, res, n):
    """The cells ``[first, last)`` whose centres may lie in ``[lo, hi]``, clamped to ``[0, n)``."""
    first = int(math.floor((lo - origin) / res - 0.5))
    last = int(math.ceil((hi - origin) / res - 0.5)) + 1
    return min(max(first, 0), n), min(max(last, 0), n)


def occupancy_reference(
    scene: Scene, altitude_m: float, resolution_m: float, inflate_m: float
) -> Grid:
    """:func:`occupancy` cell by cell against every obstacle in NumPy (the tests' reference)."""
    from quaddqn.sim.scene import box_distance, cylinder_distance

    bounds = scene.bounds
    h, w = grid_shape(bounds, resolution_m)
    box_sweep, cyl_sweep = scene.sweeps()
    blocked = np.zeros((h, w), dtype=bool)
    z = float(altitude_m)
    for r in range(h):
        for c in range(w):
            p = bounds[0, :2] + (np.array([c, r]) + 0.5) * resolution_m
            wall = min(
                p[0] - bounds[0, 0], bounds[1, 0] - p[0], p[1] - bounds[0, 1], bounds[1, 1] - p[1]
            )
            hit = wall < inflate_m
            for b, box in enumerate(scene.boxes):
                if box[2] + box[5] < z - inflate_m or box[2] - box[5] > z + inflate_m:
                    continue
                flat = box.copy()
                flat[2] = z  # the horizontal distance: the box's centre level with the point
                d = box_distance(flat, np.array([p[0], p[1], z]))
                hit |= d < inflate_m + float(np.hypot(*box_sweep[b, :2])) or d == 0.0
            for j, cyl in enumerate(scene.cylinders):
                if cyl[4] < z - inflate_m or cyl[3] > z + inflate_m:
                    continue
                d = cylinder_distance(
                    np.array([cyl[0], cyl[1], cyl[2], z - 1, z + 1]), np.array([p[0], p[1], z])
                )
                hit |= d < inflate_m + float(np.hypot(*cyl_sweep[j, :2])) or d == 0.0
            blocked[r, c] = hit
    return Grid(bounds[0, :2].copy(), float(resolution_m), blocked)


def occupancy(
    scene: Scene, altitude_m: float, resolution_m: float, inflate_m: float, bounds=None
) -> Grid:
    """The :class:`Grid` of ``scene`` at ``altitude_m`` over ``bounds`` (the scene's own by
    default): cells within ``inflate_m`` of an obstacle, a mover's sweep or a wall are blocked."""
    bounds = scene.bounds if bounds is None else np.asarray(bounds, dtype=np.float64)
    h, w = grid_shape(bounds, resolution_m)
    box_sweep, cyl_sweep = scene.sweeps()
    blocked = np.zeros((h, w), dtype=np.bool_)
    _rasterise(
        scene.boxes,
        np.hypot(box_sweep[:, 0], box_sweep[:, 1]),
        scene.cylinders,
        np.hypot(cyl_sweep[:, 0], cyl_sweep[:, 1]),
        bounds,
        float(altitude_m),
        float(resolution_m),
        float(inflate_m),
        blocked,
    )
    return Grid(bounds[0, :2].copy(), float(resolution_m), blocked)


# ------------------------------------------------------------------ distance fields


def _sources(grid: Grid, point: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The cell holding ``point`` and its 8 neighbours, with their centres' distance to it."""
    h, w = grid.shape
    row, col = grid.cell(point)
    cells, values = [], []
    for dr in (-1, 0, 1):
        for dc in (-1, 0, 1):
            r, c = row + dr, col + dc
            if 0 <= r < h and 0 <= c < w:
                cx = grid.origin[0] + (c + 0.5) * grid.resolution_m
                cy = grid.origin[1] + (r + 0.5) * grid.resolution_m
                cells.append((r, c))
                values.append(math.hypot(cx - point[0], cy - point[1]))
    return np.array(cells, dtype=np.int64), np.array(values)


@njit(cache=True)
def _settle(cells, keys, count, out, skip, corners, res, dr, dc, head, nxt, ecell, ekey):
    """Dijkstra from the ``count`` cells ``cells`` (flat indices) at distances ``keys`` into
    every cell not in ``skip``; with ``corners``, a diagonal only where both cells beside it are
    not in ``skip`` either.

    A bucket queue (Dial's algorithm) in place of a heap: bucket ``b`` holds the labels in
    ``[b, b + 1) * res``. Every step is at least ``res`` long, so a cell popped from bucket ``b``
    can only lower labels into later buckets: when bucket ``b`` comes up, its cells' labels are
    final, in whatever order they are popped, and each cell's distance is the same least sum a
    heap would give. ``head`` (every bucket a label can reach, see :func:`distance_field`)
    comes in all -1 and is left so, every bucket drained; ``nxt``/``ecell``/``ekey`` hold
    ``count`` plus 8 entries a cell (a label falls at most once a neighbour). Returns False,
    the field unfinished, if the entries ran out all the same."""
    h, w = out.shape
    diag = res * math.sqrt(2.0)
    nb, capacity = head.shape[0], nxt.shape[0]
    size, top = 0, 0
    for k in range(count):
        b = min(int(keys[k] / res), nb - 1)
        ecell[size], ekey[size], nxt[size] = cells[k], keys[k], head[b]
        head[b] = size
        size += 1
        top = max(top, b)
    b = 0
    while b <= top:
        e = head[b]
        if e < 0:
            b += 1
            continue
        head[b] = nxt[e]
        d, cell = ekey[e], ecell[e]
        r, c = cell // w, cell % w
        if d > out[r, c]:
            continue
        for m in range(8):
            rr, cc = r + dr[m], c + dc[m]
            if rr < 0 or rr >= h or cc < 0 or cc >= w or skip[rr, cc]:
                continue
            if corners and m >= 4 and (skip[r, cc] or skip[rr, c]):
                continue
            nd = d + (res if m < 4 else diag)
            if nd < out[rr, cc]:
                if size == capacity:
                    return False
                out[rr, cc] = nd
                nbk = min(max(int(nd / res), b), nb - 1)
                ecell[size], ekey[size], nxt[size] = rr * w + cc, nd, head[nbk]
                head[nbk] = size
                size += 1
                top = max(top, nbk)
    return True


@njit(cache=True)
def _dijkstra(blocked, res, src_rows, src_cols, src_values, dr, dc, out, work):
    head, nxt, ecell, ekey, cells, keys = work
    h, w = blocked.shape
    out[:, :] = np.inf
    # Pass 1: free cells only; a diagonal needs both cells beside it free.
    count = 0
    for k in range(src_rows.shape[0]):
        r, c = src_rows[k], src_cols[k]
        if src_values[k] < out[r, c]:
            out[r, c] = src_values[k]
            cells[count], keys[count] = r * w + c, src_values[k]
            count += 1
    if not _settle(cells, keys, count, out, blocked, True, res, dr, dc, head, nxt, ecell, ekey):
        return False
    # Pass 2: what pass 1 did not reach, from every reached cell, through anything.
    # Its sources are the reached cells beside an unreached one, found from the unreached
    # side (the fewer cells).
    reached = out < np.inf
    source = np.zeros((h, w), dtype=np.bool_)
    for r in range(h):
        for c in range(w):
            if not reached[r, c]:
                for m in range(8):
                    rr, cc = r + dr[m], c + dc[m]
                    if 0 <= rr < h and 0 <= cc < w and reached[rr, cc]:
                        source[rr, cc] = True
    count = 0
    for r in range(h):
        for c in range(w):
            if source[r, c]:
                cells[count], keys[count] = r * w + c, out[r, c]
                count += 1
    return _settle(cells, keys, count, out, reached, False, res, dr, dc, head, nxt, ecell, ekey)


class _Scratch(threading.local):
    """The search's scratch arrays, kept between calls (one set a thread): fresh ones of a few
    MB cost more in page faults than the search itself."""

    def __init__(self) -> None:
        self.cells = self.buckets = -1
        self.arrays: tuple = ()

    def get(self, cells: int, buckets: int) -> tuple:
        """Room for a grid of ``cells`` cells whose labels reach at most bucket ``buckets``:
        bucket heads, entries (next, cell, key: a source or 8 relaxations a cell) and sources."""
        if cells > self.cells or buckets > self.buckets:
            self.cells, self.buckets = max(cells, self.cells), max(buckets, self.buckets)
            entries = 9 * self.cells + 9
            self.arrays = (
                np.full(self.buckets, -1, dtype=np.int64),
                np.empty(entries, dtype=np.int64),
                np.empty(entries, dtype=np.int64),
                np.empty(entries),
                np.empty(self.cells + 9, dtype=np.int64),
                np.empty(self.cells + 9),
            )
        return self.arrays


_SCRATCH = _Scratch()


def distance_field(grid: Grid, point: np.ndarray) -> np.ndarray:
    """Geodesic distance (m) ``(H, W)`` float64 from every cell of ``grid`` to ``point``."""
    cells, values = _sources(grid, point)
    out = np.empty(grid.shape)
    n = grid.blocked.size
    # A path visits a cell at most once and a step is at most a diagonal (< 2 cells), so no
    # label passes the sources' largest by 2 n cells in pass 1, nor by 4 n after pass 2.
    work = _SCRATCH.get(n, int(values.max() / grid.resolution_m) + 4 * n + 8)
    if not _dijkstra(
        grid.blocked, grid.resolution_m, cells[:, 0], cells[:, 1], values, _DR, _DC, out, work
    ):
        _SCRATCH.cells = _SCRATCH.buckets = -1  # its buckets were left undrained: fresh ones
        raise RuntimeError(f"distance field: the search outgrew its {len(work[1])} entries")
    return out


def distance_field_reference(grid: Grid, point: np.ndarray) -> np.ndarray:
    """:func:`distance_field` in plain Python with ``heapq`` (the tests' reference)."""
    h, w = grid.shape
    res, blocked = grid.resolution_m, grid.blocked
    diag = res * _SQRT2
    out = np.full((h, w), np.inf)
    cells, values = _sources(grid, point)
    heap = []
    for (r, c), v in zip(cells.tolist(), values.tolist(), strict=True):
        if v < out[r, c]:
            out[r, c] = v
            heapq.heappush(heap, (v, r * w + c))

    def run(heap: list, free_only: bool, reached=None) -> None:
        while heap:
            d, cell = heapq.heappop(heap)
            r, c = divmod(cell, w)
            if d > out[r, c]:
                continue
            for m in range(8):
                rr, cc = r + int(_DR[m]), c + int(_DC[m])
                if not (0 <= rr < h and 0 <= cc < w) or (reached is not None and reached[rr, cc]):
                    continue
                if free_only and (
                    blocked[rr, cc] or (m >= 4 and (blocked[r, cc] or blocked[rr, c]))
                ):
                    continue
                nd = d + (res if m < 4 else diag)
                if nd < out[rr, cc]:
                    out[rr, cc] = nd
                    heapq.heappush(heap, (nd, rr * w + cc))

    run(heap, free_only=True)
    reached = out < np.inf
    rest = [(out[r, c], r * w + c) for r in range(h) for c in range(w) if reached[r, c]]
    heapq.heapify(rest)
    run(rest, free_only=False, reached=reached)
    return out


# ------------------------------------------------------------------ sampling


@njit(cache=True)
def sample(field, h, w, x0, y0, res, px, py):
    """Bilinear value of the ``(h, w)`` corner of ``field`` at ``(px, py)``, the cells' centres
    the nodes; clamped to the grid's edge."""
    u = (px - x0) / res - 0.5
    v = (py - y0) / res - 0.5
    u = min(max(u, 0.0), w - 1.0)
    v = min(max(v, 0.0), h - 1.0)
    c0 = min(int(math.floor(u)), w - 2) if w > 1 else 0
    r0 = min(int(math.floor(v)), h - 2) if h > 1 else 0
    c1, r1 = min(c0 + 1, w - 1), min(r0 + 1, h - 1)
    fu, fv = u - c0, v - r0
    top = field[r0, c0] * (1.0 - fu) + field[r0, c1] * fu
    bottom = field[r1, c0] * (1.0 - fu) + field[r1, c1] * fu
    return top * (1.0 - fv) + bottom * fv


def sample_reference(field: np.ndarray, h: int, w: int, origin, res: float, point) -> float:
    """:func:`sample` in plain Python, operation for operation."""
    u = min(max((point[0] - origin[0]) / res - 0.5, 0.0), w - 1.0)
    v = min(max((point[1] - origin[1]) / res - 0.5, 0.0), h - 1.0)
    c0 = min(math.floor(u), w - 2) if w > 1 else 0
    r0 = min(math.floor(v), h - 2) if h > 1 else 0
    c1, r1 = min(c0 + 1, w - 1), min(r0 + 1, h - 1)
    fu, fv = u - c0, v - r0
    top = field[r0, c0] * (1.0 - fu) + field[r0, c1] * fu
    bottom = field[r1, c0] * (1.0 - fu) + field[r1, c1] * fu
    return float(top * (1.0 - fv) + bottom * fv)


# ------------------------------------------------------------------ feasibility


@njit(cache=True)
def _reachable(blocked, r0, c0, r1, c1, queue):
    h, w = blocked.shape
    if blocked[r0, c0] or blocked[r1, c1]:
        return False
    seen = np.zeros((h, w), dtype=np.bool_)
    seen[r0, c0] = True
    queue[0] = r0 * w + c0
    head, tail = 0, 1
    while head < tail:
        cell = queue[head]
        head += 1
        r, c = cell // w, cell % w
        if r == r1 and c == c1:
            return True
        for m in range(4):
            rr = r + (-1 if m == 0 else 1 if m == 1 else 0)
            cc = c + (-1 if m == 2 else 1 if m == 3 else 0)
            if 0 <= rr < h and 0 <= cc < w and not seen[rr, cc] and not blocked[rr, cc]:
                seen[rr, cc] = True
                queue[tail] = rr * w + cc
                tail += 1
    return False


def reachable(grid: Grid, points: list[np.ndarray]) -> bool:
    """Whether free cells join each point of ``points`` to the next (4-connected)."""
    queue = np.empty(grid.blocked.size, dtype=np.int64)
    for a, b in zip(points[:-1], points[1:], strict=True):
        (r0, c0), (r1, c1) = grid.cell(a), grid.cell(b)
        if not _reachable(grid.blocked, r0, c0, r1, c1, queue):
            return False
    return True


def reachable_reference(grid: Grid, points: list[np.ndarray]) -> bool:
    """:func:`reachable` by a plain-Python breadth-first search (the tests' reference)."""
    h, w = grid.shape
    for a, b in zip(points[:-1], points[1:], strict=True):
        start, goal = grid.cell(a), grid.cell(b)
        if grid.blocked[start] or grid.blocked[goal]:
            return False
        seen, frontier = {start}, [start]
        while frontier and goal not in seen:
            nxt = []
            for r, c in frontier:
                for rr, cc in ((r - 1, c), (r + 1, c), (r, c - 1), (r, c + 1)):
                    if (
                        0 <= rr < h
                        and 0 <= cc < w
                        and (rr, cc) not in seen
                        and not grid.blocked[rr, cc]
                    ):
                        seen.add((rr, cc))
                        nxt.append((rr, cc))
            frontier = nxt
        if goal not in seen:
            return False
    return True
