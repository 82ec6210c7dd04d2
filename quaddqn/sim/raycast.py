"""Depth camera: exact ray casting of depth images against the arena's boxes, cylinders and walls.

Every pixel's ray is intersected exactly with the solid enclosure (floor, ceiling, four walls, seen
from inside), the boxes (vertical extrusions of rotated rectangles) and the vertical cylinders of
its world. Two levels of culling keep that cheap and nearly independent of the obstacle count:

1. A uniform 2D grid per world over the xy plane, each obstacle filed in the cell of its centre
   and the query padded by the largest footprint plus twice the largest mover sweep, finds the
   obstacles within camera range. It is rebuilt only for worlds whose ``SceneBatch.version``
   changed: movers stay inside their sweeps, so :meth:`SceneBatch.advance` never forces a rebuild.
2. Per frame, the obstacles in range are sorted by their horizontal distance from the camera and
   filed into :data:`AZIMUTH_BINS` wedges of world azimuth by the angle their footprint's bounding
   circle subtends. Every obstacle is a vertical extrusion, so a ray can only hit an obstacle whose
   wedge holds the azimuth of the ray's horizontal projection; it walks its wedge nearest first
   and stops once the next obstacle's distance exceeds its best hit.

The camera sits at the body origin and looks along body +x; image row 0 is the top (body +z side),
column 0 the left (body +y side). Depth is the Euclidean distance along the ray (AirSim's
DepthPerspective) or, with ``planar=True``, the distance along the optical axis (DepthPlanar);
values are clamped to ``[near_m, max_range_m]``.

:func:`render_reference` is the brute-force NumPy reference (every ray against every primitive)
that the jitted kernel is tested against.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cache

import numba
import numpy as np
from numba import njit, prange

from quaddqn.errors import QuaddqnError
from quaddqn.sim.scene import Scene, SceneBatch

#: Camera rigs: ``front`` is one camera; ``wide`` is the paper's future-work wide view, three
#: cameras side by side in one image (left | front | right, so column 0 stays the body +y side).
RIGS = ("front", "wide")
#: Wedges of world azimuth the per-frame culling files obstacles into.
AZIMUTH_BINS = 512
#: Largest side, in cells, of a world's culling grid.
GRID_MAX_CELLS = 64
#: Smallest culling-grid cell (m).
GRID_MIN_CELL_M = 0.5
#: Direction components below this (in magnitude) count as parallel to an axis; their inverse
#: is ``_HUGE`` rather than infinity, so that slab arithmetic never meets ``0 * inf``.
_PARALLEL = 1e-300
_HUGE = 1e300
#: Columns of the per-frame candidate geometry: a box is ``cx, cy, z0, z1, hx, hy, cos, sin``;
#: a cylinder ``cx, cy, z0, z1, radius, radius**2, 0, 0``; then the squared radius of the
#: footprint's bounding circle (for boxes padded by 1e-9, so rounding never culls a corner hit).
_GEO = 9
_KIND_BOX = 0
_KIND_CYLINDER = 1
_META = 6  # grid meta columns: x0, y0, cell size, nx, ny, query pad (m)


@dataclass(frozen=True)
class Camera:
    """A pinhole depth camera (or rig of cameras) at the body origin looking along body +x.

    ``hfov_deg`` is each camera's horizontal field of view; the vertical one follows from the
    aspect ratio (square pixels). ``image_shape`` is ``(height, width * cameras)``.
    """

    width: int = 84
    height: int = 84
    hfov_deg: float = 90.0
    near_m: float = 0.1
    max_range_m: float = 20.0
    planar: bool = False
    rig: str = "front"

    def __post_init__(self) -> None:
        if int(self.width) != self.width or self.width < 1:
            raise QuaddqnError(f"camera: width: must be a positive integer, got {self.width}")
        if int(self.height) != self.height or self.height < 1:
            raise QuaddqnError(f"camera: height: must be a positive integer, got {self.height}")
        if not 0.0 < self.hfov_deg < 180.0:
            raise QuaddqnError(f"camera: hfov_deg: must be in (0, 180), got {self.hfov_deg}")
        if not 0.0 <= self.near_m < self.max_range_m:
            raise QuaddqnError(
                f"camera: near_m: must be in [0, max_range_m={self.max_range_m}), got {self.near_m}"
            )
        if not math.isfinite(self.max_range_m):
            raise QuaddqnError(f"camera: max_range_m: must be finite, got {self.max_range_m}")
        if self.rig not in RIGS:
            raise QuaddqnError(f"camera: rig: must be one of {', '.join(RIGS)}, got {self.rig!r}")

    @property
    def view_yaws_rad(self) -> tuple[float, ...]:
        """Yaw of each camera of the rig about body +z, left to right in the image."""
        return (0.0,) if self.rig == "front" else (math.pi / 2.0, 0.0, -math.pi / 2.0)

    @property
    def image_shape(self) -> tuple[int, int]:
        """``(height, total width)`` of one frame."""
        return (self.height, self.width * len(self.view_yaws_rad))

    @property
    def vfov_deg(self) -> float:
        """Vertical field of view (deg) of each camera."""
        half = math.atan(math.tan(math.radians(self.hfov_deg) / 2.0) * self.height / self.width)
        return math.degrees(2.0 * half)

    def rays(self) -> tuple[np.ndarray, np.ndarray]:
        """Unit pixel rays in the body frame ``(H, W_total, 3)`` and depth scale ``(H, W_total)``.

        A hit at distance ``t`` along a ray reads as depth ``t * scale``: 1 for perspective depth,
        the cosine to the camera's optical axis for planar depth. Arrays are cached; do not write.
        """
        return _camera_rays(self)


@cache
def _camera_rays(camera: Camera) -> tuple[np.ndarray, np.ndarray]:
    w, h = camera.width, camera.height
    focal = (w / 2.0) / math.tan(math.radians(camera.hfov_deg) / 2.0)  # pixels
    u = (np.arange(w) + 0.5 - w / 2.0) / focal  # rightwards in the image
    v = (np.arange(h) + 0.5 - h / 2.0) / focal  # downwards in the image
    left = -np.broadcast_to(u[None, :], (h, w))
    up = -np.broadcast_to(v[:, None], (h, w))
    norm = np.sqrt(1.0 + left**2 + up**2)
    views, scales = [], []
    for yaw in camera.view_yaws_rad:
        c, s = math.cos(yaw), math.sin(yaw)
        ray = np.stack([c - s * left, s + c * left, up], axis=-1) / norm[..., None]
        views.append(ray)
        scales.append(1.0 / norm if camera.planar else np.ones((h, w)))
    dirs = np.ascontiguousarray(np.concatenate(views, axis=1))
    scale = np.ascontiguousarray(np.concatenate(scales, axis=1))
    dirs.setflags(write=False)
    scale.setflags(write=False)
    return dirs, scale


@cache
def _camera_views(camera: Camera) -> np.ndarray:
    """Per camera of the rig: yaw cos, sin and the extent ``a_lo, a_hi, b_lo, b_hi`` of its
    pixel rays ``(1, a, b)`` in its own frame (a: image-left, b: image-up). ``(V, 6)``."""
    w, h = camera.width, camera.height
    focal = (w / 2.0) / math.tan(math.radians(camera.hfov_deg) / 2.0)
    a_hi = (w / 2.0 - 0.5) / focal
    b_hi = (h / 2.0 - 0.5) / focal
    views = np.array(
        [[math.cos(y), math.sin(y), -a_hi, a_hi, -b_hi, b_hi] for y in camera.view_yaws_rad]
    )
    views.setflags(write=False)
    return views


# ------------------------------------------------------------------ jitted kernels


@njit(cache=True, inline="always", error_model="numpy")
def _pseudo_angle(x: float, y: float) -> float:
    """A monotonic stand-in for the angle of ``(x, y)`` mapped to ``[0, 4]`` (no trig, no branch).

    0 along +x, 1 along +y, 2 along -x, 3 along -y; ``(0, 0)`` maps to 0.
    """
    ax, ay = abs(x), abs(y)
    q = ay / (ax + ay) if ax + ay > 0.0 else 0.0
    if x >= 0.0:
        return q if y >= 0.0 else 4.0 - q
    return 2.0 - q if y >= 0.0 else 2.0 + q


@njit(cache=True)
def _quat_matrix(w: float, x: float, y: float, z: float, out: np.ndarray) -> None:
    """Body-to-world rotation ``(3, 3)`` of a (not necessarily unit) quaternion (w, x, y, z)."""
    norm = math.sqrt(w * w + x * x + y * y + z * z)
    w, x, y, z = w / norm, x / norm, y / norm, z / norm
    out[0, 0] = 1.0 - 2.0 * (y * y + z * z)
    out[0, 1] = 2.0 * (x * y - w * z)
    out[0, 2] = 2.0 * (x * z + w * y)
    out[1, 0] = 2.0 * (x * y + w * z)
    out[1, 1] = 1.0 - 2.0 * (x * x + z * z)
    out[1, 2] = 2.0 * (y * z - w * x)
    out[2, 0] = 2.0 * (x * z - w * y)
    out[2, 1] = 2.0 * (y * z + w * x)
    out[2, 2] = 1.0 - 2.0 * (x * x + y * y)


@njit(cache=True)
def _build_grid(
    w: int,
    reach: float,
    bounds: np.ndarray,
    boxes: np.ndarray,
    n_boxes: np.ndarray,
    cylinders: np.ndarray,
    n_cylinders: np.ndarray,
    box_sweep: np.ndarray,
    cylinder_sweep: np.ndarray,
    meta: np.ndarray,
    cell_start: np.ndarray,
    cell_items: np.ndarray,
    box_trig: np.ndarray,
) -> None:
    """File world ``w``'s obstacles into its grid (one cell each, by centre).

    Items are ``i`` for box ``i`` and ``max_boxes + j`` for cylinder ``j``. The query pad is the
    largest footprint radius plus twice the sweep: a mover may be anywhere within its sweep of
    the position it had when the grid was built.
    """
    max_boxes = boxes.shape[1]
    x0, y0 = bounds[w, 0, 0], bounds[w, 0, 1]
    extent = max(bounds[w, 1, 0] - x0, bounds[w, 1, 1] - y0)
    cell = max(extent / GRID_MAX_CELLS, reach / 8.0, GRID_MIN_CELL_M)
    nx = min(max(int(math.ceil((bounds[w, 1, 0] - x0) / cell)), 1), GRID_MAX_CELLS)
    ny = min(max(int(math.ceil((bounds[w, 1, 1] - y0) / cell)), 1), GRID_MAX_CELLS)
    nb, nc = n_boxes[w], n_cylinders[w]
    cells = np.empty(nb + nc, dtype=np.int64)
    pad = 0.0
    for k in range(nb + nc):
        if k < nb:
            cx, cy = boxes[w, k, 0], boxes[w, k, 1]
            radius = math.hypot(boxes[w, k, 3], boxes[w, k, 4])
            sweep = math.hypot(box_sweep[w, k, 0], box_sweep[w, k, 1])
            box_trig[w, k, 0] = math.cos(boxes[w, k, 6])
            box_trig[w, k, 1] = math.sin(boxes[w, k, 6])
        else:
            j = k - nb
            cx, cy = cylinders[w, j, 0], cylinders[w, j, 1]
            radius = cylinders[w, j, 2]
            sweep = math.hypot(cylinder_sweep[w, j, 0], cylinder_sweep[w, j, 1])
        pad = max(pad, radius + 2.0 * sweep)
        ix = min(max(int(math.floor((cx - x0) / cell)), 0), nx - 1)
        iy = min(max(int(math.floor((cy - y0) / cell)), 0), ny - 1)
        cells[k] = ix * ny + iy
    cell_start[w, : nx * ny + 1] = 0
    for k in range(nb + nc):
        cell_start[w, cells[k] + 1] += 1
    for c in range(nx * ny):
        cell_start[w, c + 1] += cell_start[w, c]
    fill = cell_start[w, : nx * ny].copy()
    for k in range(nb + nc):
        item = k if k < nb else max_boxes + (k - nb)
        cell_items[w, fill[cells[k]]] = item
        fill[cells[k]] += 1
    meta[w, 0], meta[w, 1], meta[w, 2] = x0, y0, cell
    meta[w, 3], meta[w, 4], meta[w, 5] = nx, ny, pad


@njit(cache=True)
def _coverage(rot: np.ndarray, views: np.ndarray, used: np.ndarray) -> None:
    """Mark the azimuth bins that pose ``rot``'s pixel rays can fall in (``used`` (B,) bool).

    ``views`` ``(V, 6)``: each camera's yaw (cos, sin) in the body and the extent of its pixel
    rays ``(1, a, b)``: ``a_lo, a_hi, b_lo, b_hi``. A view's rays project onto the horizontal
    plane inside the parallelogram of its corner rays. Unless that holds the origin (the view
    sees straight up or down), its azimuths span less than half a turn, between its corners;
    if the corners span half a turn or more, it holds the origin and every bin is used.
    """
    quarter = AZIMUTH_BINS / 4.0
    used[:] = False
    for v in range(views.shape[0]):
        c, s = views[v, 0], views[v, 1]
        # Horizontal parts of the view's axis and its image-left and image-up directions.
        fx, fy = rot[0, 0] * c + rot[0, 1] * s, rot[1, 0] * c + rot[1, 1] * s
        lx, ly = rot[0, 1] * c - rot[0, 0] * s, rot[1, 1] * c - rot[1, 0] * s
        ux, uy = rot[0, 2], rot[1, 2]
        a_lo, a_hi, b_lo, b_hi = views[v, 2], views[v, 3], views[v, 4], views[v, 5]
        a_mid, b_mid = 0.5 * (a_lo + a_hi), 0.5 * (b_lo + b_hi)
        ref = _pseudo_angle(fx + a_mid * lx + b_mid * ux, fy + a_mid * ly + b_mid * uy)
        lo, hi = 0.0, 0.0
        full = False
        for corner in range(4):
            a = a_lo if corner % 2 == 0 else a_hi
            b = b_lo if corner < 2 else b_hi
            x, y = fx + a * lx + b * ux, fy + a * ly + b * uy
            full = full or x * x + y * y < 1e-18
            rel = _pseudo_angle(x, y) - ref
            if rel > 2.0:
                rel -= 4.0
            elif rel <= -2.0:
                rel += 4.0
            lo, hi = min(lo, rel), max(hi, rel)
        if full or hi - lo >= 2.0 - 1e-9:
            used[:] = True
            return
        first = int(math.floor((ref + lo) * quarter)) - 1
        last = int(math.floor((ref + hi) * quarter)) + 1
        for b in range(first, last + 1):
            used[b % AZIMUTH_BINS] = True


@njit(cache=True)
def _gather(
    w: int,
    px: float,
    py: float,
    reach: float,
    boxes: np.ndarray,
    cylinders: np.ndarray,
    meta: np.ndarray,
    cell_start: np.ndarray,
    cell_items: np.ndarray,
    box_trig: np.ndarray,
    used: np.ndarray,
    geo: np.ndarray,
    kind: np.ndarray,
    dmin2: np.ndarray,
    bin_lo: np.ndarray,
    bin_hi: np.ndarray,
    bin_count: np.ndarray,
) -> int:
    """Collect the obstacles of world ``w`` within ``reach`` of a camera at ``(px, py)`` that
    its rays may hit (in a ``used`` azimuth bin).

    Fills the candidate arrays, nearest first: current geometry ``geo`` ``(cap, 9)``, ``kind``,
    squared horizontal distance to the footprint's bounding circle ``dmin2``, azimuth-bin span
    ``bin_lo``/``bin_hi``; adds each used bin's entries to ``bin_count`` ``(B,)``. Returns the
    number of candidates.
    """
    max_boxes = boxes.shape[1]
    x0, y0, cell, pad = meta[w, 0], meta[w, 1], meta[w, 2], meta[w, 5]
    nx, ny = int(meta[w, 3]), int(meta[w, 4])
    ix0 = min(max(int(math.floor((px - reach - pad - x0) / cell)), 0), nx - 1)
    ix1 = min(max(int(math.floor((px + reach + pad - x0) / cell)), 0), nx - 1)
    iy0 = min(max(int(math.floor((py - reach - pad - y0) / cell)), 0), ny - 1)
    iy1 = min(max(int(math.floor((py + reach + pad - y0) / cell)), 0), ny - 1)
    # used_before[b]: used bins in [0, b) over three turns (a span [lo, hi] below has
    # lo < 2 B and hi <= 3 B), so a span's use is one subtraction.
    used_before = np.zeros(3 * AZIMUTH_BINS + 2, dtype=np.int64)
    for b in range(3 * AZIMUTH_BINS + 1):
        used_before[b + 1] = used_before[b] + used[b % AZIMUTH_BINS]
    found = np.empty(cell_items.shape[1], dtype=np.int64)
    dist = np.empty(cell_items.shape[1])
    lo_of = np.empty(cell_items.shape[1], dtype=np.int64)
    hi_of = np.empty(cell_items.shape[1], dtype=np.int64)
    quarter = AZIMUTH_BINS / 4.0
    m = 0
    for ix in range(ix0, ix1 + 1):
        for iy in range(iy0, iy1 + 1):
            c = ix * ny + iy
            for k in range(cell_start[w, c], cell_start[w, c + 1]):
                item = cell_items[w, k]
                if item < max_boxes:
                    cx, cy = boxes[w, item, 0], boxes[w, item, 1]
                    hx, hy = boxes[w, item, 3], boxes[w, item, 4]
                    radius = math.sqrt(hx * hx + hy * hy)
                else:
                    cx, cy = cylinders[w, item - max_boxes, 0], cylinders[w, item - max_boxes, 1]
                    radius = cylinders[w, item - max_boxes, 2]
                vx, vy = cx - px, cy - py
                d2 = vx * vx + vy * vy
                if d2 > (reach + radius) * (reach + radius):
                    continue
                d = math.sqrt(d2)
                if d <= radius * (1.0 + 1e-9) + 1e-9:
                    lo, hi = 0, AZIMUTH_BINS - 1  # the camera is within the bounding circle
                else:
                    # Directions of the two tangents to the bounding circle, padded by a bin.
                    sin_a = radius / d
                    cos_a = math.sqrt(1.0 - sin_a * sin_a)
                    ux, uy = vx / d, vy / d
                    lo = int(
                        _pseudo_angle(ux * cos_a + uy * sin_a, uy * cos_a - ux * sin_a) * quarter
                    )
                    hi = int(
                        _pseudo_angle(ux * cos_a - uy * sin_a, uy * cos_a + ux * sin_a) * quarter
                    )
                    lo += AZIMUTH_BINS - 1
                    hi += AZIMUTH_BINS + 1
                    if hi < lo:
                        hi += AZIMUTH_BINS
                    if hi - lo >= AZIMUTH_BINS:
                        lo, hi = 0, AZIMUTH_BINS - 1
                if used_before[hi + 1] == used_before[lo]:
                    continue  # outside every pixel ray's azimuth
                found[m], dist[m] = item, max(d - radius, 0.0)
                lo_of[m], hi_of[m] = lo, hi
                m += 1
    order = np.argsort(dist[:m])
    for j in range(m):
        item = found[order[j]]
        g = geo[j]
        if item < max_boxes:
            b = boxes[w, item]
            g[0], g[1], g[2], g[3] = b[0], b[1], b[2] - b[5], b[2] + b[5]
            g[4], g[5], g[6], g[7] = b[3], b[4], box_trig[w, item, 0], box_trig[w, item, 1]
            g[8] = (b[3] * b[3] + b[4] * b[4]) * (1.0 + 1e-9)
            kind[j] = _KIND_BOX
        else:
            cyl = cylinders[w, item - max_boxes]
            g[0], g[1], g[2], g[3] = cyl[0], cyl[1], cyl[3], cyl[4]
            g[4], g[5], g[6], g[7] = cyl[2], cyl[2] * cyl[2], 0.0, 0.0
            g[8] = g[5]
            kind[j] = _KIND_CYLINDER
        dmin2[j] = dist[order[j]] * dist[order[j]]
        lo, hi = lo_of[order[j]], hi_of[order[j]]
        bin_lo[j], bin_hi[j] = lo, hi
        for b in range(lo, hi + 1):
            if used[b % AZIMUTH_BINS]:
                bin_count[b % AZIMUTH_BINS] += 1
    return m


@njit(cache=True, inline="always", error_model="numpy")
def _inverse(d: float) -> float:
    """``1 / d``, or :data:`_HUGE` for a component too small to divide by (parallel).

    A huge finite inverse keeps slab arithmetic free of ``0 * inf``: a ray parallel to a slab
    gets the whole line if it starts inside the slab (bounds included) and nothing within range
    otherwise.
    """
    return 1.0 / d if abs(d) > _PARALLEL else _HUGE


# The per-pixel functions index arrays rather than take views of them: a view touches its
# parent's reference count, and two threads doing that per pixel fight over one cache line.


@njit(cache=True, inline="always", error_model="numpy")
def _hit_box(ox, oy, oz, dx, dy, dz, inv_dz, h2, geo, j) -> float:
    """Distance along the unit ray to the solid box ``geo[j]`` (0 from inside, inf on a miss)."""
    px, py = ox - geo[j, 0], oy - geo[j, 1]
    cross = px * dy - py * dx
    if cross * cross > geo[j, 8] * h2:
        return np.inf  # the ray's horizontal line misses the footprint's bounding circle
    c, s, hx, hy = geo[j, 6], geo[j, 7], geo[j, 4], geo[j, 5]
    rx, ry = c * px + s * py, c * py - s * px
    inv_x, inv_y = _inverse(c * dx + s * dy), _inverse(c * dy - s * dx)
    ta, tb = (-hx - rx) * inv_x, (hx - rx) * inv_x
    tc, td = (-hy - ry) * inv_y, (hy - ry) * inv_y
    te, tf = (geo[j, 2] - oz) * inv_dz, (geo[j, 3] - oz) * inv_dz
    tin = max(min(ta, tb), min(tc, td), min(te, tf))
    tout = min(max(ta, tb), max(tc, td), max(te, tf))
    return max(tin, 0.0) if (tin <= tout) & (tout >= 0.0) else np.inf


@njit(cache=True, inline="always", error_model="numpy")
def _hit_cylinder(ox, oy, oz, dx, dy, dz, inv_dz, h2, geo, j) -> float:
    """Distance along the unit ray to the solid cylinder ``geo[j]`` (0 from inside, inf on a
    miss)."""
    px, py = ox - geo[j, 0], oy - geo[j, 1]
    b = px * dx + py * dy
    cc = px * px + py * py - geo[j, 5]
    te, tf = (geo[j, 2] - oz) * inv_dz, (geo[j, 3] - oz) * inv_dz
    if h2 > _PARALLEL:
        disc = b * b - h2 * cc
        root = math.sqrt(max(disc, 0.0))
        inv_h2 = 1.0 / h2
        tin = max((-b - root) * inv_h2, min(te, tf))
        tout = min((-b + root) * inv_h2, max(te, tf))
        hit = (disc >= 0.0) & (tin <= tout) & (tout >= 0.0)
    else:  # a vertical ray: inside the circle for all t, or never
        tin, tout = min(te, tf), max(te, tf)
        hit = (cc <= 0.0) & (tin <= tout) & (tout >= 0.0)
    return max(tin, 0.0) if hit else np.inf


@njit(cache=True, inline="always", error_model="numpy")
def _exit(o: float, inv: float, lo: float, hi: float) -> float:
    """Ray parameter where ``o + t d`` leaves ``[lo, hi]`` along one axis (from inside)."""
    return max((lo - o) * inv, (hi - o) * inv)


@njit(cache=True, error_model="numpy")
def _ray_setup(r, w, ox, oy, oz, rot, bounds, dirs, t_limit, row) -> None:
    """World rays of image row ``r`` from ``(ox, oy, oz)`` in world ``w`` with attitude
    ``rot``, in one branch-free (vectorised) pass.

    Fills ``row`` ``(7, W)``: direction x, y, z, 1/dz, horizontal length squared, distance to
    where the ray leaves the walls (or its range), and its azimuth bin.
    """
    m00, m01, m02 = rot[0, 0], rot[0, 1], rot[0, 2]
    m10, m11, m12 = rot[1, 0], rot[1, 1], rot[1, 2]
    m20, m21, m22 = rot[2, 0], rot[2, 1], rot[2, 2]
    x0, y0, z0 = bounds[w, 0, 0], bounds[w, 0, 1], bounds[w, 0, 2]
    x1, y1, z1 = bounds[w, 1, 0], bounds[w, 1, 1], bounds[w, 1, 2]
    quarter = AZIMUTH_BINS / 4.0
    for c in range(dirs.shape[2]):
        bx, by, bz = dirs[0, r, c], dirs[1, r, c], dirs[2, r, c]
        dx = m00 * bx + m01 * by + m02 * bz
        dy = m10 * bx + m11 * by + m12 * bz
        dz = m20 * bx + m21 * by + m22 * bz
        inv_dz = _inverse(dz)
        walls = min(_exit(ox, _inverse(dx), x0, x1), _exit(oy, _inverse(dy), y0, y1))
        row[5, c] = min(t_limit[r, c], walls, _exit(oz, inv_dz, z0, z1))
        row[0, c], row[1, c], row[2, c], row[3, c] = dx, dy, dz, inv_dz
        row[4, c] = dx * dx + dy * dy
        row[6, c] = min(math.floor(_pseudo_angle(dx, dy) * quarter), AZIMUTH_BINS - 1)


@njit(cache=True)
def _work_arrays(cap: int):
    """One pose's work arrays for up to ``cap`` candidates: attitude ``(3, 3)``, used bins
    ``(B,)``, candidate geometry ``(cap, 9)``, kind, squared distance, bin span, ``bin_start``
    ``(B + 1,)``."""
    return (
        np.empty((3, 3)),
        np.empty(AZIMUTH_BINS, dtype=np.bool_),
        np.empty((cap, _GEO)),
        np.empty(cap, dtype=np.int64),
        np.empty(cap),
        np.empty(cap, dtype=np.int64),
        np.empty(cap, dtype=np.int64),
        np.empty(AZIMUTH_BINS + 1, dtype=np.int64),
    )


@njit(cache=True, error_model="numpy")
def _prepare(
    n, world, positions, quats, views, reach, boxes, cylinders, meta, cell_start, cell_items,
    box_trig, rot, used, geo, kind, dmin2, bin_lo, bin_hi, bin_start,
) -> np.ndarray:  # fmt: skip
    """Set up pose ``n`` in the given work arrays: attitude, used azimuth bins, candidates.

    Returns the candidate indices filed by azimuth bin, ``bin_start`` ``(B + 1,)`` pointing
    into them.
    """
    _quat_matrix(quats[n, 0], quats[n, 1], quats[n, 2], quats[n, 3], rot)
    _coverage(rot, views, used)
    bin_start[:] = 0
    n_cand = _gather(
        world[n], positions[n, 0], positions[n, 1], reach, boxes, cylinders, meta, cell_start,
        cell_items, box_trig, used, geo, kind, dmin2, bin_lo, bin_hi, bin_start[1:],
    )  # fmt: skip
    for b in range(AZIMUTH_BINS):
        bin_start[b + 1] += bin_start[b]
    items = np.empty(bin_start[AZIMUTH_BINS], dtype=np.int64)
    fill = bin_start[:AZIMUTH_BINS].copy()
    for j in range(n_cand):
        for b in range(bin_lo[j], bin_hi[j] + 1):
            if used[b % AZIMUTH_BINS]:
                items[fill[b % AZIMUTH_BINS]] = j
                fill[b % AZIMUTH_BINS] += 1
    return items


@njit(cache=True, error_model="numpy")
def _render_row(
    n, r, world, positions, rot, bounds, dirs, t_limit, scale, near, max_range, bin_start,
    items, geo, kind, dmin2, row, out,
) -> None:  # fmt: skip
    """Depth of image row ``r`` of pose ``n`` into ``out[n, r]`` (float32, m).

    ``rot``, ``bin_start``, ``items``, ``geo``, ``kind``, ``dmin2`` are pose ``n``'s work arrays
    (:func:`_prepare`); ``row`` ``(7, W)`` is scratch for :func:`_ray_setup`.
    """
    w = world[n]
    ox, oy, oz = positions[n, 0], positions[n, 1], positions[n, 2]
    width = out.shape[2]
    if not (
        bounds[w, 0, 0] <= ox <= bounds[w, 1, 0]
        and bounds[w, 0, 1] <= oy <= bounds[w, 1, 1]
        and bounds[w, 0, 2] <= oz <= bounds[w, 1, 2]
    ):
        for c in range(width):
            out[n, r, c] = max(min(0.0, max_range), near)  # the camera is inside the walls
        return
    _ray_setup(r, w, ox, oy, oz, rot, bounds, dirs, t_limit, row)
    for c in range(width):
        b = int(row[6, c])
        first, last = bin_start[b], bin_start[b + 1]
        if first == last:
            continue
        t = row[5, c]
        dx, dy, dz, inv_dz, h2 = row[0, c], row[1, c], row[2, c], row[3, c], row[4, c]
        for k in range(first, last):
            j = items[k]
            if dmin2[j] > t * t * h2 or t == 0.0:
                break
            if kind[j] == _KIND_BOX:
                t = min(t, _hit_box(ox, oy, oz, dx, dy, dz, inv_dz, h2, geo, j))
            else:
                t = min(t, _hit_cylinder(ox, oy, oz, dx, dy, dz, inv_dz, h2, geo, j))
        row[5, c] = t
    for c in range(width):
        out[n, r, c] = max(min(row[5, c] * scale[r, c], max_range), near)


@njit(cache=True, parallel=True, error_model="numpy")
def _render(
    world: np.ndarray,
    positions: np.ndarray,
    quats: np.ndarray,
    dirs: np.ndarray,
    scale: np.ndarray,
    t_limit: np.ndarray,
    views: np.ndarray,
    near: float,
    max_range: float,
    reach: float,
    n_threads: int,
    bounds: np.ndarray,
    boxes: np.ndarray,
    n_boxes: np.ndarray,
    cylinders: np.ndarray,
    n_cylinders: np.ndarray,
    box_sweep: np.ndarray,
    cylinder_sweep: np.ndarray,
    version: np.ndarray,
    built: np.ndarray,
    meta: np.ndarray,
    cell_start: np.ndarray,
    cell_items: np.ndarray,
    box_trig: np.ndarray,
    out: np.ndarray,
) -> int:
    """Render ``out[n] (H, W_total) float32`` for every pose; rebuild stale grids first.

    One parallel region a call, one chunk of work a thread: whole poses in turn (with the
    thread's own work arrays, each frame written by one thread, so that threads share no cache
    line they write), or, for a single pose, a band of its rows. Returns -1 if a world index is
    out of range (nothing rendered), else 0.
    """
    n_poses = world.shape[0]
    n_worlds = version.shape[0]
    for n in range(n_poses):
        if world[n] < 0 or world[n] >= n_worlds:
            return -1
    for w in range(n_worlds):
        if built[w] != version[w]:
            _build_grid(
                w, reach, bounds, boxes, n_boxes, cylinders, n_cylinders, box_sweep,
                cylinder_sweep, meta, cell_start, cell_items, box_trig,
            )  # fmt: skip
            built[w] = version[w]
    cap, height, width = cell_items.shape[1], dirs.shape[1], dirs.shape[2]
    bands = n_poses == 1 and n_threads > 1
    n_chunks = max(n_threads if bands else min(n_threads, n_poses), 1)
    rot, used, geo, kind, dmin2, bin_lo, bin_hi, bin_start = _work_arrays(cap)
    items = np.empty(0, dtype=np.int64)
    if bands:  # every chunk reads these
        items = _prepare(
            0, world, positions, quats, views, reach, boxes, cylinders, meta, cell_start,
            cell_items, box_trig, rot, used, geo, kind, dmin2, bin_lo, bin_hi, bin_start,
        )  # fmt: skip
    for chunk in prange(n_chunks):
        row = np.empty((7, width))
        if bands:
            for r in range(chunk * height // n_chunks, (chunk + 1) * height // n_chunks):
                _render_row(
                    0, r, world, positions, rot, bounds, dirs, t_limit, scale, near, max_range,
                    bin_start, items, geo, kind, dmin2, row, out,
                )  # fmt: skip
        else:
            # This thread's own work arrays, reused pose after pose.
            w_rot, w_used, w_geo, w_kind, w_dmin2, w_lo, w_hi, w_start = _work_arrays(cap)
            for n in range(chunk, n_poses, n_chunks):
                w_items = _prepare(
                    n, world, positions, quats, views, reach, boxes, cylinders, meta,
                    cell_start, cell_items, box_trig, w_rot, w_used, w_geo, w_kind, w_dmin2,
                    w_lo, w_hi, w_start,
                )  # fmt: skip
                for r in range(height):
                    _render_row(
                        n, r, world, positions, w_rot, bounds, dirs, t_limit, scale, near,
                        max_range, w_start, w_items, w_geo, w_kind, w_dmin2, row, out,
                    )  # fmt: skip
    return 0


# ------------------------------------------------------------------ public API


class DepthRenderer:
    """Renders depth frames of camera poses in the worlds of a :class:`SceneBatch`.

    Holds the per-world culling grids; :meth:`render` rebuilds a world's grid only when its
    ``batch.version`` changed. Moving obstacles are read at their current positions every call.

    Calls with at least ``parallel_min_poses`` poses run on Numba's threads (poses x rows);
    smaller ones on the calling thread alone: one 84x84 frame is too little work to share, and
    a thread team that must be woken (or is descheduled on a busy machine) costs more than it
    gains.
    """

    def __init__(
        self, batch: SceneBatch, camera: Camera | None = None, parallel_min_poses: int = 2
    ) -> None:
        self.batch = batch
        self.camera = camera if camera is not None else Camera()
        self.parallel_min_poses = parallel_min_poses
        dirs, self._scale = self.camera.rays()
        self._dirs = np.ascontiguousarray(dirs.transpose(2, 0, 1))  # (3, H, W_total)
        self._views = _camera_views(self.camera)
        self._t_limit = self.camera.max_range_m / self._scale  # (H, W_total) m along the ray
        self._reach = float(self._t_limit.max())  # horizontal reach of any ray (m)
        w = batch.n_worlds
        max_boxes, max_cylinders = batch.boxes.shape[1], batch.cylinders.shape[1]
        self._built = np.full(w, -1, dtype=np.int64)
        self._meta = np.zeros((w, _META))
        self._cell_start = np.zeros((w, GRID_MAX_CELLS * GRID_MAX_CELLS + 1), dtype=np.int64)
        self._cell_items = np.zeros((w, max_boxes + max_cylinders), dtype=np.int64)
        self._box_trig = np.zeros((w, max_boxes, 2))

    def render(
        self,
        world: np.ndarray,
        positions: np.ndarray,
        quats: np.ndarray,
        out: np.ndarray | None = None,
    ) -> np.ndarray:
        """Depth frames ``(N, H, W_total)`` float32 (m) of N camera poses.

        ``world`` ``(N,)`` int64 world index of each pose, ``positions`` ``(N, 3)`` float64 (m),
        ``quats`` ``(N, 4)`` float64 body attitude (w, x, y, z). Pixels with nothing within range
        read ``max_range_m``; pixels closer than ``near_m`` (or a camera inside a solid) read
        ``near_m``. ``out``, if given, must be a C-contiguous float32 array of that shape.
        """
        world = np.ascontiguousarray(world, dtype=np.int64).reshape(-1)
        positions = np.ascontiguousarray(positions, dtype=np.float64)
        quats = np.ascontiguousarray(quats, dtype=np.float64)
        n = world.shape[0]
        if positions.shape != (n, 3) or quats.shape != (n, 4):
            raise ValueError(
                f"positions {positions.shape} and quats {quats.shape} must be ({n}, 3) and "
                f"({n}, 4) for {n} world indices"
            )
        shape = (n, *self.camera.image_shape)
        if out is None:
            out = np.empty(shape, dtype=np.float32)
        elif out.shape != shape or out.dtype != np.float32 or not out.flags.c_contiguous:
            raise ValueError(f"out must be a C-contiguous float32 array of shape {shape}")
        threads = numba.get_num_threads()
        alone = n < self.parallel_min_poses and threads > 1
        if alone:
            numba.set_num_threads(1)
        b = self.batch
        try:
            status = _render(
                world, positions, quats, self._dirs, self._scale, self._t_limit, self._views,
                self.camera.near_m, self.camera.max_range_m, self._reach,
                1 if alone else threads, b.bounds, b.boxes, b.n_boxes, b.cylinders,
                b.n_cylinders, b.box_sweep, b.cylinder_sweep, b.version, self._built, self._meta,
                self._cell_start, self._cell_items, self._box_trig, out,
            )  # fmt: skip
        finally:
            if alone:
                numba.set_num_threads(threads)
        if status < 0:
            raise ValueError(f"world indices must be in [0, {b.n_worlds}), got {world}")
        return out


def render_scene(
    scene: Scene,
    position: np.ndarray,
    quat: np.ndarray = (1.0, 0.0, 0.0, 0.0),
    camera: Camera | None = None,
) -> np.ndarray:
    """One depth frame ``(H, W_total)`` float32 (m) of ``scene`` from one pose (a convenience)."""
    renderer = DepthRenderer(SceneBatch.of([scene]), camera)
    return renderer.render(
        np.zeros(1, dtype=np.int64),
        np.asarray(position, dtype=np.float64).reshape(1, 3),
        np.asarray(quat, dtype=np.float64).reshape(1, 4),
    )[0]


# ------------------------------------------------------------------ NumPy reference


def _reference_matrices(quats: np.ndarray) -> np.ndarray:
    w, x, y, z = quats.T
    norm = np.sqrt(w * w + x * x + y * y + z * z)
    w, x, y, z = w / norm, x / norm, y / norm, z / norm
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        axis=1,
    )


def _reference_inverse(d: np.ndarray) -> np.ndarray:
    with np.errstate(divide="ignore"):
        return np.where(np.abs(d) > _PARALLEL, 1.0 / d, _HUGE)


def _reference_slab(o, inv, lo, hi):
    """The rays' parameter interval inside ``lo <= o + t d <= hi`` (``inv`` = 1/d)."""
    ta, tb = (lo - o) * inv, (hi - o) * inv
    return np.minimum(ta, tb), np.maximum(ta, tb)


