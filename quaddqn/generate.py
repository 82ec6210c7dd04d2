"""Procedural layouts: a zone's ``[zones.NAME.generate]`` table and the obstacles it draws.

A generated zone draws a new layout for every episode from that episode's generator, so the
same seed gives the same layout. Families (``family = ...``):

- ``pillars``: cylinders scattered over the zone (``count`` or ``density``, ``radius_m``);
- ``slalom``: walls across the zone, spread along the start--goal line, each leaving a gap
  (``gap_m``) at alternating sides (``count`` walls, ``thickness_m``);
- ``rooms``: walls across the zone, each with a door (``gap_m`` wide) at a random place;
- slalom and rooms: with ``spacing_m`` set, consecutive walls stand at least that far apart,
  and the first and last that far from the start and the goal (drawn uniformly among the
  placements that keep it; fewer walls than ``count`` where the route leaves no room). A
  drone at constant speed turns on a circle: a gap far to the side of a wall that stands
  closer behind the last than about two turning radii cannot be reached.
- ``streets``: a grid of blocks (sides ``size_m``) and streets between them (``gap_m`` wide),
  each block present with probability ``fill``;
- ``mix``: ``count`` obstacles, each a pillar, a turned block (``size_m``) or a short wall.

Every family: obstacles stand from the floor to ``height_m``; none comes within ``keep_clear_m``
of the start or the goal; a fraction ``moving`` of them sways along a random horizontal axis
(``amplitude_m``, ``period_s``; by default at most 1.18 m/s at the middle of a sweep, no faster
than Wobbles zone D's swaying pillar, 1.26 m/s). A layout is kept only if a route of free cells
at least ``clearance_m`` wide joins the start, the checkpoints and the goal (by default twice
the quadcopter's 0.5 m diameter; checked on an occupancy grid, with movers over their whole
sweep); otherwise it is redrawn, at most ``tries`` times, and then loading or the episode fails
with one line naming the file and the zone's ``generate`` table. Ranges are ``[low, high]``,
drawn uniformly (counts as integers, both ends included).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from quaddqn.geodesic import occupancy, reachable
from quaddqn.sim.scene import KIND_BOX, KIND_CYLINDER, Scene

FAMILIES = ("pillars", "slalom", "rooms", "streets", "mix")
#: The quadcopter's diameter (m): twice the default drone's collision radius.
DRONE_DIAMETER_M = 0.5
#: Cell size (m) of the feasibility check's occupancy grid.
FEASIBILITY_RESOLUTION_M = 0.2
#: Draws per obstacle before a pillar field gives up placing one clear of start and goal.
_PLACEMENT_TRIES = 30


@dataclass(frozen=True)
class Generator:
    """A zone's layout generator, as loaded (see the module docstring for each key)."""

    family: str
    count: tuple[int, int] = (0, 0)
    density: tuple[float, float] = (0.0, 0.0)  # obstacles per 100 m^2 (pillars, mix)
    radius_m: tuple[float, float] = (0.3, 0.6)
    size_m: tuple[float, float] = (1.0, 3.0)
    gap_m: tuple[float, float] = (1.5, 3.0)
    spacing_m: float = 0.0  # slalom, rooms: least distance between consecutive walls (0: any)
    thickness_m: tuple[float, float] = (0.2, 0.5)
    fill: float = 0.6
    height_m: float = 4.0
    moving: float = 0.0
    amplitude_m: tuple[float, float] = (0.5, 1.5)
    period_s: tuple[float, float] = (8.0, 12.0)  # peak speed 2 pi A / T: at most 1.18 m/s
    keep_clear_m: float = 2.0
    clearance_m: float = 2 * DRONE_DIAMETER_M
    tries: int = 50

    def capacity(self, bounds: np.ndarray) -> tuple[int, int]:
        """The most boxes and cylinders one layout of this generator can hold in ``bounds``."""
        area = float(np.prod(bounds[1, :2] - bounds[0, :2]))
        most = max(self.count[1], int(math.ceil(self.density[1] * area / 100.0)))
        if self.family == "pillars":
            return 0, most
        if self.family == "slalom":
            return self.count[1], 0
        if self.family == "rooms":
            return 2 * self.count[1], 0
        if self.family == "streets":
            pitch = self.size_m[1] + self.gap_m[0]
            nx, ny = (int(math.ceil(s / pitch)) + 1 for s in bounds[1, :2] - bounds[0, :2])
            return nx * ny, 0
        return most, most  # mix


