"""Arena files: the TOML schema, loading with validation, built-in lookup, per-episode layouts.

An arena file (format documented in ``arenas/README.md``) holds outer bounds, obstacles shared by
every zone, and zones: isolated training grounds, each with its own obstacles, start, goal(s),
checkpoints and randomisation ranges. Loading checks every key and raises
:class:`~quaddqn.errors.QuaddqnError` naming the file and the key path, e.g.
``wobbles.toml: zones.D.cylinders[3].radius: must be > 0, got -1``.

:func:`sample_episode` turns a zone into one concrete :class:`Episode` (a
:class:`~quaddqn.sim.scene.Scene` plus start, goal and checkpoints), drawing every random number
from the caller's ``numpy.random.Generator``.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, replace
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from quaddqn import generate
from quaddqn.errors import QuaddqnError, where
from quaddqn.sim.scene import KIND_BOX, KIND_CYLINDER, Scene, distance_to_obstacles

#: Clearance (m) that a start, goal or checkpoint keeps from every obstacle: the default
#: drone's collision radius, so that no episode starts in contact.
POINT_CLEARANCE_M = 0.25
#: Cap on obstacles in one zone: beyond it a file is almost surely a mistake.
MAX_OBSTACLES = 5000
#: Tries to draw a randomised layout whose start and goal keep their clearance.
MAX_LAYOUT_TRIES = 100


@dataclass(frozen=True)
class Randomize:
    """Per-episode randomisation ranges of a zone; each draw is uniform in ``[-r, r]``.
    ``mirror``: half the episodes fly the layout mirrored across the zone's long centre line;
    ``reverse``: half fly the route backwards (goal to start, checkpoints in reverse order);
    ``midroute``: half start at one of the route's checkpoints (drawn uniformly), heading for
    the next waypoint, so that the later stretches of a long route are met as often as its first.
    """

    obstacle_xy_m: float = 0.0
    start_xy_m: tuple[float, float] = (0.0, 0.0)
    start_yaw_deg: float = 0.0
    goal_xy_m: tuple[float, float] = (0.0, 0.0)
    mirror: bool = False
    reverse: bool = False
    midroute: bool = False


@dataclass(frozen=True)
class Zone:
    """One training ground of an arena, as loaded (nominal positions, before randomisation).

    ``goals`` is ``(k, 3)``; empty for an avoid-only zone (no goal: the paper's primitive
    training). ``checkpoints`` is ``(c, 4)``: position (m) and radius (m), in route order.
    ``movable_boxes``/``movable_cylinders`` mark which obstacles ``obstacle_xy_m`` may shift.
    ``generate`` (a :class:`~quaddqn.generate.Generator`) draws more obstacles every episode.
    """

    name: str
    description: str
    scene: Scene
    movable_boxes: np.ndarray
    movable_cylinders: np.ndarray
    start: np.ndarray
    start_yaw_rad: float
    goals: np.ndarray
    goal_radius_m: float
    checkpoints: np.ndarray
    randomize: Randomize
    generate: generate.Generator | None = None
    source: str = ""

    @property
    def has_goal(self) -> bool:
        """Whether the zone has a goal (otherwise it is avoid-only)."""
        return len(self.goals) > 0

    def capacity(self) -> tuple[int, int]:
        """The most boxes and cylinders one of this zone's layouts can hold."""
        boxes, cylinders = len(self.scene.boxes), len(self.scene.cylinders)
        if self.generate is not None:
            more_boxes, more_cylinders = self.generate.capacity(self.scene.bounds)
            boxes, cylinders = boxes + more_boxes, cylinders + more_cylinders
        return boxes, cylinders


@dataclass(frozen=True)
class Arena:
    """A loaded arena file: zones by name, and where it came from."""

    name: str
    source: str
    description: str
    bounds: np.ndarray
    zones: dict[str, Zone]
    default_zone: str

    def zone(self, name: str | None = None) -> Zone:
        """The zone called ``name`` (the default zone for ``None``); unknown names are an error."""
        key = self.default_zone if name is None else name
        if key not in self.zones:
            have = ", ".join(self.zones)
            raise where(self.source, "zones", f"unknown zone {key!r} (this arena has: {have})")
        return self.zones[key]

    def zone_names(self, spec: str | None) -> list[str]:
        """Zones named by a CLI spec: ``None`` (default), ``"D"``, ``"A,B"`` or ``"all"``."""
        if spec is None:
            return [self.default_zone]
        if spec.strip().lower() == "all":
            return list(self.zones)
        names = [part.strip() for part in spec.split(",") if part.strip()]
        if not names:
            raise where(self.source, "zones", f"empty zone list {spec!r}")
        for name in names:
            self.zone(name)
        return names