def _reference_first_hit(tin: np.ndarray, tout: np.ndarray, hit: np.ndarray) -> np.ndarray:
    hit = hit & (tin <= tout) & (tout >= 0.0)
    return np.where(hit, np.maximum(tin, 0.0), np.inf)


def render_reference(
    scene: Scene, positions: np.ndarray, quats: np.ndarray, camera: Camera | None = None
) -> np.ndarray:
    """Brute-force NumPy depth ``(N, H, W_total)`` float32: every ray against every primitive.

    The reference the jitted :class:`DepthRenderer` is tested against; slow, no culling.
    """
    camera = camera if camera is not None else Camera()
    positions = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
    quats = np.asarray(quats, dtype=np.float64).reshape(-1, 4)
    dirs_body, scale = camera.rays()
    height, width = camera.image_shape
    body = dirs_body.reshape(-1, 3)
    t_limit = (camera.max_range_m / scale).reshape(-1)
    lo, hi = scene.bounds
    frames = np.empty((len(positions), height, width), dtype=np.float32)
    for n, (o, m) in enumerate(zip(positions, _reference_matrices(quats), strict=True)):
        d = [m[a, 0] * body[:, 0] + m[a, 1] * body[:, 1] + m[a, 2] * body[:, 2] for a in range(3)]
        dx, dy, dz = d
        inv = [_reference_inverse(d[a]) for a in range(3)]
        exits = [np.maximum((lo[a] - o[a]) * inv[a], (hi[a] - o[a]) * inv[a]) for a in range(3)]
        t = np.minimum(t_limit, np.minimum(np.minimum(exits[0], exits[1]), exits[2]))
        if np.any(o < lo) or np.any(o > hi):
            t = np.zeros_like(t)
        for cx, cy, cz, hx, hy, hz, yaw in scene.boxes:
            c, s = math.cos(yaw), math.sin(yaw)
            px, py = o[0] - cx, o[1] - cy
            rx, ry = c * px + s * py, c * py - s * px
            x_in, x_out = _reference_slab(rx, _reference_inverse(c * dx + s * dy), -hx, hx)
            y_in, y_out = _reference_slab(ry, _reference_inverse(c * dy - s * dx), -hy, hy)
            z_in, z_out = _reference_slab(o[2], inv[2], cz - hz, cz + hz)
            tin = np.maximum(np.maximum(x_in, y_in), z_in)
            tout = np.minimum(np.minimum(x_out, y_out), z_out)
            t = np.minimum(t, _reference_first_hit(tin, tout, True))
        h2 = dx * dx + dy * dy
        slanted = h2 > _PARALLEL
        with np.errstate(divide="ignore"):
            inv_h2 = 1.0 / h2
        for cx, cy, radius, z0, z1 in scene.cylinders:
            px, py = o[0] - cx, o[1] - cy
            b = px * dx + py * dy
            cc = px * px + py * py - radius * radius
            disc = b * b - h2 * cc
            root = np.sqrt(np.maximum(disc, 0.0))
            z_in, z_out = _reference_slab(o[2], inv[2], z0, z1)
            with np.errstate(invalid="ignore"):
                tin = np.where(slanted, np.maximum((-b - root) * inv_h2, z_in), z_in)
                tout = np.where(slanted, np.minimum((-b + root) * inv_h2, z_out), z_out)
            hit = np.where(slanted, disc >= 0.0, cc <= 0.0)
            t = np.minimum(t, _reference_first_hit(tin, tout, hit))
        depth = np.clip(t * scale.reshape(-1), camera.near_m, camera.max_range_m)
        frames[n] = depth.reshape(height, width)
    return frames