def parse(reader, zone_bounds: np.ndarray) -> Generator:
    """A :class:`Generator` from an arena file's ``generate`` table (``reader``: the arena
    loader's typed table reader, which names the key in every error)."""
    family = reader.text("family")
    if family not in FAMILIES:
        raise reader.error("family", f"must be one of {', '.join(FAMILIES)}, got {family!r}")

    def span(name: str, default, minimum: float = 0.0, strict: bool = False, integer=False):
        values = reader.vector(name, 2, list(default))
        for i, v in enumerate(values):
            key = f"{reader.key(name)}[{i}]"
            if integer and v != int(v):
                raise _error(reader, key, f"must be a whole number, got {v:g}")
            if v < minimum or (strict and v <= minimum):
                rule = ">" if strict else ">="
                raise _error(reader, key, f"must be {rule} {minimum:g}, got {v:g}")
        if values[1] < values[0]:
            raise reader.error(name, f"must be [low, high] with low <= high, got {values.tolist()}")
        return (int(values[0]), int(values[1])) if integer else (values[0], values[1])

    counted = family in ("slalom", "rooms") or reader.has("count")
    if reader.has("count") and reader.has("density"):
        raise reader.error("density", "give either count or density, not both")
    if family in ("pillars", "mix") and not (reader.has("count") or reader.has("density")):
        raise reader.error("count", "is required (or density)")
    if family in ("slalom", "rooms") and reader.has("density"):
        raise reader.error("density", f"is not a key of {family} (walls are counted: count)")
    count = span("count", (1, 1), minimum=1, integer=True) if counted else (0, 0)
    density = (0.0, 0.0) if counted or family == "streets" else span("density", (0, 0), 0, True)
    height = reader.number("height_m", 4.0, minimum=0.0, strict=True)
    floor, ceiling = zone_bounds[0, 2], zone_bounds[1, 2]
    if height > ceiling - floor:
        raise reader.error("height_m", f"must be <= the zone's height {ceiling - floor:g}")
    moving = reader.number("moving", 0.0, minimum=0.0)
    if moving > 1:
        raise reader.error("moving", f"must be a fraction in [0, 1], got {moving:g}")
    fill = reader.number("fill", 0.6, minimum=0.0)
    if fill > 1:
        raise reader.error("fill", f"must be a fraction in [0, 1], got {fill:g}")
    if reader.has("spacing_m") and family not in ("slalom", "rooms"):
        raise reader.error("spacing_m", f"is not a key of {family} (only slalom and rooms)")
    spacing = reader.number("spacing_m", 0.0, minimum=0.0)
    tries = reader.number("tries", 50, minimum=1)
    if tries != int(tries):
        raise reader.error("tries", f"must be a whole number, got {tries:g}")
    generator = Generator(
        family=family,
        count=count,
        density=density,
        radius_m=span("radius_m", (0.3, 0.6), strict=True),
        size_m=span("size_m", (1.0, 3.0), strict=True),
        gap_m=span("gap_m", (1.5, 3.0), strict=True),
        spacing_m=spacing,
        thickness_m=span("thickness_m", (0.2, 0.5), strict=True),
        fill=fill,
        height_m=height,
        moving=moving,
        amplitude_m=span("amplitude_m", (0.5, 1.5)),
        period_s=span("period_s", (8.0, 12.0), strict=True),
        keep_clear_m=reader.number("keep_clear_m", 2.0, minimum=0.0),
        clearance_m=reader.number("clearance_m", 2 * DRONE_DIAMETER_M, minimum=0.0, strict=True),
        tries=int(tries),
    )
    reader.done()
    if family in ("slalom", "rooms", "streets") and generator.gap_m[0] < generator.clearance_m:
        raise reader.error(
            "gap_m", f"must start at clearance_m {generator.clearance_m:g} or wider, "
            f"got {generator.gap_m[0]:g}"
        )  # fmt: skip
    return generator


def _error(reader, key: str, message: str):
    from quaddqn.errors import where

    return where(reader.source, key, message)


# ------------------------------------------------------------------ drawing


@dataclass
class Layout:
    """What one draw adds to a zone: boxes ``(nb, 7)``, cylinders ``(nc, 5)``, movers ``(nm, 8)``
    (indices counted from the zone's own obstacles, which come first)."""

    boxes: np.ndarray
    cylinders: np.ndarray
    movers: np.ndarray


