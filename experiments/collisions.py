"""What the drone hit: the collisions of recorded episodes, by the obstacle nearest the drone when
its episode ended.

Record an evaluation, then read it::

    quaddqn eval RUN --arena wobbles --zone fields:mix --episodes 200 --record runs/rec/mix
    python experiments/collisions.py runs/rec/mix

For every episode that ended in a collision, the obstacle nearest the drone's last position (the
movers where they were at that moment, :meth:`quaddqn.sim.scene.Scene.at_time`) is a *mover*,
a standing *box* or *cylinder*, or the zone's *wall*; its bearing is the angle between the
drone's heading and the direction to the obstacle's centre: under 45 deg it stood in the
camera's view (90 deg wide), 45-90 deg beside the drone, 90 deg or more behind it (a mover
that swept into the drone from the side). Prints one line a kind, and the share of the layouts'
obstacles that move; where the goals lie in more than one direction from the start (Blocks
goals), the episodes and collisions by the goal's compass sector (45 deg each, 0 = +x, 90 = +y).
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np

from quaddqn.recording import Recording
from quaddqn.sim.scene import KIND_BOX, KIND_CYLINDER, box_distance, cylinder_distance


def classify(recording: Recording) -> tuple[str, float]:
    """The kind of obstacle a collision ended on, and its bearing (deg) off the heading."""
    scene = recording.scene.at_time((len(recording.positions) - 1) * recording.control_period_s)
    p = np.asarray(recording.positions[-1], dtype=np.float64)
    near = [(box_distance(b, p), KIND_BOX, i) for i, b in enumerate(scene.boxes)]
    near += [(cylinder_distance(c, p), KIND_CYLINDER, i) for i, c in enumerate(scene.cylinders)]
    lo, hi = scene.bounds
    wall = float(min((p - lo)[:2].min(), (hi - p)[:2].min()))
    if not near or wall < min(near)[0]:
        return "wall", float("nan")
    _, kind, index = min(near)
    centre = (scene.boxes if kind == KIND_BOX else scene.cylinders)[index, :2]
    moving = any(int(m[0]) == kind and int(m[1]) == index for m in scene.movers)
    bearing = math.degrees(math.atan2(centre[1] - p[1], centre[0] - p[0]) - recording.yaws[-1])
    bearing = abs((bearing + 180.0) % 360.0 - 180.0)
    return ("mover" if moving else "box" if kind == KIND_BOX else "cylinder"), bearing


def goal_sector(recording: Recording) -> int | None:
    """The goal's direction from the start, to the nearest 45 deg (0 = +x, 90 = +y); None for
    an episode without a goal (avoid only)."""
    if recording.goal is None or np.size(recording.goal) < 2:
        return None
    d = np.asarray(recording.goal, dtype=np.float64)[:2] - np.asarray(recording.positions[0])[:2]
    return int(round(math.degrees(math.atan2(d[1], d[0])) / 45.0)) % 8 * 45


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("records", type=Path, help="a folder of `quaddqn eval --record`")
    args = parser.parse_args()
    paths = sorted(args.records.glob("*.npz"))
    if not paths:
        raise SystemExit(f"{args.records}: no recordings (*.npz)")
    kinds: dict[str, list[float]] = {}
    by_sector: dict[int, list[str]] = {}  # the goal's sector: each episode's collision kind or ''
    obstacles = movers = 0
    for path in paths:
        recording = Recording.load(path)
        obstacles += len(recording.scene.boxes) + len(recording.scene.cylinders)
        movers += len(recording.scene.movers)
        kind = ""
        if recording.end_reason == "collision":
            kind, bearing = classify(recording)
            kinds.setdefault(kind, []).append(bearing)
        sector = goal_sector(recording)
        if sector is not None:
            by_sector.setdefault(sector, []).append(kind)
    hits = sum(len(v) for v in kinds.values())
    print(
        f"{args.records}: {len(paths)} episodes, {hits} collisions; "
        f"{100 * movers / max(obstacles, 1):.1f}% of the obstacles move"
    )
    for kind, bearings in sorted(kinds.items(), key=lambda item: -len(item[1])):
        b = np.array(bearings)
        print(
            f"  {kind:8s} {len(b):4d} ({100 * len(b) / hits:4.1f}%): bearing < 45 deg"
            f" {(b < 45).sum()}, 45-90 {((b >= 45) & (b < 90)).sum()}, >= 90 {(b >= 90).sum()}"
        )
    if len(by_sector) > 1:
        print("  by the goal's direction from the start:")
        for sector, ends in sorted(by_sector.items()):
            hit = [k for k in ends if k]
            what = "".join(f", {k} {hit.count(k)}" for k in sorted(set(hit)))
            print(f"    {sector:3d} deg: {len(ends):4d} episodes, {len(hit):3d} collisions{what}")


if __name__ == "__main__":
    main()
