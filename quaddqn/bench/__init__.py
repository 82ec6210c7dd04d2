"""Benchmarks behind ``quaddqn bench``: one module per figure, each with a ``run`` function.

``run(**options) -> dict`` measures and returns plain numbers; it always includes ``threads``
(the Numba threads it ran on, which honours ``NUMBA_NUM_THREADS``). The CLI prints the dict and
writes it with ``--json``. Figures are throughputs; compare them only within one run.
"""

from __future__ import annotations

import json
from pathlib import Path

from quaddqn.files import write_text


def numba_threads() -> int:
    """Threads Numba's parallel kernels use now."""
    import numba

    return int(numba.get_num_threads())


def report(result: dict, json_path: Path | None = None, echo=print) -> None:
    """Print ``result`` a line a key (floats to 4 significant digits) and, if ``json_path`` is
    given, write it there (:func:`write_json`)."""
    for key, value in result.items():
        echo(f"{key}: {value:,.4g}" if isinstance(value, float) else f"{key}: {value}")
    if json_path is not None:
        write_json(result, json_path)


def write_json(result: dict, path: Path) -> None:
    """Write ``result`` to ``path`` atomically."""
    write_text(Path(path), json.dumps(result, indent=2) + "\n", action="--json: cannot write")
