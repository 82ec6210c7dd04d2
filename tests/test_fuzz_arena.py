"""Arena files under attack: mutated documents and mangled TOML text load or raise QuaddqnError.

A hypothesis property mutates valid arena documents (the built-in arenas and a small one): it
replaces values with wrong types, extreme and non-finite numbers and deeply nested junk, deletes
and adds keys, empties tables and multiplies obstacle lists. ``arena.parse`` (and ``arena.load``
of the same document written as TOML) must then either return an arena whose arrays are finite
and whose points lie inside their bounds, or raise :class:`QuaddqnError` with a one-line message
that names the file; never any other exception.
"""

from __future__ import annotations

import copy
import datetime as dt
import math
import tomllib
from pathlib import Path

import numpy as np
import pytest
import tomli_w
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from quaddqn import arena
from quaddqn.errors import QuaddqnError

SMALL = {
    "name": "small",
    "bounds": {"min": [0.0, 0.0, 0.0], "max": [20.0, 10.0, 4.0]},
    "boxes": [{"center": [10.0, 1.0, 1.0], "size": [1.0, 1.0, 2.0]}],
    "zones": {
        "A": {
            "start": [1.0, 5.0, 1.5],
            "goal": [18.0, 5.0, 1.5],
            "randomize": {"obstacle_xy_m": 0.5, "start_xy_m": [0.5, 0.5]},
            "boxes": [{"center": [10.0, 5.0, 1.0], "size": [1.0, 2.0, 2.0], "yaw_deg": 30.0}],
            "cylinders": [
                {
                    "center": [5.0, 2.0],
                    "radius": 0.5,
                    "top": 3.0,
                    "motion": {"axis": [1.0, 0.0, 0.0], "amplitude": 0.5, "period": 2.0},
                }
            ],
            "checkpoints": [{"position": [10.0, 8.0, 1.5], "radius_m": 1.0}],
        },
        "B": {"start": [2.0, 2.0, 1.0]},
    },
}
BASES = {
    "small": SMALL,
    **{
        name: tomllib.loads((arena.builtin_dir() / f"{name}.toml").read_text())
        for name in arena.builtin_names()
    },
}

EXTREME_NUMBERS = [
    0,
    -1,
    1,
    2**63 - 1,
    -(2**63),
    0.0,
    -0.0,
    1e-320,
    1e308,
    -1e308,
    1.7976931348623157e308,
    math.inf,
    -math.inf,
    math.nan,
]
KEYS = st.sampled_from(
    ["center", "size", "radius", "top", "bottom", "start", "goal", "goals", "bounds", "min",
     "max", "zones", "boxes", "cylinders", "motion", "randomize", "x", "", "é", "A B"]
)  # fmt: skip
SCALARS = st.one_of(
    st.sampled_from(EXTREME_NUMBERS),
    st.integers(min_value=-(2**63), max_value=2**63 - 1),
    st.floats(allow_nan=True, allow_infinity=True),
    st.booleans(),
    st.text(max_size=8),
    st.just(dt.date(2024, 1, 1)),
)
JUNK = st.recursive(
    SCALARS,
    lambda children: st.one_of(
        st.lists(children, max_size=4), st.dictionaries(KEYS, children, max_size=3)
    ),
    max_leaves=12,
)


def _paths(node, prefix=()) -> list[tuple]:
    """Every path (tuple of keys and indices) to a value inside ``node``, ``()`` excluded."""
    out = []
    items = node.items() if isinstance(node, dict) else enumerate(node)
    for key, value in items:
        path = (*prefix, key)
        out.append(path)
        if isinstance(value, dict | list):
            out.extend(_paths(value, path))
    return out


def _nested(depth: int, leaf):
    value = leaf
    for i in range(depth):
        value = [value] if i % 2 else {"x": value}
    return value


@st.composite
def mutated_documents(draw) -> dict:
    """A base arena document with one to four mutations applied."""
    doc = copy.deepcopy(BASES[draw(st.sampled_from(sorted(BASES)))])
    for _ in range(draw(st.integers(1, 4))):
        paths = _paths(doc)
        if not paths:
            break
        path = draw(st.sampled_from(paths))
        parent = doc
        for key in path[:-1]:
            parent = parent[key]
        key = path[-1]
        value = parent[key]
        op = draw(
            st.sampled_from(
                ["replace", "number", "delete", "extra", "empty", "multiply", "nest", "wrap"]
            )
        )
        if op == "replace":
            parent[key] = draw(JUNK)
        elif op == "number":
            parent[key] = draw(st.sampled_from(EXTREME_NUMBERS))
        elif op == "delete":
            del parent[key]
        elif op == "extra" and isinstance(value, dict):
            value[draw(KEYS)] = draw(JUNK)
        elif op == "empty":
            parent[key] = {} if isinstance(value, dict) else [] if isinstance(value, list) else ""
        elif op == "multiply" and isinstance(value, list) and value:
            parent[key] = value * draw(st.sampled_from([2, 50, 1000, 5001]))
        elif op == "nest":
            parent[key] = _nested(draw(st.integers(1, 60)), draw(SCALARS))
        elif op == "wrap":
            parent[key] = [value] if draw(st.booleans()) else {"value": value}
    return doc