# ------------------------------------------------------------------ noise


@dataclass(frozen=True)
class DepthNoise:
    """A depth sensor's imperfections, drawn from the caller's generator.

    - ``sigma_rel``: proportional Gaussian noise, ``d * (1 + sigma_rel * N(0, 1))``.
    - ``dropout``: probability that a pixel returns nothing; it then reads ``dropout_m``
      (``None``: the sensor's range, as a missing return).
    - ``range_m``: the sensor's usable range (``None``: the camera's ``max_range_m``); readings
      are clipped to ``[camera.near_m, range_m]``.

    With every field at its default, :meth:`apply` draws nothing from the generator.
    """

    sigma_rel: float = 0.0
    dropout: float = 0.0
    dropout_m: float | None = None
    range_m: float | None = None

    def __post_init__(self) -> None:
        if not self.sigma_rel >= 0.0:
            raise QuaddqnError(f"depth noise: sigma_rel: must be >= 0, got {self.sigma_rel}")
        if not 0.0 <= self.dropout <= 1.0:
            raise QuaddqnError(f"depth noise: dropout: must be in [0, 1], got {self.dropout}")
        if self.range_m is not None and not self.range_m > 0.0:
            raise QuaddqnError(f"depth noise: range_m: must be > 0, got {self.range_m}")

    def apply(self, depth: np.ndarray, rng: np.random.Generator, camera: Camera) -> np.ndarray:
        """A noisy float32 copy of ``depth`` (any shape, m)."""
        far = camera.max_range_m if self.range_m is None else min(self.range_m, camera.max_range_m)
        noisy = np.array(depth, dtype=np.float32, copy=True)
        if self.sigma_rel > 0.0:
            noisy *= 1.0 + np.float32(self.sigma_rel) * rng.standard_normal(
                noisy.shape, dtype=np.float32
            )
        if self.dropout > 0.0:
            lost = rng.random(noisy.shape, dtype=np.float32) < self.dropout
            noisy[lost] = far if self.dropout_m is None else self.dropout_m
        np.clip(noisy, camera.near_m, far, out=noisy)
        return noisy
