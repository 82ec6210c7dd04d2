"""Checkpoints: atomic save of a plain payload, and a safe load that never runs code.

A checkpoint file is ``torch.save`` of ``{"format_version": int, "payload": dict, "checksum":
str}``: the checksum (BLAKE2b of every key, tensor and value of the payload, :func:`digest`) is
checked on load, so that a flipped byte in a tensor's data, which ``torch.load`` would read
without a word, is refused. Files of format version 1 (written before the checksum) still load,
unchecked. The payload
holds only tensors, plain Python types (``None``, ``bool``, ``int``, ``float``, ``str``, and
``list``/``tuple``/``dict`` of them; dict keys ``str`` or ``int``) and NumPy arrays, which are
stored as tensors. :func:`save_checkpoint` checks that before it writes anything; loading uses
``torch.load(weights_only=True)``, whose unpickler builds only those types, so a file crafted to
run code is refused, not run.

Random states go in as plain types too: :func:`numpy_rng_state` (a ``Generator``'s bit-generator
state, a dict of ints and strings) and :func:`torch_rng_state` (a uint8 tensor).
"""

from __future__ import annotations

import hashlib
import os
import warnings
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np
import torch

from quaddqn.errors import QuaddqnError
from quaddqn.files import atomic_write

#: Version of the file layout; a file with a larger one was written by a newer quaddqn.
#: 2: with the payload's checksum; 1: without (still read).
FORMAT_VERSION = 2

_SCALARS = (type(None), bool, int, float, str)


def _plain(value: Any, key: str) -> Any:
    """``value`` with NumPy arrays and scalars turned into tensors and Python scalars.

    Raises ``TypeError`` naming the key path for anything ``weights_only`` loading cannot build.
    """
    if isinstance(value, torch.Tensor):
        return value
    if isinstance(value, np.ndarray):
        if value.dtype == object:
            raise TypeError(f"checkpoint payload {key}: object arrays cannot be saved")
        return torch.from_numpy(np.ascontiguousarray(value))
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, _SCALARS):
        return value
    if isinstance(value, dict):
        out = {}
        for k, v in value.items():
            if not isinstance(k, str | int) or isinstance(k, bool):
                raise TypeError(f"checkpoint payload {key}: key {k!r} is not a str or int")
            out[k] = _plain(v, f"{key}.{k}")
        return out
    if isinstance(value, list | tuple):
        items = [_plain(v, f"{key}[{i}]") for i, v in enumerate(value)]
        return tuple(items) if isinstance(value, tuple) else items
    raise TypeError(
        f"checkpoint payload {key}: {type(value).__name__} is not a tensor, array or plain type"
    )


def save_checkpoint(path: str | os.PathLike, payload: dict[str, Any]) -> Path:
    """Write ``payload`` to ``path`` atomically: a reader sees the old file or the new, whole.

    The file is written as :func:`quaddqn.files.atomic_write` writes (a temporary file, fsync,
    rename, fsync of the folder). Raises ``TypeError`` (before writing) if the payload holds
    anything but tensors, NumPy arrays and plain types, and
    :class:`~quaddqn.errors.QuaddqnError` naming ``path`` if the write fails (a full disk, a
    read-only folder); the file already at ``path`` is then left as it was. Returns the path.
    """
    if not isinstance(payload, dict):
        raise TypeError(f"checkpoint payload must be a dict, got {type(payload).__name__}")
    plain = _plain(payload, "payload")
    document = {"format_version": FORMAT_VERSION, "payload": plain, "checksum": digest(plain)}
    path = Path(path)
    with atomic_write(path, action="cannot write the checkpoint") as handle:
        probe = _WriteProbe(handle)
        try:
            torch.save(document, probe)
        except RuntimeError as exc:  # torch reports a failed write (a full disk) without its cause
            raise (probe.error or OSError(0, first_line(exc))) from None
    return path


def digest(payload: Any) -> str:
    """A BLAKE2b digest of a plain payload: every dict key (in order), scalar and tensor
    (dtype, shape and bytes) goes into it, so that any change to the data changes it."""
    h = hashlib.blake2b(digest_size=16)

    def feed(value: Any) -> None:
        if isinstance(value, torch.Tensor):
            t = value.detach().cpu().contiguous()
            h.update(f"T{t.dtype}{tuple(t.shape)}".encode())
            if t.numel():
                h.update(t.reshape(-1).view(torch.uint8).numpy().data)
        elif isinstance(value, dict):
            h.update(f"D{len(value)}".encode())
            for key, item in value.items():
                h.update(f"K{type(key).__name__}{key!r}".encode())
                feed(item)
        elif isinstance(value, list | tuple):
            h.update(f"{'L' if isinstance(value, list) else 'U'}{len(value)}".encode())
            for item in value:
                feed(item)
        else:
            h.update(f"S{type(value).__name__}{value!r}".encode())

    feed(payload)
    return h.hexdigest()