def draw(
    generator: Generator,
    bounds: np.ndarray,
    start: np.ndarray,
    goal: np.ndarray | None,
    rng: np.random.Generator,
) -> Layout:
    """One layout of ``generator`` in ``bounds`` (2, 3) for a route from ``start`` to ``goal``
    (``None``: avoid-only; walls then run across the zone's longer side)."""
    g = generator
    lo, hi = bounds[0], bounds[1]
    z0 = lo[2]
    keep = [start[:2]] + ([goal[:2]] if goal is not None else [])
    boxes: list[list[float]] = []
    cylinders: list[list[float]] = []
    along, across = _axes(bounds, start, goal)

    def clear(x: float, y: float, reach: float) -> bool:
        return all(math.hypot(x - p[0], y - p[1]) >= g.keep_clear_m + reach for p in keep)

    def box(x, y, length_along, width_across, yaw_extra=0.0):
        # a box whose sides run along ``along`` (length) and ``across`` (width)
        yaw = math.atan2(along[1], along[0]) + yaw_extra
        boxes.append(
            [x, y, z0 + g.height_m / 2, length_along / 2, width_across / 2, g.height_m / 2, yaw]
        )

    if g.family in ("pillars", "mix"):
        n = _count(g, bounds, rng)
        for _ in range(n):
            kind = (
                "pillar" if g.family == "pillars" else ("pillar", "block", "wall")[rng.integers(3)]
            )
            for _ in range(_PLACEMENT_TRIES):
                if kind == "pillar":
                    r = rng.uniform(*g.radius_m)
                    x, y = _inside(rng, lo, hi, r)
                    if clear(x, y, r):
                        cylinders.append([x, y, r, z0, z0 + g.height_m])
                        break
                else:
                    side = rng.uniform(*g.size_m)
                    width = side if kind == "block" else rng.uniform(*g.thickness_m)
                    length = side if kind == "block" else 2 * side
                    yaw = rng.uniform(-math.pi, math.pi)
                    reach = math.hypot(length, width) / 2
                    x, y = _inside(rng, lo, hi, reach)
                    if clear(x, y, reach):
                        box(x, y, length, width, yaw)
                        break
    elif g.family in ("slalom", "rooms"):
        n = int(rng.integers(g.count[0], g.count[1] + 1))
        s0, s1 = _route_span(bounds, start, goal, along, max(g.keep_clear_m, g.spacing_m))
        c_lo, c_hi = _extent(bounds, across)
        flip = rng.integers(2)
        spaced = _spaced_places(rng, n, s0, s1, g.spacing_m) if g.spacing_m > 0 else None
        for k in range(n if spaced is None else len(spaced)):
            if spaced is None:  # evenly, each wall jittered by a quarter of the pitch
                s = s0 + (s1 - s0) * (k + 0.5 + rng.uniform(-0.25, 0.25)) / n
            else:
                s = spaced[k]
            thick = rng.uniform(*g.thickness_m)
            gap = rng.uniform(*g.gap_m)
            if g.family == "slalom":
                pieces = [(c_lo, c_hi - gap)] if (k + flip) % 2 == 0 else [(c_lo + gap, c_hi)]
            else:
                door = rng.uniform(c_lo, c_hi - gap)
                pieces = [(c_lo, door), (door + gap, c_hi)]
            for a, b in pieces:
                if b - a <= 0.05:
                    continue
                mid = (a + b) / 2
                x, y = (s * along + mid * across).tolist()
                box(x, y, thick, b - a)
    elif g.family == "streets":
        # A regular grid of cells (the largest block plus the narrowest street); each block
        # draws its own sides and its place inside its cell, so the streets wind.
        size_x, size_y = hi[0] - lo[0], hi[1] - lo[1]
        street = g.gap_m[0]
        pitch = g.size_m[1] + street
        ox, oy = lo[0] + rng.uniform(0, pitch), lo[1] + rng.uniform(0, pitch)
        for i in range(int(math.ceil(size_x / pitch)) + 1):
            for j in range(int(math.ceil(size_y / pitch)) + 1):
                bx, by = rng.uniform(*g.size_m), rng.uniform(*g.size_m)
                room = pitch - rng.uniform(*g.gap_m)  # this block's street on its low sides
                bx, by = min(bx, room), min(by, room)
                x0 = ox + i * pitch - pitch + (pitch - bx) * rng.uniform()
                y0 = oy + j * pitch - pitch + (pitch - by) * rng.uniform()
                x0 = max(x0, ox + i * pitch - pitch + (pitch - room))
                y0 = max(y0, oy + j * pitch - pitch + (pitch - room))
                x1, y1 = min(x0 + bx, hi[0]), min(y0 + by, hi[1])
                x0, y0 = max(x0, lo[0]), max(y0, lo[1])
                if x1 - x0 < 0.2 or y1 - y0 < 0.2 or rng.uniform() >= g.fill:
                    continue
                x, y = (x0 + x1) / 2, (y0 + y1) / 2
                if not _rect_clear(keep, x0, y0, x1, y1, g.keep_clear_m):
                    continue
                boxes.append(
                    [x, y, z0 + g.height_m / 2, (x1 - x0) / 2, (y1 - y0) / 2, g.height_m / 2, 0.0]
                )
    movers = []
    if g.moving > 0:
        for kind, rows in ((KIND_BOX, boxes), (KIND_CYLINDER, cylinders)):
            for index in range(len(rows)):
                if rng.uniform() < g.moving:
                    angle = rng.uniform(-math.pi, math.pi)
                    movers.append(
                        [
                            kind,
                            index,
                            math.cos(angle),
                            math.sin(angle),
                            0.0,
                            rng.uniform(*g.amplitude_m),
                            rng.uniform(*g.period_s),
                            rng.uniform(0.0, 2 * math.pi),
                        ]
                    )
    return Layout(
        np.array(boxes, dtype=np.float64).reshape(-1, 7),
        np.array(cylinders, dtype=np.float64).reshape(-1, 5),
        np.array(movers, dtype=np.float64).reshape(-1, 8),
    )