def _check_outcome(load) -> None:
    """``load()`` returns a sane arena or raises a one-line QuaddqnError; nothing else."""
    try:
        loaded = load()
    except QuaddqnError as exc:
        message = str(exc)
        assert message and "\n" not in message, message
        return
    assert loaded.zones and loaded.default_zone in loaded.zones
    for zone in loaded.zones.values():
        scene = zone.scene
        for name in ("bounds", "boxes", "cylinders", "movers"):
            assert np.all(np.isfinite(getattr(scene, name))), (zone.name, name)
        lo, hi = scene.bounds
        assert np.all(hi > lo)
        for point in [zone.start, *zone.goals, *zone.checkpoints[:, :3]]:
            assert np.all(point > lo) and np.all(point < hi), (zone.name, point)
        episode = arena.sample_episode(zone, np.random.default_rng(0))
        assert np.all(np.isfinite(episode.start))
        assert np.all(np.isfinite(episode.scene.boxes))
        assert np.all(np.isfinite(episode.scene.cylinders))


def _load_as_toml(doc: dict, folder: Path):
    try:
        text = tomli_w.dumps(doc)
    except (TypeError, ValueError):  # a value TOML cannot hold; parse() covered it
        return None
    path = folder / "fuzzed.toml"
    path.write_text(text, encoding="utf-8")
    return lambda: arena.load(path)


def _property(doc: dict, folder: Path) -> None:
    _check_outcome(lambda: arena.parse(copy.deepcopy(doc), source="fuzzed.toml"))
    from_file = _load_as_toml(doc, folder)
    if from_file is not None:
        _check_outcome(from_file)


FAST = settings(
    max_examples=60,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)
LONG = settings(
    max_examples=3000,
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)


@FAST
@given(doc=mutated_documents())
def test_mutated_documents_load_or_raise_the_project_error(doc, tmp_path):
    _property(doc, tmp_path)


@pytest.mark.slow
@LONG
@given(doc=mutated_documents())
def test_mutated_documents_load_or_raise_the_project_error_long(doc, tmp_path):
    _property(doc, tmp_path)


@st.composite
def mangled_text(draw) -> bytes:
    """A built-in arena file's bytes, truncated, with bytes flipped or junk spliced in."""
    data = bytearray((arena.builtin_dir() / f"{draw(st.sampled_from(arena.builtin_names()))}.toml")
                     .read_bytes())  # fmt: skip
    for _ in range(draw(st.integers(1, 6))):
        op = draw(st.sampled_from(["truncate", "flip", "splice"]))
        at = draw(st.integers(0, max(len(data) - 1, 0)))
        if op == "truncate":
            del data[at:]
        elif op == "flip" and data:
            data[at] = draw(st.integers(0, 255))
        else:
            data[at:at] = draw(
                st.sampled_from(
                    [b"[", b"]]", b"= nan", b"1" * 4400, b"=", b"\x00", b"\xff", b'"', b"\n[[x]]\n"]
                )
            )
    return bytes(data)


@FAST
@given(data=mangled_text())
def test_mangled_toml_text_loads_or_raises_the_project_error(data, tmp_path):
    path = tmp_path / "mangled.toml"
    path.write_bytes(data)
    _check_outcome(lambda: arena.load(path))


@pytest.mark.slow
@LONG
@given(data=mangled_text())
def test_mangled_toml_text_loads_or_raises_the_project_error_long(data, tmp_path):
    path = tmp_path / "mangled.toml"
    path.write_bytes(data)
    _check_outcome(lambda: arena.load(path))


@pytest.mark.parametrize("depth", [100, 3000])
@pytest.mark.parametrize("opener", ["[", "{ a = "])
def test_deeply_nested_toml_is_a_one_line_error(tmp_path, depth, opener):
    closer = "]" if opener == "[" else " }"
    path = tmp_path / "deep.toml"
    path.write_text(f"name = {opener * depth}1{closer * depth}\n")
    with pytest.raises(QuaddqnError, match=r"^deep\.toml: ") as info:
        arena.load(path)
    assert "\n" not in str(info.value)


def test_huge_obstacle_counts_are_capped_per_list():
    doc = copy.deepcopy(SMALL)
    cylinder = {"center": [15.0, 8.0], "radius": 0.1, "top": 1.0}
    doc["zones"]["A"]["cylinders"] = [cylinder] * arena.MAX_OBSTACLES
    assert len(arena.parse(doc, "big.toml").zone("A").scene.cylinders) == arena.MAX_OBSTACLES
    doc["zones"]["A"]["cylinders"].append(cylinder)
    with pytest.raises(QuaddqnError, match=r"zones\.A\.cylinders: has 5001 entries"):
        arena.parse(doc, "big.toml")


def test_integers_beyond_float_range_are_a_one_line_error():
    doc = copy.deepcopy(SMALL)
    doc["zones"]["A"]["cylinders"][0]["radius"] = 10**5000
    with pytest.raises(QuaddqnError, match=r"zones\.A\.cylinders\[0\]\.radius: must be finite"):
        arena.parse(doc, "big.toml")


def test_integer_literal_too_long_to_convert_is_a_one_line_error(tmp_path):
    path = tmp_path / "long.toml"
    path.write_text("name = 1" + "0" * 5000 + "\n")
    with pytest.raises(QuaddqnError, match=r"^long\.toml: not valid TOML") as info:
        arena.load(path)
    assert "\n" not in str(info.value)
