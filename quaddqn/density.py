"""How crowded a zone is: the figures ``quaddqn arena stats`` prints.

For each of ``layouts`` layouts (the episodes reset with seeds ``seed``, ``seed + 1``, ...;
a fixed zone's randomisation included), a zone's *density* is told three ways:

- ``obstacles``: boxes and cylinders in the zone, and ``per_100m2``: that count per 100 m² of
  the zone's ground (its bounds' x-y area);
- ``blocked``: the share of the ground that obstacles cover at the flight altitude (the start's
  height), movers where their sway is centred (on a 5 cm occupancy grid, no inflation);
- ``fastest_mps``: the highest speed of a mover, ``2 pi amplitude / period`` at the middle
  of its sweep.

Wobbles zone D, for scale: 15 obstacles on 1,056 m² (1.42 per 100 m²), 1.9% of it blocked, one
mover at 1.26 m/s.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from quaddqn import arena as arenas
from quaddqn import geodesic
from quaddqn.sim.scene import Scene

#: Cell size (m) of the grid the blocked share is counted on.
RESOLUTION_M = 0.05


@dataclass(frozen=True)
class Density:
    """One zone's density over its layouts: arrays of one value a layout."""

    zone: str
    ground_m2: float
    obstacles: np.ndarray
    moving: np.ndarray
    blocked: np.ndarray
    fastest_mps: np.ndarray

    @property
    def per_100m2(self) -> np.ndarray:
        return self.obstacles * 100.0 / self.ground_m2


def blocked_share(scene: Scene, bounds: np.ndarray, altitude_m: float) -> float:
    """The share of ``bounds``' ground that ``scene``'s obstacles cover at ``altitude_m``, with
    every mover at the centre of its sway."""
    still = Scene(scene.bounds, scene.boxes, scene.cylinders, np.zeros((0, 8)))
    grid = geodesic.occupancy(still, altitude_m, RESOLUTION_M, 0.0, bounds=bounds)
    return float(grid.blocked.mean())


def fastest_mover(scene: Scene) -> float:
    """The highest speed (m/s) any mover of ``scene`` reaches (0 without movers)."""
    speeds = [
        2.0 * math.pi * amp * math.hypot(ax, ay, az) / period
        for _kind, _index, ax, ay, az, amp, period, _phase in scene.movers
    ]
    return max(speeds, default=0.0)


def zone_density(zone: arenas.Zone, layouts: int = 50, seed: int = 0) -> Density:
    """``zone``'s :class:`Density` over the layouts of the episodes reset with seeds ``seed``
    to ``seed + layouts - 1``."""
    bounds = zone.scene.bounds
    ground = float((bounds[1, 0] - bounds[0, 0]) * (bounds[1, 1] - bounds[0, 1]))
    rows = []
    for k in range(layouts):
        episode = arenas.sample_episode(zone, arenas.layout_seed_rng(seed + k))
        scene = episode.scene
        rows.append(
            (
                len(scene.boxes) + len(scene.cylinders),
                len(scene.movers),
                blocked_share(scene, bounds, float(episode.start[2])),
                fastest_mover(scene),
            )
        )
    columns = np.array(rows, dtype=np.float64).reshape(-1, 4).T
    return Density(zone.name, ground, *columns)


#: The header of :func:`table_row`'s rows (Markdown).
TABLE_HEADER = (
    "| zone | ground m² | obstacles | per 100 m² | blocked % | moving | fastest m/s |\n"
    "|---|---|---|---|---|---|---|"
)


def table_row(d: Density) -> str:
    """``d`` as a Markdown row: each figure's mean over the layouts, and its least-most."""
    cells = [
        _spread(d.obstacles, 1),
        _spread(d.per_100m2, 2),
        _spread(100.0 * d.blocked, 2),
        _spread(d.moving, 1),
        _spread(d.fastest_mps, 2),
    ]
    return f"| {d.zone} | {d.ground_m2:.0f} | " + " | ".join(cells) + " |"


def _spread(values: np.ndarray, digits: int) -> str:
    lo, mean, hi = float(values.min()), float(values.mean()), float(values.max())
    if hi - lo < 0.5 * 10.0**-digits:
        return f"{mean:.{digits}f}"
    return f"{mean:.{digits}f} ({lo:.{digits}f}-{hi:.{digits}f})"