def feasible(
    generator: Generator, scene: Scene, route: list[np.ndarray], bounds: np.ndarray | None = None
) -> bool:
    """Whether free cells at least ``clearance_m`` wide join the points of ``route`` in order
    (movers over their whole sweep)."""
    grid = occupancy(
        scene, float(route[0][2]), FEASIBILITY_RESOLUTION_M, generator.clearance_m / 2, bounds
    )
    return reachable(grid, route)


def _inside(rng: np.random.Generator, lo: np.ndarray, hi: np.ndarray, reach: float):
    """A centre (x, y) that keeps an obstacle of ``reach`` inside the zone's walls."""
    x = rng.uniform(lo[0] + reach, max(hi[0] - reach, lo[0] + reach))
    y = rng.uniform(lo[1] + reach, max(hi[1] - reach, lo[1] + reach))
    return x, y


def _count(g: Generator, bounds: np.ndarray, rng: np.random.Generator) -> int:
    if g.count[1] > 0:
        return int(rng.integers(g.count[0], g.count[1] + 1))
    area = float(np.prod(bounds[1, :2] - bounds[0, :2]))
    return int(round(rng.uniform(*g.density) * area / 100.0))


def _axes(bounds: np.ndarray, start: np.ndarray, goal: np.ndarray | None):
    """Unit vectors (2,) along and across the route (the zone's longer side if avoid-only)."""
    if goal is not None and np.linalg.norm(goal[:2] - start[:2]) > 1e-6:
        along = (goal[:2] - start[:2]) / np.linalg.norm(goal[:2] - start[:2])
    else:
        size = bounds[1, :2] - bounds[0, :2]
        along = np.array([1.0, 0.0]) if size[0] >= size[1] else np.array([0.0, 1.0])
    # walls run across the zone: snap the route's direction to the nearer zone axis
    along = np.array([np.sign(along[0]) or 1.0, 0.0]) if abs(along[0]) >= abs(along[1]) else (
        np.array([0.0, np.sign(along[1]) or 1.0])
    )  # fmt: skip
    across = np.array([-along[1], along[0]])
    return along, across


def _extent(bounds: np.ndarray, axis: np.ndarray) -> tuple[float, float]:
    """The zone's extent along the unit zone axis ``axis`` (2,)."""
    corners = np.array([[x, y] for x in bounds[:, 0] for y in bounds[:, 1]])
    proj = corners @ axis
    return float(proj.min()), float(proj.max())


def _spaced_places(rng: np.random.Generator, n: int, s0: float, s1: float, spacing: float):
    """Where up to ``n`` walls stand along the route's span ``[s0, s1]``, consecutive ones at
    least ``spacing`` apart: uniformly among such placements, as many walls as fit."""
    n = min(n, int((s1 - s0) // spacing) + 1) if s1 > s0 else 1
    slack = max(s1 - s0 - (n - 1) * spacing, 0.0)
    return (np.sort(rng.uniform(0.0, slack, n)) + s0 + spacing * np.arange(n)).tolist()


def _route_span(bounds, start, goal, along, keep: float) -> tuple[float, float]:
    """Where walls go along ``along``: between start and goal, ``keep`` clear of each."""
    lo_ext, hi_ext = _extent(bounds, along)
    a = float(start[:2] @ along)
    b = float(goal[:2] @ along) if goal is not None else hi_ext
    a, b = min(a, b), max(a, b)
    if goal is None:
        a, b = lo_ext, hi_ext
    return a + keep, max(b - keep, a + keep)


def _rect_clear(points, x0, y0, x1, y1, keep: float) -> bool:
    for p in points:
        dx = max(x0 - p[0], 0.0, p[0] - x1)
        dy = max(y0 - p[1], 0.0, p[1] - y1)
        if math.hypot(dx, dy) < keep:
            return False
    return True
