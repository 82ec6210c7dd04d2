"""Plain-data configuration: dataclasses that round-trip through dicts and TOML files.

Unknown keys and wrong types raise :class:`~quaddqn.errors.QuaddqnError` naming the source and
the key path, so a typo in a config file never passes silently.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
import typing
from pathlib import Path
from typing import Any, TypeVar

from quaddqn.errors import QuaddqnError, where

T = TypeVar("T")


def to_dict(obj: Any) -> Any:
    """A dataclass (nested) as plain dicts, lists and scalars."""
    if dataclasses.is_dataclass(obj):
        return {f.name: to_dict(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, tuple | list):
        return [to_dict(v) for v in obj]
    return obj


class InvalidValue(QuaddqnError):
    """A config value out of its range: ``"{table} config: {key}: must be {rule}, got {value}"``
    when the dataclass is built directly; :func:`from_dict` names the file and key path instead."""

    def __init__(self, table: str, key: str, rule: str, value: Any) -> None:
        self.key, self.rule, self.value = key, rule, value
        super().__init__(f"{table} config: {key}: must be {rule}, got {value!r}")


def check(table: str, obj: Any, rules: list[tuple[bool, str, str]]) -> None:
    """Raise :class:`InvalidValue` for the first ``(ok, key, rule)`` that is not ``ok``: the one
    way every config dataclass checks its values (in ``__post_init__``)."""
    for ok, key, rule in rules:
        if not ok:
            raise InvalidValue(table, key, rule, getattr(obj, key, None))


def merge(base: dict, extra: dict) -> dict:
    """``base`` with ``extra`` layered over it: tables merge key by key, other values replace."""
    out = dict(base)
    for key, value in extra.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = merge(out[key], value)
        else:
            out[key] = value
    return out


def from_dict(cls: type[T], data: Any, source: str = "config", path: str = "") -> T:
    """Build dataclass ``cls`` from ``data``; missing keys take their defaults."""
    if not isinstance(data, dict):
        raise where(source, path, f"must be a table, got {type(data).__name__}")
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    for key in data:
        if key not in names:
            raise where(source, f"{path}.{key}" if path else key, "unknown key")
    values = {}
    for f in dataclasses.fields(cls):
        if f.name in data:
            key = f"{path}.{f.name}" if path else f.name
            values[f.name] = _coerce(hints[f.name], data[f.name], source, key)
    try:
        return cls(**values)
    except InvalidValue as exc:
        key = f"{path}.{exc.key}" if path else exc.key
        raise where(source, key, f"must be {exc.rule}, got {exc.value!r}") from None
    except (TypeError, ValueError) as exc:
        raise where(source, path, str(exc)) from None


def _coerce(hint: Any, value: Any, source: str, key: str) -> Any:
    origin = typing.get_origin(hint)
    args = typing.get_args(hint)
    if dataclasses.is_dataclass(hint):
        return from_dict(hint, value, source, key)
    if origin in (typing.Union, getattr(__import__("types"), "UnionType", None)):
        if value is None and type(None) in args:
            return None
        errors = []
        for arg in args:
            if arg is type(None):
                continue
            try:
                return _coerce(arg, value, source, key)
            except QuaddqnError as exc:
                errors.append(str(exc))
        raise QuaddqnError(errors[0]) if errors else where(source, key, "bad value")
    if origin is tuple:
        if not isinstance(value, list | tuple):
            raise where(source, key, f"must be an array, got {type(value).__name__}")
        item = args[0] if args else Any
        return tuple(_coerce(item, v, source, f"{key}[{i}]") for i, v in enumerate(value))
    if hint is bool:
        if not isinstance(value, bool):
            raise where(source, key, f"must be true or false, got {value!r}")
        return value
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise where(source, key, f"must be an integer, got {value!r}")
        return value
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise where(source, key, f"must be a number, got {value!r}")
        if not math.isfinite(value):
            raise where(source, key, f"must be finite, got {value!r}")
        return float(value)
    if hint is dict or typing.get_origin(hint) is dict:
        if not isinstance(value, dict):
            raise where(source, key, f"must be a table, got {type(value).__name__}")
        return value
    if hint is str:
        if not isinstance(value, str):
            raise where(source, key, f"must be a string, got {value!r}")
        return value
    return value


def read_toml(path: Path) -> dict:
    """Parse a TOML file; unreadable or invalid files are a :class:`QuaddqnError`."""
    path = Path(path)
    try:
        return tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise QuaddqnError(f"{path}: no such file") from None
    except tomllib.TOMLDecodeError as exc:
        raise QuaddqnError(f"{path.name}: not valid TOML: {exc}") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise QuaddqnError(f"{path}: cannot read: {exc}") from None
    except RecursionError:  # tomllib recurses once per level of nesting
        raise QuaddqnError(f"{path}: not valid TOML: nested too deeply") from None
    except (ValueError, OverflowError):
        raise QuaddqnError(f"{path}: not valid TOML: a number out of range") from None