def resolve_zones(arena: Arena | str | Path, spec: str | None) -> list[tuple[str, Zone]]:
    """The ``(label, zone)`` pairs a zone spec names, across arenas: each comma-separated item
    is a zone of ``arena`` (loaded, or a name or path to load; ``D``; ``all``: every zone), or
    of another arena as ``ARENA:ZONE`` or ``ARENA:all`` (a built-in name or a path), labelled
    ``ARENA:ZONE``. An item given twice is drawn twice as often (``A,B,B``)."""
    base = arena if isinstance(arena, Arena) else load(arena)
    if spec is None:
        return [(base.default_zone, base.zone(base.default_zone))]
    pairs: list[tuple[str, Zone]] = []
    loaded = {} if isinstance(arena, Arena) else {str(arena): base}
    for item in (part.strip() for part in spec.split(",")):
        if not item:
            continue
        if ":" not in item:
            pairs += [(name, base.zone(name)) for name in base.zone_names(item)]
            continue
        other_name, zone_spec = item.rsplit(":", 1)
        other = loaded.get(other_name) or load(other_name)
        loaded[other_name] = other
        own = other is base or other.source == base.source
        for name in other.zone_names(zone_spec or None):
            pairs.append((name if own else f"{other.name}:{name}", other.zone(name)))
    if not pairs:
        raise where(base.source, "zones", f"empty zone list {spec!r}")
    return pairs


@dataclass
class Episode:
    """One concrete layout: the scene, start pose, goal (``None`` if avoid-only), checkpoints."""

    zone: str
    scene: Scene
    start: np.ndarray
    start_yaw_rad: float
    goal: np.ndarray | None
    goal_radius_m: float
    checkpoints: np.ndarray


# --------------------------------------------------------------------------- lookup


def builtin_dir() -> Path:
    """The folder of the built-in arena files inside the installed package."""
    return Path(str(resources.files("quaddqn") / "arenas"))


def builtin_names() -> list[str]:
    """Names of the built-in arenas (file stems)."""
    return sorted(p.stem for p in builtin_dir().glob("*.toml"))


def resolve(name_or_path: str | Path) -> Path:
    """A built-in arena's file by name, or a user's file by path."""
    text = str(name_or_path)
    candidate = builtin_dir() / f"{text}.toml"
    if "/" not in text and not text.endswith(".toml") and candidate.is_file():
        return candidate
    path = Path(text)
    if path.is_file():
        return path
    have = ", ".join(builtin_names())
    raise QuaddqnError(f"{text}: no such arena file or built-in arena (built-in: {have})")