def remove_stale_temporaries(folder: str | os.PathLike) -> list[Path]:
    """Delete the temporary files that a killed :func:`save_checkpoint` left in ``folder``.

    Call it only while no other process writes checkpoints there. Returns the files removed.
    """
    removed = []
    for tmp in Path(folder).glob(".*.pt.*.tmp"):
        tmp.unlink(missing_ok=True)
        removed.append(tmp)
    return removed


class _WriteProbe:
    """A binary file wrapper that keeps the first ``OSError`` of a write: ``torch.save``
    reports a failed write (a full disk) only as a ``RuntimeError`` without its cause."""

    def __init__(self, handle) -> None:
        self.handle = handle
        self.error: OSError | None = None

    def write(self, data) -> int:
        try:
            return self.handle.write(data)
        except OSError as exc:
            self.error = self.error or exc
            raise

    def flush(self) -> None:
        self.handle.flush()


def load_checkpoint(
    path: str | os.PathLike, required: Iterable[str] = (), map_location: str = "cpu"
) -> dict[str, Any]:
    """The payload saved at ``path``, loaded with ``torch.load(weights_only=True)``.

    Raises :class:`~quaddqn.errors.QuaddqnError` naming the file if it is missing, unreadable
    (truncated, not a checkpoint, or holding anything but tensors and plain types), written by a
    newer format version, or lacking one of the ``required`` payload keys.
    """
    path = Path(path)
    if not path.is_file():
        raise QuaddqnError(f"{path}: no such checkpoint file")
    try:
        with warnings.catch_warnings():  # the refusal below is the one line a user sees
            warnings.simplefilter("ignore")
            document = torch.load(path, map_location=map_location, weights_only=True)
    except Exception as exc:  # torch raises several types for corrupt or unsafe files
        reason = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise QuaddqnError(
            f"{path}: not a readable quaddqn checkpoint (truncated, corrupt, or holding "
            f"objects that are not tensors or plain types): {reason[:200]}"
        ) from None
    if not isinstance(document, dict) or not isinstance(document.get("format_version"), int):
        raise QuaddqnError(f"{path}: format_version: missing; not a quaddqn checkpoint")
    version = document["format_version"]
    if version > FORMAT_VERSION:
        raise QuaddqnError(
            f"{path}: format_version: {version} is newer than this quaddqn reads "
            f"({FORMAT_VERSION}); upgrade quaddqn"
        )
    payload = document.get("payload")
    if not isinstance(payload, dict):
        raise QuaddqnError(f"{path}: payload: missing; not a quaddqn checkpoint")
    if version >= 2 and document.get("checksum") != digest(payload):
        raise QuaddqnError(f"{path}: checksum: the payload does not match it; the file is corrupt")
    for key in required:
        if key not in payload:
            raise QuaddqnError(f"{path}: {key}: missing from the checkpoint")
    return payload


def first_line(exc: BaseException) -> str:
    """The first informative line of an error, for a one-line message (torch's
    ``load_state_dict`` opens with a heading that ends in a colon)."""
    lines = [line.strip() for line in str(exc).splitlines() if line.strip()]
    if len(lines) > 1 and lines[0].endswith(":"):
        lines = lines[1:]
    return lines[0][:160] if lines else type(exc).__name__


def numpy_rng_state(generator: np.random.Generator) -> dict[str, Any]:
    """The state of ``generator``'s bit generator as plain types (ints, strings, dicts)."""
    return dict(generator.bit_generator.state)


def set_numpy_rng_state(generator: np.random.Generator, state: dict[str, Any]) -> None:
    """Restore ``generator`` to a state from :func:`numpy_rng_state`."""
    generator.bit_generator.state = state


def torch_rng_state() -> torch.Tensor:
    """The CPU torch generator's state (a uint8 tensor)."""
    return torch.get_rng_state()


def set_torch_rng_state(state: torch.Tensor) -> None:
    """Restore the CPU torch generator to a state from :func:`torch_rng_state`."""
    torch.set_rng_state(state)
