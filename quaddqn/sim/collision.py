"""The drone as a sphere against the arena: whether it touches, where, along which normal, how deep.

What AirSim's ``getCollisionInfo`` reports, for a sphere of radius ``r`` centred at ``p``
against the solid enclosure (floor, ceiling, four walls: the drone flies inside
``bounds``), boxes (vertical extrusions of a rotated rectangle) and vertical cylinders
(:mod:`quaddqn.sim.scene` layouts). Moving obstacles are wherever the scene batch put them last.

Every primitive has a signed distance ``d`` from the sphere's centre (positive outside the
solid, negative inside; for the enclosure, the distance to each face from inside). The nearest
surface decides the contact:

- ``hit``: ``d < r``; ``depth = r - d`` (m, penetration);
- ``point``: the nearest point on that surface (m, world);
- ``normal``: the unit surface normal there, pointing out of the solid towards the drone.

:func:`sphere_contact` is the jitted kernel for one position; :func:`contacts` and
:func:`clearance` batch it over drones. :func:`contact_reference` is a plain NumPy reference.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit, prange

from quaddqn.sim.scene import SceneBatch

#: Which surface a contact is on.
SURFACE_BOUNDS = 0
SURFACE_BOX = 1
SURFACE_CYLINDER = 2


@dataclass
class Contact:
    """Contacts of ``N`` drones: ``hit`` (N,) bool, ``point`` (N, 3) m, ``normal`` (N, 3)
    unit, ``depth`` (N,) m, ``substep`` (N,) int64 (the physics substep of a call after which
    the contact was found, -1 without contact). Rows without a hit are zero."""

    hit: np.ndarray
    point: np.ndarray
    normal: np.ndarray
    depth: np.ndarray
    substep: np.ndarray

    @classmethod
    def empty(cls, n: int) -> Contact:
        """No contact for ``n`` drones."""
        return cls(
            hit=np.zeros(n, dtype=bool),
            point=np.zeros((n, 3)),
            normal=np.zeros((n, 3)),
            depth=np.zeros(n),
            substep=np.full(n, -1, dtype=np.int64),
        )


# ------------------------------------------------------------------ jitted kernels


@njit(cache=True, inline="always")
def _box_local(box: np.ndarray, px: float, py: float, pz: float):
    c = math.cos(box[6])
    s = math.sin(box[6])
    dx = px - box[0]
    dy = py - box[1]
    return c * dx + s * dy, -s * dx + c * dy, pz - box[2], c, s


@njit(cache=True)
def _box_distance(box: np.ndarray, px: float, py: float, pz: float) -> float:
    lx, ly, lz, _, _ = _box_local(box, px, py, pz)
    qx = abs(lx) - box[3]
    qy = abs(ly) - box[4]
    qz = abs(lz) - box[5]
    ox, oy, oz = max(qx, 0.0), max(qy, 0.0), max(qz, 0.0)
    return math.sqrt(ox * ox + oy * oy + oz * oz) + min(max(qx, max(qy, qz)), 0.0)


@njit(cache=True)
def _cylinder_distance(cyl: np.ndarray, px: float, py: float, pz: float) -> float:
    qr = math.hypot(px - cyl[0], py - cyl[1]) - cyl[2]
    qz = abs(pz - 0.5 * (cyl[3] + cyl[4])) - 0.5 * (cyl[4] - cyl[3])
    outside = math.hypot(max(qr, 0.0), max(qz, 0.0))
    return outside + min(max(qr, qz), 0.0)


@njit(cache=True)
def _bounds_distance(bounds: np.ndarray, px: float, py: float, pz: float):
    # distance to each face from inside: x min, x max, y min, y max, floor, ceiling
    best, face = px - bounds[0, 0], 0
    d = bounds[1, 0] - px
    if d < best:
        best, face = d, 1
    d = py - bounds[0, 1]
    if d < best:
        best, face = d, 2
    d = bounds[1, 1] - py
    if d < best:
        best, face = d, 3
    d = pz - bounds[0, 2]
    if d < best:
        best, face = d, 4
    d = bounds[1, 2] - pz
    if d < best:
        best, face = d, 5
    return best, face


@njit(cache=True)
def nearest_surface(
    bounds: np.ndarray,
    boxes: np.ndarray,
    n_boxes: int,
    cylinders: np.ndarray,
    n_cylinders: int,
    px: float,
    py: float,
    pz: float,
):
    """Signed distance (m) from ``(px, py, pz)`` to the nearest surface of one world, and that
    surface as ``(kind, index)``: kind :data:`SURFACE_BOUNDS` (index = face: x min, x max,
    y min, y max, floor, ceiling), :data:`SURFACE_BOX` or :data:`SURFACE_CYLINDER` (row)."""
    best, index = _bounds_distance(bounds, px, py, pz)
    kind = SURFACE_BOUNDS
    for b in range(n_boxes):
        d = _box_distance(boxes[b], px, py, pz)
        if d < best:
            best, kind, index = d, SURFACE_BOX, b
    for j in range(n_cylinders):
        d = _cylinder_distance(cylinders[j], px, py, pz)
        if d < best:
            best, kind, index = d, SURFACE_CYLINDER, j
    return best, kind, index


@njit(cache=True)
def _box_surface(box: np.ndarray, px: float, py: float, pz: float):
    lx, ly, lz, c, s = _box_local(box, px, py, pz)
    hx, hy, hz = box[3], box[4], box[5]
    qx, qy, qz = abs(lx) - hx, abs(ly) - hy, abs(lz) - hz
    if qx > 0.0 or qy > 0.0 or qz > 0.0:
        cx = min(max(lx, -hx), hx)
        cy = min(max(ly, -hy), hy)
        cz = min(max(lz, -hz), hz)
        nx, ny, nz = lx - cx, ly - cy, lz - cz
        d = math.sqrt(nx * nx + ny * ny + nz * nz)
        nx, ny, nz = nx / d, ny / d, nz / d
    else:
        cx, cy, cz = lx, ly, lz
        nx = ny = nz = 0.0
        if qx >= qy and qx >= qz:
            d = qx
            nx = 1.0 if lx >= 0.0 else -1.0
            cx = nx * hx
        elif qy >= qz:
            d = qy
            ny = 1.0 if ly >= 0.0 else -1.0
            cy = ny * hy
        else:
            d = qz
            nz = 1.0 if lz >= 0.0 else -1.0
            cz = nz * hz
    return (
        d,
        box[0] + c * cx - s * cy,
        box[1] + s * cx + c * cy,
        box[2] + cz,
        c * nx - s * ny,
        s * nx + c * ny,
        nz,
    )


@njit(cache=True)
def _cylinder_surface(cyl: np.ndarray, px: float, py: float, pz: float):
    dx, dy = px - cyl[0], py - cyl[1]
    r = math.hypot(dx, dy)
    ux, uy = (dx / r, dy / r) if r > 1e-12 else (1.0, 0.0)
    radius, z0, z1 = cyl[2], cyl[3], cyl[4]
    qr = r - radius
    qz = abs(pz - 0.5 * (z0 + z1)) - 0.5 * (z1 - z0)
    if qr > 0.0 or qz > 0.0:
        rc = min(r, radius)
        cx, cy, cz = cyl[0] + ux * rc, cyl[1] + uy * rc, min(max(pz, z0), z1)
        nx, ny, nz = px - cx, py - cy, pz - cz
        d = math.sqrt(nx * nx + ny * ny + nz * nz)
        return d, cx, cy, cz, nx / d, ny / d, nz / d
    if qr >= qz:
        return qr, cyl[0] + ux * radius, cyl[1] + uy * radius, pz, ux, uy, 0.0
    if pz >= 0.5 * (z0 + z1):
        return qz, px, py, z1, 0.0, 0.0, 1.0
    return qz, px, py, z0, 0.0, 0.0, -1.0


@njit(cache=True)
def _bounds_surface(bounds: np.ndarray, face: int, px: float, py: float, pz: float):
    # faces as _bounds_distance numbers them; normals point into the enclosure
    if face == 0:
        return px - bounds[0, 0], bounds[0, 0], py, pz, 1.0, 0.0, 0.0
    if face == 1:
        return bounds[1, 0] - px, bounds[1, 0], py, pz, -1.0, 0.0, 0.0
    if face == 2:
        return py - bounds[0, 1], px, bounds[0, 1], pz, 0.0, 1.0, 0.0
    if face == 3:
        return bounds[1, 1] - py, px, bounds[1, 1], pz, 0.0, -1.0, 0.0
    if face == 4:
        return pz - bounds[0, 2], px, py, bounds[0, 2], 0.0, 0.0, 1.0
    return bounds[1, 2] - pz, px, py, bounds[1, 2], 0.0, 0.0, -1.0


@njit(cache=True)
def surface_contact(
    bounds: np.ndarray,
    boxes: np.ndarray,
    cylinders: np.ndarray,
    kind: int,
    index: int,
    px: float,
    py: float,
    pz: float,
):
    """``(distance, point x, y, z, normal x, y, z)`` of ``(px, py, pz)`` to one surface
    (as :func:`nearest_surface` names it); distance signed, normal out of the solid."""
    if kind == SURFACE_BOX:
        return _box_surface(boxes[index], px, py, pz)
    if kind == SURFACE_CYLINDER:
        return _cylinder_surface(cylinders[index], px, py, pz)
    return _bounds_surface(bounds, index, px, py, pz)


@njit(cache=True)
def sphere_contact(
    bounds: np.ndarray,
    boxes: np.ndarray,
    n_boxes: int,
    cylinders: np.ndarray,
    n_cylinders: int,
    position: np.ndarray,
    radius: float,
):
    """Contact of a sphere (``position`` (3,), ``radius`` m) with one world (``bounds`` (2, 3),
    ``boxes`` (MB, 7) of which ``n_boxes`` used, ``cylinders`` (MC, 5)): ``(hit, depth,
    point (3,), normal (3,))``, see the module docstring. Without a hit, depth is
    ``radius - clearance`` (negative) and point/normal belong to the nearest surface."""
    px, py, pz = position[0], position[1], position[2]
    _, kind, index = nearest_surface(bounds, boxes, n_boxes, cylinders, n_cylinders, px, py, pz)
    d, cx, cy, cz, nx, ny, nz = surface_contact(bounds, boxes, cylinders, kind, index, px, py, pz)
    point = np.array([cx, cy, cz])
    normal = np.array([nx, ny, nz])
    return d < radius, radius - d, point, normal


@njit(cache=True, parallel=True)
def _contacts(bounds, boxes, n_boxes, cyls, n_cyls, world, positions, radius, out_d, out_pn):
    for i in prange(positions.shape[0]):
        w = world[i]
        px, py, pz = positions[i, 0], positions[i, 1], positions[i, 2]
        _, kind, index = nearest_surface(
            bounds[w], boxes[w], n_boxes[w], cyls[w], n_cyls[w], px, py, pz
        )
        d, cx, cy, cz, nx, ny, nz = surface_contact(
            bounds[w], boxes[w], cyls[w], kind, index, px, py, pz
        )
        out_d[i] = d
        out_pn[i, 0], out_pn[i, 1], out_pn[i, 2] = cx, cy, cz
        out_pn[i, 3], out_pn[i, 4], out_pn[i, 5] = nx, ny, nz


@njit(cache=True, parallel=True)
def _clearance(bounds, boxes, n_boxes, cyls, n_cyls, world, positions, out):
    for i in prange(positions.shape[0]):
        w = world[i]
        out[i] = nearest_surface(
            bounds[w],
            boxes[w],
            n_boxes[w],
            cyls[w],
            n_cyls[w],
            positions[i, 0],
            positions[i, 1],
            positions[i, 2],
        )[0]


def _batch_args(batch: SceneBatch, world: np.ndarray, positions: np.ndarray):
    world = np.ascontiguousarray(world, dtype=np.int64)
    positions = np.ascontiguousarray(positions, dtype=np.float64).reshape(-1, 3)
    if len(world) != len(positions):
        raise ValueError(f"world has {len(world)} rows, positions {len(positions)}")
    if len(world) and (world.min() < 0 or world.max() >= batch.n_worlds):
        raise ValueError(f"world indices must be in [0, {batch.n_worlds})")
    geometry = (batch.bounds, batch.boxes, batch.n_boxes, batch.cylinders, batch.n_cylinders)
    return geometry, world, positions


def contacts(batch: SceneBatch, world: np.ndarray, positions: np.ndarray, radius: float) -> Contact:
    """Contacts of spheres of ``radius`` m at ``positions`` (N, 3) in worlds ``world`` (N,)
    of ``batch``; ``substep`` is 0 where hit."""
    geometry, world, positions = _batch_args(batch, world, positions)
    n = len(world)
    d = np.empty(n)
    pn = np.empty((n, 6))
    _contacts(*geometry, world, positions, float(radius), d, pn)
    hit = d < radius
    out = Contact.empty(n)
    out.hit = hit
    out.point[hit] = pn[hit, 0:3]
    out.normal[hit] = pn[hit, 3:6]
    out.depth[hit] = radius - d[hit]
    out.substep[hit] = 0
    return out


def clearance(batch: SceneBatch, world: np.ndarray, positions: np.ndarray) -> np.ndarray:
    """Signed distance (N,) m from ``positions`` (N, 3) in worlds ``world`` (N,) to the nearest
    surface, bounds included: positive in free space, negative inside a solid."""
    geometry, world, positions = _batch_args(batch, world, positions)
    out = np.empty(len(world))
    _clearance(*geometry, world, positions, out)
    return out


# ------------------------------------------------------------------ NumPy reference


def contact_reference(
    bounds: np.ndarray,
    boxes: np.ndarray,
    cylinders: np.ndarray,
    position: np.ndarray,
    radius: float,
) -> tuple[bool, float, np.ndarray, np.ndarray]:
    """Plain NumPy reference of :func:`sphere_contact` for one world (``boxes`` (nb, 7) and
    ``cylinders`` (nc, 5), only the rows in use): ``(hit, depth, point, normal)``."""
    p = np.asarray(position, dtype=np.float64)
    candidates = []  # (distance, point, normal)
    inside = np.concatenate([p - bounds[0], bounds[1] - p])
    for face, d in enumerate(inside):
        axis, upper = face % 3, face // 3
        point = p.copy()
        point[axis] = bounds[upper, axis]
        candidates.append((d, point, np.eye(3)[axis] * (-1.0 if upper else 1.0)))
    for box in np.asarray(boxes).reshape(-1, 7):
        c, s = np.cos(box[6]), np.sin(box[6])
        rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        local = rot.T @ (p - box[0:3])
        half = box[3:6]
        q = np.abs(local) - half
        if np.any(q > 0):
            near = np.clip(local, -half, half)
            d = np.linalg.norm(local - near)
            normal = (local - near) / d
        else:
            axis = int(np.argmax(q))
            d = q[axis]
            normal = np.eye(3)[axis] * (1.0 if local[axis] >= 0 else -1.0)
            near = local.copy()
            near[axis] = normal[axis] * half[axis]
        candidates.append((d, box[0:3] + rot @ near, rot @ normal))
    for cyl in np.asarray(cylinders).reshape(-1, 5):
        centre, r_cyl, z0, z1 = cyl[0:2], cyl[2], cyl[3], cyl[4]
        offset = p[0:2] - centre
        r = np.linalg.norm(offset)
        u = offset / r if r > 1e-12 else np.array([1.0, 0.0])
        qr, qz = r - r_cyl, abs(p[2] - (z0 + z1) / 2) - (z1 - z0) / 2
        if qr > 0 or qz > 0:
            near = np.append(centre + u * min(r, r_cyl), np.clip(p[2], z0, z1))
            d = np.linalg.norm(p - near)
            normal = (p - near) / d
        elif qr >= qz:
            d, near, normal = qr, np.append(centre + u * r_cyl, p[2]), np.append(u, 0.0)
        else:
            top = p[2] >= (z0 + z1) / 2
            d = qz
            near = np.array([p[0], p[1], z1 if top else z0])
            normal = np.array([0.0, 0.0, 1.0 if top else -1.0])
        candidates.append((d, near, normal))
    d, point, normal = min(candidates, key=lambda item: item[0])
    return bool(d < radius), float(radius - d), point, normal