def load(name_or_path: str | Path) -> Arena:
    """Load and validate an arena by built-in name or path."""
    path = resolve(name_or_path)
    source = path.name
    try:
        raw = tomllib.loads(path.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as exc:
        raise QuaddqnError(f"{source}: not valid TOML: {exc}") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise QuaddqnError(f"{source}: cannot read: {exc}") from None
    except RecursionError:  # tomllib recurses once per level of nested arrays or tables
        raise QuaddqnError(f"{source}: not valid TOML: nested too deeply") from None
    except ValueError as exc:  # e.g. an integer of more than 4300 digits
        raise QuaddqnError(f"{source}: not valid TOML: {exc}") from None
    return parse(raw, source=source, default_name=path.stem)


# --------------------------------------------------------------------------- validation


class _Reader:
    """Typed access to one TOML table, naming the key path in every error."""

    def __init__(self, table: Any, source: str, path: str) -> None:
        self.source, self.path = source, path
        if not isinstance(table, dict):
            raise self.error("", f"must be a table, got {_kind(table)}")
        self.table = table
        self.used: set[str] = set()

    def key(self, name: str) -> str:
        return f"{self.path}.{name}" if self.path else name

    def error(self, name: str, message: str) -> QuaddqnError:
        return where(self.source, self.key(name) if name else self.path, message)

    def has(self, name: str) -> bool:
        return name in self.table

    def raw(self, name: str, default: Any = ...) -> Any:
        self.used.add(name)
        if name not in self.table:
            if default is ...:
                raise self.error(name, "is required")
            return default
        return self.table[name]

    def number(
        self, name: str, default: Any = ..., minimum: float | None = None, strict: bool = False
    ) -> float:
        value = self.raw(name, default)
        return _number(value, self.source, self.key(name), minimum, strict)

    def vector(self, name: str, length: int, default: Any = ...) -> np.ndarray:
        value = self.raw(name, default)
        return _vector(value, length, self.source, self.key(name))

    def text(self, name: str, default: Any = ...) -> str:
        value = self.raw(name, default)
        if not isinstance(value, str):
            raise self.error(name, f"must be a string, got {_kind(value)}")
        return value

    def boolean(self, name: str, default: Any = ...) -> bool:
        value = self.raw(name, default)
        if not isinstance(value, bool):
            raise self.error(name, f"must be true or false, got {_kind(value)}")
        return value

    def tables(self, name: str) -> list[_Reader]:
        value = self.raw(name, [])
        if not isinstance(value, list):
            raise self.error(name, f"must be an array of tables, got {_kind(value)}")
        if len(value) > MAX_OBSTACLES:
            raise self.error(name, f"has {len(value)} entries; at most {MAX_OBSTACLES}")
        return [
            _Reader(item, self.source, f"{self.key(name)}[{i}]") for i, item in enumerate(value)
        ]

    def sub(self, name: str) -> _Reader | None:
        if name not in self.table:
            self.used.add(name)
            return None
        return _Reader(self.raw(name), self.source, self.key(name))

    def done(self) -> None:
        unknown = sorted(set(self.table) - self.used)
        if unknown:
            raise self.error(unknown[0], "unknown key")


def _kind(value: Any) -> str:
    names = {
        bool: "a boolean",
        int: "an integer",
        float: "a number",
        str: "a string",
        list: "an array",
        dict: "a table",
    }
    return names.get(type(value), type(value).__name__)


def _number(
    value: Any, source: str, key: str, minimum: float | None = None, strict: bool = False
) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise where(source, key, f"must be a number, got {_kind(value)}")
    try:
        number = float(value)
    except OverflowError:
        raise where(source, key, "must be finite, got an integer beyond float range") from None
    if not math.isfinite(number):
        raise where(source, key, f"must be finite, got {value}")
    if minimum is not None:
        if strict and not number > minimum:
            raise where(source, key, f"must be > {minimum:g}, got {number:g}")
        if not strict and number < minimum:
            raise where(source, key, f"must be >= {minimum:g}, got {number:g}")
    return number


def _vector(value: Any, length: int, source: str, key: str) -> np.ndarray:
    if not isinstance(value, list) or len(value) != length:
        got = f"{len(value)} items" if isinstance(value, list) else _kind(value)
        raise where(source, key, f"must be an array of {length} numbers, got {got}")
    return np.array([_number(v, source, f"{key}[{i}]") for i, v in enumerate(value)])


def _bounds(reader: _Reader) -> np.ndarray:
    lo, hi = reader.vector("min", 3), reader.vector("max", 3)
    reader.done()
    for axis, name in enumerate("xyz"):
        if not hi[axis] > lo[axis]:
            raise reader.error("max", f"{name} must be > min {name} {lo[axis]:g}, got {hi[axis]:g}")
    return np.stack([lo, hi])


def _motion(reader: _Reader | None) -> tuple[np.ndarray, float, float, float] | None:
    if reader is None:
        return None
    axis = reader.vector("axis", 3)
    norm = float(np.linalg.norm(axis))
    if not norm > 0:
        raise reader.error("axis", "must not be the zero vector")
    amplitude = reader.number("amplitude", minimum=0.0)
    period = reader.number("period", minimum=0.0, strict=True)
    phase = math.radians(reader.number("phase_deg", 0.0))
    reader.done()
    return axis / norm, amplitude, period, phase


def _box(reader: _Reader) -> tuple[list[float], bool, Any]:
    center = reader.vector("center", 3)
    size = reader.vector("size", 3)
    for i, name in enumerate("xyz"):
        if not size[i] > 0:
            raise where(
                reader.source,
                f"{reader.key('size')}[{i}]",
                f"{name} size must be > 0, got {size[i]:g}",
            )
    yaw = math.radians(reader.number("yaw_deg", 0.0))
    movable = not reader.boolean("fixed", False)
    motion = _motion(reader.sub("motion"))
    reader.done()
    return [*center, *(size / 2.0), yaw], movable, motion


def _cylinder(reader: _Reader) -> tuple[list[float], bool, Any]:
    center = reader.vector("center", 2)
    radius = reader.number("radius", minimum=0.0, strict=True)
    bottom = reader.number("bottom", 0.0)
    top = reader.number("top")
    if not top > bottom:
        raise reader.error("top", f"must be > bottom {bottom:g}, got {top:g}")
    movable = not reader.boolean("fixed", False)
    motion = _motion(reader.sub("motion"))
    reader.done()
    return [center[0], center[1], radius, bottom, top], movable, motion


def _obstacles(reader: _Reader) -> tuple[list, list, list, list, list]:
    """Boxes, cylinders, their movable flags, and movers (kind, index, motion) of a table."""
    boxes, box_movable, cylinders, cyl_movable, movers = [], [], [], [], []
    for item in reader.tables("boxes"):
        row, movable, motion = _box(item)
        if motion is not None:
            movers.append((KIND_BOX, len(boxes), motion))
        boxes.append(row)
        box_movable.append(movable)
    for item in reader.tables("cylinders"):
        row, movable, motion = _cylinder(item)
        if motion is not None:
            movers.append((KIND_CYLINDER, len(cylinders), motion))
        cylinders.append(row)
        cyl_movable.append(movable)
    return boxes, box_movable, cylinders, cyl_movable, movers


def _randomize(reader: _Reader | None) -> Randomize:
    if reader is None:
        return Randomize()

    def pair(name: str) -> tuple[float, float]:
        values = reader.vector(name, 2, [0.0, 0.0])
        for i, v in enumerate(values):
            if v < 0:
                raise where(reader.source, f"{reader.key(name)}[{i}]", f"must be >= 0, got {v:g}")
        return float(values[0]), float(values[1])

    result = Randomize(
        obstacle_xy_m=reader.number("obstacle_xy_m", 0.0, minimum=0.0),
        start_xy_m=pair("start_xy_m"),
        start_yaw_deg=reader.number("start_yaw_deg", 0.0, minimum=0.0),
        goal_xy_m=pair("goal_xy_m"),
        mirror=reader.boolean("mirror", False),
        reverse=reader.boolean("reverse", False),
        midroute=reader.boolean("midroute", False),
    )
    reader.done()
    return result


def _check_point(reader: _Reader, key: str, point: np.ndarray, scene: Scene) -> None:
    lo, hi = scene.bounds
    if np.any(point <= lo) or np.any(point >= hi):
        raise reader.error(key, f"{_fmt(point)} is outside the bounds {_fmt(lo)}..{_fmt(hi)}")
    inside_margin = np.any(point - lo < POINT_CLEARANCE_M) or np.any(hi - point < POINT_CLEARANCE_M)
    if inside_margin:
        raise reader.error(key, f"{_fmt(point)} is within {POINT_CLEARANCE_M} m of the bounds")
    clearance = distance_to_obstacles(scene, point)
    if clearance < POINT_CLEARANCE_M:
        raise reader.error(
            key, f"{_fmt(point)} is inside or within {POINT_CLEARANCE_M} m of an obstacle"
        )


def _fmt(point: np.ndarray) -> str:
    return "(" + ", ".join(f"{v:g}" for v in point) + ")"


def _zone(reader: _Reader, name: str, arena_bounds: np.ndarray, shared: tuple) -> Zone:
    description = reader.text("description", "")
    sub = reader.sub("bounds")
    bounds = arena_bounds if sub is None else _bounds(sub)
    if np.any(bounds[0] < arena_bounds[0]) or np.any(bounds[1] > arena_bounds[1]):
        raise reader.error(
            "bounds",
            f"{_fmt(bounds[0])}..{_fmt(bounds[1])} reach outside the "
            f"arena's bounds {_fmt(arena_bounds[0])}..{_fmt(arena_bounds[1])}",
        )
    boxes, box_movable, cylinders, cyl_movable, movers = _obstacles(reader)
    s_boxes, s_box_movable, s_cylinders, s_cyl_movable, s_movers = shared
    # Shared obstacles come first; offset the zone's own movers' indices past them.
    movers = list(s_movers) + [
        (kind, index + (len(s_boxes) if kind == KIND_BOX else len(s_cylinders)), motion)
        for kind, index, motion in movers
    ]
    boxes, cylinders = s_boxes + boxes, s_cylinders + cylinders
    mover_rows = [
        [kind, index, *axis, amp, period, phase]
        for kind, index, (axis, amp, period, phase) in movers
    ]
    scene = Scene(
        bounds,
        np.array(boxes).reshape(-1, 7),
        np.array(cylinders).reshape(-1, 5),
        np.array(mover_rows).reshape(-1, 8),
    )

    start = reader.vector("start", 3)
    start_yaw = math.radians(reader.number("start_yaw_deg", 0.0))
    if reader.has("goal") and reader.has("goals"):
        raise reader.error("goals", "give either goal or goals, not both")
    if reader.has("goal"):
        goals = reader.vector("goal", 3)[None, :]
    else:
        items = reader.raw("goals", [])
        if not isinstance(items, list):
            raise reader.error("goals", f"must be an array of [x, y, z], got {_kind(items)}")
        goals = np.array(
            [
                _vector(g, 3, reader.source, f"{reader.key('goals')}[{i}]")
                for i, g in enumerate(items)
            ]
        ).reshape(-1, 3)
    goal_radius = reader.number("goal_radius_m", 1.5, minimum=0.0, strict=True)
    checkpoints = []
    for item in reader.tables("checkpoints"):
        position = item.vector("position", 3)
        radius = item.number("radius_m", minimum=0.0, strict=True)
        item.done()
        _check_point(item, "position", position, scene)
        checkpoints.append([*position, radius])
    randomize = _randomize(reader.sub("randomize"))
    if randomize.reverse and len(goals) != 1:
        raise reader.error("randomize", "reverse: needs a zone with exactly one goal")
    if randomize.midroute and not (checkpoints and len(goals) == 1):
        raise reader.error("randomize", "midroute: needs a zone with checkpoints and one goal")
    sub = reader.sub("generate")
    generator = None if sub is None else generate.parse(sub, bounds)
    reader.done()

    for i, box in enumerate(boxes):
        _check_inside(reader, f"boxes[{i}]", np.array(box[:3]), bounds)
    for i, cyl in enumerate(cylinders):
        _check_inside(
            reader,
            f"cylinders[{i}]",
            np.array([cyl[0], cyl[1], bounds[0, 2] + 0.0]),
            bounds,
            check_z=False,
        )
    _check_point(reader, "start", start, scene)
    for i, goal in enumerate(goals):
        _check_point(reader, "goal" if reader.has("goal") else f"goals[{i}]", goal, scene)
    return Zone(
        name=name,
        description=description,
        scene=scene,
        movable_boxes=np.array(s_box_movable + box_movable, dtype=bool),
        movable_cylinders=np.array(s_cyl_movable + cyl_movable, dtype=bool),
        start=start,
        start_yaw_rad=start_yaw,
        goals=goals,
        goal_radius_m=goal_radius,
        checkpoints=np.array(checkpoints).reshape(-1, 4),
        randomize=randomize,
        generate=generator,
        source=reader.source,
    )


def _check_inside(
    reader: _Reader, key: str, center: np.ndarray, bounds: np.ndarray, check_z: bool = True
) -> None:
    axes = 3 if check_z else 2
    if np.any(center[:axes] < bounds[0, :axes]) or np.any(center[:axes] > bounds[1, :axes]):
        raise reader.error(key, f"centre {_fmt(center[:axes])} is outside the zone's bounds")


def parse(raw: dict, source: str, default_name: str = "arena") -> Arena:
    """Validate a parsed TOML document and build the :class:`Arena`."""
    top = _Reader(raw, source, "")
    name = top.text("name", default_name)
    description = top.text("description", "")
    bounds_reader = top.sub("bounds")
    if bounds_reader is None:
        raise top.error("bounds", "is required")
    bounds = _bounds(bounds_reader)
    shared = _obstacles(top)
    zones_raw = top.raw("zones")
    if not isinstance(zones_raw, dict) or not zones_raw:
        raise top.error("zones", "must be a table with at least one zone")
    zones = {}
    for zone_name in zones_raw:
        if not zone_name.replace("_", "").replace("-", "").isalnum():
            raise top.error(f"zones.{zone_name}", "zone names use letters, digits, - and _")
        reader = _Reader(zones_raw[zone_name], source, f"zones.{zone_name}")
        zones[zone_name] = _zone(reader, zone_name, bounds, shared)
    for zone in zones.values():
        if zone.generate is not None:  # a generator that cannot draw fails now, not mid-run
            _generated_episode(zone, np.random.default_rng(0))
    default_zone = top.text("default_zone", next(iter(zones)))
    if default_zone not in zones:
        raise top.error("default_zone", f"names no zone: {default_zone!r}")
    top.done()
    return Arena(
        name=name,
        source=source,
        description=description,
        bounds=bounds,
        zones=zones,
        default_zone=default_zone,
    )


# --------------------------------------------------------------------------- layouts


def sample_episode(zone: Zone, rng: np.random.Generator) -> Episode:
    """Draw one layout of ``zone``: shifted obstacles, start pose and goal, within its ranges,
    and a generated zone's obstacles.

    Layouts whose start, goal or checkpoints lose their clearance are redrawn (at most
    :data:`MAX_LAYOUT_TRIES` times, then the nominal layout is used). A generated zone redraws
    until its route is feasible (:func:`quaddqn.generate.feasible`), at most its generator's
    ``tries`` times, and then fails naming the file and the zone's ``generate`` table. Last,
    ``randomize.mirror`` and ``randomize.reverse`` mirror and reverse half the episodes.
    """
    episode = (
        _generated_episode(zone, rng) if zone.generate is not None else _fixed_episode(zone, rng)
    )
    return _augmented(zone, episode, rng)


def _fixed_episode(zone: Zone, rng: np.random.Generator) -> Episode:
    for _ in range(MAX_LAYOUT_TRIES):
        scene = _shifted(zone, rng)
        start, yaw, goal = _start_and_goal(zone, rng)
        points = [start] + ([goal] if goal is not None else []) + list(zone.checkpoints[:, :3])
        if all(_clear(scene, p) for p in points):
            break
    else:
        scene, start, yaw = zone.scene, zone.start.copy(), zone.start_yaw_rad
        goal = zone.goals[0].copy() if zone.has_goal else None
    return _episode(zone, scene, start, yaw, goal)


def _episode(zone: Zone, scene: Scene, start, yaw: float, goal) -> Episode:
    return Episode(
        zone=zone.name,
        scene=scene,
        start=start,
        start_yaw_rad=yaw,
        goal=goal,
        goal_radius_m=zone.goal_radius_m,
        checkpoints=zone.checkpoints.copy(),
    )


def augmented(zone: Zone, mirror: bool, reverse: bool, midroute: bool = False) -> Zone:
    """``zone`` with ``randomize.mirror`` / ``reverse`` / ``midroute`` switched on where asked
    (a training augmentation: ``[env] augment_mirror`` / ``augment_reverse`` /
    ``augment_midroute``); reversing only where the zone has one goal (a zone of several
    goals, or none, flies its own way), starting mid-route only where it has checkpoints."""
    r = zone.randomize
    flip = r.mirror or mirror
    back = r.reverse or (reverse and len(zone.goals) == 1)
    middle = r.midroute or (midroute and len(zone.checkpoints) > 0)
    if (flip, back, middle) == (r.mirror, r.reverse, r.midroute):
        return zone
    return replace(zone, randomize=replace(r, mirror=flip, reverse=back, midroute=middle))


def _augmented(zone: Zone, episode: Episode, rng: np.random.Generator) -> Episode:
    """``episode`` mirrored, reversed and/or started mid-route, each with probability 1/2 where
    the zone's ``randomize`` asks (no draw where it does not, so other zones' episodes stay as
    they were)."""
    r = zone.randomize
    if r.mirror and rng.random() < 0.5:
        episode = mirrored(episode, zone.scene.bounds)
    if r.reverse and episode.goal is not None and rng.random() < 0.5:
        episode = reversed_route(episode)
    if r.midroute and episode.goal is not None and len(episode.checkpoints):
        if rng.random() < 0.5:
            episode = midroute_start(episode, int(rng.integers(len(episode.checkpoints))))
    return episode


def mirrored(episode: Episode, bounds: np.ndarray) -> Episode:
    """``episode`` reflected across the centre line of ``bounds`` (2, 3) along its longer
    horizontal side: obstacles, movers, start and yaw, goal and checkpoints."""
    size = bounds[1, :2] - bounds[0, :2]
    axis = 1 if size[0] >= size[1] else 0  # the coordinate that flips
    mid2 = bounds[0, axis] + bounds[1, axis]
    scene = episode.scene
    boxes, cylinders, movers = scene.boxes.copy(), scene.cylinders.copy(), scene.movers.copy()
    boxes[:, axis] = mid2 - boxes[:, axis]
    boxes[:, 6] = -boxes[:, 6] if axis == 1 else math.pi - boxes[:, 6]
    cylinders[:, axis] = mid2 - cylinders[:, axis]
    movers[:, 2 + axis] = -movers[:, 2 + axis]

    def flip(point: np.ndarray) -> np.ndarray:
        point = point.copy()
        point[..., axis] = mid2 - point[..., axis]
        return point

    yaw = -episode.start_yaw_rad if axis == 1 else math.pi - episode.start_yaw_rad
    return replace(
        episode,
        scene=Scene(scene.bounds, boxes, cylinders, movers),
        start=flip(episode.start),
        start_yaw_rad=yaw,
        goal=None if episode.goal is None else flip(episode.goal),
        checkpoints=np.column_stack([flip(episode.checkpoints[:, :3]), episode.checkpoints[:, 3]])
        if len(episode.checkpoints)
        else episode.checkpoints,
    )


def _bearing(origin: np.ndarray, waypoints: np.ndarray, last: np.ndarray) -> float:
    """The heading (rad) from ``origin`` to the first of ``waypoints`` (``last`` if none)."""
    ahead = waypoints[0] if len(waypoints) else last
    return math.atan2(ahead[1] - origin[1], ahead[0] - origin[0])


def midroute_start(episode: Episode, k: int) -> Episode:
    """``episode`` started at its checkpoint ``k`` (0-based) instead of its start: the route
    from there on, heading for the next waypoint with the start's offset from its own
    bearing. Where the checkpoint is not clear of the obstacles the episode is unchanged."""
    start = episode.checkpoints[k, :3].copy()
    if not _clear(episode.scene, start):
        return episode
    checkpoints = episode.checkpoints[k + 1 :].copy()
    offset = episode.start_yaw_rad - _bearing(episode.start, episode.checkpoints, episode.goal)
    yaw = _bearing(start, checkpoints, episode.goal) + offset
    return replace(episode, start=start, start_yaw_rad=yaw, checkpoints=checkpoints)


def reversed_route(episode: Episode) -> Episode:
    """``episode`` flown backwards: from the goal, through the checkpoints in reverse order, to
    the start, heading back the way the route came."""
    start, goal = episode.goal.copy(), episode.start.copy()
    checkpoints = episode.checkpoints[::-1].copy()
    # keep the start's offset from the route's direction: its yaw less that direction
    offset = episode.start_yaw_rad - _bearing(episode.start, episode.checkpoints, episode.goal)
    yaw = _bearing(start, checkpoints, goal) + offset
    return replace(episode, start=start, start_yaw_rad=yaw, goal=goal, checkpoints=checkpoints)


def _shifted(zone: Zone, rng: np.random.Generator) -> Scene:
    """The zone's own obstacles, the movable ones shifted within ``obstacle_xy_m``."""
    r = zone.randomize
    boxes = zone.scene.boxes.copy()
    cylinders = zone.scene.cylinders.copy()
    if r.obstacle_xy_m > 0:
        boxes[:, 0:2] += (
            _uniform(rng, r.obstacle_xy_m, (len(boxes), 2)) * zone.movable_boxes[:, None]
        )
        cylinders[:, 0:2] += (
            _uniform(rng, r.obstacle_xy_m, (len(cylinders), 2)) * zone.movable_cylinders[:, None]
        )
    return Scene(zone.scene.bounds, boxes, cylinders, zone.scene.movers)


def _start_and_goal(zone: Zone, rng: np.random.Generator):
    """A start position, start yaw (rad) and goal (``None`` if avoid-only) within the ranges."""
    r = zone.randomize
    start = zone.start.copy()
    start[:2] += _uniform(rng, np.array(r.start_xy_m), (2,))
    yaw = zone.start_yaw_rad + math.radians(float(_uniform(rng, r.start_yaw_deg, ())))
    goal = None
    if zone.has_goal:
        goal = zone.goals[rng.integers(len(zone.goals))].copy()
        goal[:2] += _uniform(rng, np.array(r.goal_xy_m), (2,))
    return start, yaw, goal


def _generated_episode(zone: Zone, rng: np.random.Generator) -> Episode:
    g = zone.generate
    for _ in range(g.tries):
        base = _shifted(zone, rng)
        start, yaw, goal = _start_and_goal(zone, rng)
        layout = generate.draw(g, zone.scene.bounds, start, goal, rng)
        nb, nc = len(base.boxes), len(base.cylinders)
        movers = layout.movers.copy()
        movers[:, 1] += np.where(movers[:, 0] == KIND_BOX, nb, nc)
        scene = Scene(
            zone.scene.bounds,
            np.vstack([base.boxes, layout.boxes]),
            np.vstack([base.cylinders, layout.cylinders]),
            np.vstack([base.movers, movers]),
        )
        route = [start, *zone.checkpoints[:, :3]] + ([goal] if goal is not None else [])
        clear = all(_clear(scene, p) for p in route)
        if clear and (len(route) < 2 or generate.feasible(g, scene, route)):
            return _episode(zone, scene, start, yaw, goal)
    raise where(
        zone.source,
        f"zones.{zone.name}.generate",
        f"no feasible layout in {g.tries} draws (a route {g.clearance_m:g} m wide from the "
        "start through the checkpoints to the goal): fewer or smaller obstacles, wider gap_m, "
        "or more tries",
    )


def _uniform(rng: np.random.Generator, half_range: Any, shape: tuple) -> np.ndarray:
    return rng.uniform(-1.0, 1.0, size=shape) * half_range


def _clear(scene: Scene, point: np.ndarray) -> bool:
    lo, hi = scene.bounds
    inside = np.all(point - lo >= POINT_CLEARANCE_M) and np.all(hi - point >= POINT_CLEARANCE_M)
    return bool(inside) and distance_to_obstacles(scene, point) >= POINT_CLEARANCE_M


# --------------------------------------------------------------------------- frozen layouts


def layout_seed_rng(seed: int) -> np.random.Generator:
    """The generator an env episode reset with ``seed`` draws its layout from (one zone)."""
    return np.random.default_rng(seed)


def freeze(zone: Zone, seed: int) -> Zone:
    """The zone as drawn for the episode reset with ``seed``: its obstacles, start, yaw and
    goal fixed, no randomisation and no generator (what ``quaddqn arena generate`` writes)."""
    episode = sample_episode(zone, layout_seed_rng(seed))
    n_boxes, n_cylinders = len(episode.scene.boxes), len(episode.scene.cylinders)
    return replace(
        zone,
        scene=episode.scene,
        movable_boxes=np.zeros(n_boxes, dtype=bool),
        movable_cylinders=np.zeros(n_cylinders, dtype=bool),
        start=episode.start,
        start_yaw_rad=episode.start_yaw_rad,
        goals=np.zeros((0, 3)) if episode.goal is None else episode.goal[None, :],
        randomize=Randomize(),
        generate=None,
    )


def drawn(arena: Arena, seed: int | None) -> Arena:
    """``arena`` with every zone frozen at ``seed`` (:func:`freeze`); with ``None``, only the
    generated zones, at seed 0 (a generated zone has no nominal layout)."""
    zones = {
        name: freeze(zone, 0 if seed is None else seed)
        if seed is not None or zone.generate is not None
        else zone
        for name, zone in arena.zones.items()
    }
    return replace(arena, zones=zones)


def zone_document(arena_name: str, zone: Zone, description: str = "") -> dict:
    """A plain arena file (as a TOML-ready dict) holding ``zone`` alone, obstacles fixed."""
    scene = zone.scene
    motions = {(int(m[0]), int(m[1])): m for m in scene.movers}

    def motion(kind: int, index: int) -> dict:
        m = motions.get((kind, index))
        if m is None:
            return {}
        axis = [float(v) for v in m[2:5]]
        return {
            "motion": {
                "axis": axis,
                "amplitude": float(m[5]),
                "period": float(m[6]),
                "phase_deg": math.degrees(float(m[7])),
            }
        }

    boxes = [
        {
            "center": [float(v) for v in box[:3]],
            "size": [float(2 * v) for v in box[3:6]],
            "yaw_deg": math.degrees(float(box[6])),
            "fixed": True,
            **motion(KIND_BOX, i),
        }
        for i, box in enumerate(scene.boxes)
    ]
    cylinders = [
        {
            "center": [float(cyl[0]), float(cyl[1])],
            "radius": float(cyl[2]),
            "bottom": float(cyl[3]),
            "top": float(cyl[4]),
            "fixed": True,
            **motion(KIND_CYLINDER, i),
        }
        for i, cyl in enumerate(scene.cylinders)
    ]
    table: dict[str, Any] = {
        "description": description or zone.description,
        "start": [float(v) for v in zone.start],
        "start_yaw_deg": math.degrees(zone.start_yaw_rad),
    }
    if len(zone.goals) == 1:
        table["goal"] = [float(v) for v in zone.goals[0]]
    elif len(zone.goals) > 1:
        table["goals"] = [[float(v) for v in g] for g in zone.goals]
    if zone.has_goal:
        table["goal_radius_m"] = float(zone.goal_radius_m)
    table["checkpoints"] = [
        {"position": [float(v) for v in c[:3]], "radius_m": float(c[3])} for c in zone.checkpoints
    ]
    table["boxes"] = boxes
    table["cylinders"] = cylinders
    lo, hi = scene.bounds
    return {
        "name": arena_name,
        "description": description or zone.description,
        "bounds": {"min": [float(v) for v in lo], "max": [float(v) for v in hi]},
        "zones": {zone.name: table},
    }
