"""Files the tool writes: atomically (a reader, or a run resumed after a kill, sees the old file
or the new one, whole) and, for CSV, with one line ending.

:func:`atomic_write` writes a temporary file beside the target, flushes and fsyncs it, gives it
the permissions of any new file, renames it over the target and fsyncs the folder, so that the
rename survives a power cut too. A failed write (a full disk, a read-only folder) raises
:class:`~quaddqn.errors.QuaddqnError` naming the file and leaves the old file as it was.
"""

from __future__ import annotations

import csv
import os
import tempfile
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import IO, Any

from quaddqn.errors import QuaddqnError

#: Every CSV file ends its lines with this (the csv module's default is ``\r\n``).
LINE_END = "\n"


@contextmanager
def atomic_write(path: str | os.PathLike, text: bool = False, action: str = "cannot write"):
    """A file handle whose content replaces ``path`` when the block ends without an error.

    ``text`` opens it for UTF-8 text (no newline translation), else binary. Errors raise
    :class:`QuaddqnError` ``"{path}: {action}: {reason}"``; the temporary file is removed.
    """
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    except OSError as exc:
        raise QuaddqnError(f"{path}: {action}: {reason(exc)}") from None
    try:
        mode = {"mode": "w", "encoding": "utf-8", "newline": ""} if text else {"mode": "wb"}
        with os.fdopen(fd, **mode) as handle:
            yield handle
            handle.flush()
            os.fsync(handle.fileno())
            # mkstemp makes the file private (0600); give it the permissions of any new file.
            os.fchmod(handle.fileno(), 0o666 & ~_umask())
        os.replace(tmp, path)
    except OSError as exc:
        Path(tmp).unlink(missing_ok=True)
        raise QuaddqnError(f"{path}: {action}: {reason(exc)}") from None
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    fsync_dir(path.parent)


def write_text(path: str | os.PathLike, content: str, action: str = "cannot write") -> None:
    """Write ``content`` to ``path`` atomically (:func:`atomic_write`)."""
    with atomic_write(path, text=True, action=action) as handle:
        handle.write(content)


def fsync_dir(folder: Path) -> None:
    """Make a rename in ``folder`` durable (POSIX); a no-op where folders cannot be opened."""
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def reason(exc: BaseException) -> str:
    """The short reason of an error (``strerror`` of an ``OSError``)."""
    if isinstance(exc, OSError) and exc.strerror:
        return exc.strerror
    lines = [line.strip() for line in str(exc).splitlines() if line.strip()]
    return lines[0][:160] if lines else type(exc).__name__


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def zone_tag(zone: str | None) -> str:
    """A zone spec as part of a file or folder name: ``A,B`` -> ``AB``, ``fields:pillars`` ->
    ``fields_pillars``, ``None`` (the arena's default zone) -> ``default``."""
    if zone is None:
        return "default"
    return zone.replace(",", "").replace(" ", "").replace(":", "_")


def csv_writer(handle: IO[str], columns: Iterable[str]) -> csv.DictWriter:
    """A ``DictWriter`` for ``columns`` that ends its lines with :data:`LINE_END` and ignores
    extra keys."""
    return csv.DictWriter(
        handle, fieldnames=list(columns), extrasaction="ignore", lineterminator=LINE_END
    )


def csv_text(columns: Iterable[str], rows: Iterable[dict[str, Any]]) -> str:
    """A whole CSV file (header and rows) as text."""
    import io

    buffer = io.StringIO()
    table = csv_writer(buffer, columns)
    table.writeheader()
    table.writerows(rows)
    return buffer.getvalue()


def append_csv_row(path: Path, columns: Iterable[str], row: dict[str, Any]) -> None:
    """Append ``row`` to the CSV file at ``path`` (its header written already)."""
    try:
        with open(path, "a", newline="", encoding="utf-8") as out:
            csv_writer(out, columns).writerow(row)
    except OSError as exc:
        raise QuaddqnError(f"{path}: cannot write: {reason(exc)}") from None


def csv_lines(path: Path) -> Iterator[str]:
    """The lines of a text file with their endings made :data:`LINE_END` (files written before
    the line ending was fixed mix ``\\r\\n`` and ``\\n``)."""
    for line in Path(path).read_text(encoding="utf-8").splitlines():
        yield line + LINE_END
