"""``quaddqn plot``: the paper's figures from a run's ``metrics.csv``.

Average reward, episode length, and roll, pitch and yaw against episode (the paper's Figs. 8-12
and 14-15), plus the rolling success rate (with the greedy validations of ``validation.csv``
where the run has them) and the share of sharp turn commands.
"""

from __future__ import annotations

import csv
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from quaddqn.errors import QuaddqnError  # noqa: E402
from quaddqn.viz.maps import save_figure  # noqa: E402

FIGURES = ("reward", "length", "success", "roll", "pitch", "yaw", "sharp")


def read_metrics(path: Path) -> dict[str, np.ndarray]:
    """Columns of a ``metrics.csv`` as arrays (numbers where they parse)."""
    path = Path(path)
    try:
        with open(path, newline="", encoding="utf-8") as handle:
            reader = csv.DictReader(handle)
            header = reader.fieldnames or []
            rows = [row for row in reader if None not in row.values() and len(row) == len(header)]
    except FileNotFoundError:
        raise QuaddqnError(f"{path}: no such file (is this a run folder?)") from None
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        raise QuaddqnError(f"{path}: not a readable metrics file ({exc})") from None
    missing = [
        c for c in ("episode", "return", "length", "success", "collision") if c not in header
    ]
    if missing:
        raise QuaddqnError(f"{path}: {missing[0]}: missing column; not a quaddqn metrics file")
    if not rows:
        raise QuaddqnError(f"{path}: no finished episodes yet")
    columns: dict[str, np.ndarray] = {}
    for key in header:
        values = [row[key] for row in rows]
        try:
            columns[key] = np.array([float(v) for v in values])
        except ValueError:
            columns[key] = np.array(values, dtype=object)
    for key in ("episode", "return", "length", "success", "collision"):
        if columns[key].dtype == object:
            raise QuaddqnError(f"{path}: {key}: holds values that are not numbers")
    return columns


def read_validation(path: Path) -> dict[str, np.ndarray] | None:
    """The ``episode``, ``success_rate`` and ``collision_rate`` columns of a ``validation.csv``
    (``None`` if the run has none, or no validation yet)."""
    path = Path(path)
    if not path.is_file():
        return None
    keys = ("episode", "success_rate", "collision_rate")
    try:
        with open(path, newline="", encoding="utf-8") as handle:
            rows = list(csv.DictReader(handle))
        columns = {k: np.array([float(row[k]) for row in rows]) for k in keys}
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        raise QuaddqnError(f"{path}: not a readable validation file ({exc})") from None
    except (KeyError, TypeError, ValueError):
        raise QuaddqnError(
            f"{path}: {', '.join(keys)}: missing or not numbers; not a quaddqn validation file"
        ) from None
    return columns if rows else None


def rolling_mean(values: np.ndarray, window: int) -> np.ndarray:
    """Mean of the last ``window`` values at each point (fewer at the start)."""
    cumulative = np.cumsum(np.insert(values.astype(np.float64), 0, 0.0))
    idx = np.arange(1, len(values) + 1)
    lo = np.maximum(idx - window, 0)
    return (cumulative[idx] - cumulative[lo]) / (idx - lo)


def _figure(x, series, ylabel, title, out: Path, window: int, points=()) -> Path:
    """Rolling means of ``series`` (label, values, draw the raw values too) against episode ``x``,
    and ``points`` (label, episodes, values) as markers."""
    fig, ax = plt.subplots(figsize=(6.4, 3.6))
    for label, values, raw in series:
        if raw:
            ax.plot(x, values, lw=0.6, alpha=0.35)
        ax.plot(x, rolling_mean(values, window), lw=1.8, label=f"{label} (mean of {window})")
    for label, at, values in points:
        ax.plot(at, values, "o--", ms=3.5, lw=0.8, label=label)
    ax.set_xlabel("episode")
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    save_figure(fig, out)
    return out


def read_run(run_dir: Path) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray] | None]:
    """The metrics and validations of a run folder; of a curriculum run folder, those of its
    phases one after another, episodes numbered on across phases (as the paper counts them)."""
    from quaddqn.curriculum import is_curriculum_dir, phase_dirs

    run_dir = Path(run_dir)
    if not is_curriculum_dir(run_dir):
        return read_metrics(run_dir / "metrics.csv"), read_validation(run_dir / "validation.csv")
    metrics, validations, offset = [], [], 0.0
    for folder in phase_dirs(run_dir):
        if not (folder / "metrics.csv").is_file():
            continue
        try:
            m = read_metrics(folder / "metrics.csv")
        except QuaddqnError:  # a phase with no finished episode yet
            continue
        v = read_validation(folder / "validation.csv")
        m["episode"] = m["episode"] + offset
        if v is not None:
            v["episode"] = v["episode"] + offset
            validations.append(v)
        metrics.append(m)
        offset = m["episode"][-1] + 1
    if not metrics:
        raise QuaddqnError(f"{run_dir}: no phase has finished episodes yet")
    keys = set.intersection(*(set(m) for m in metrics))
    joined = {k: np.concatenate([m[k] for m in metrics]) for k in metrics[0] if k in keys}
    validation = None
    if validations:
        validation = {k: np.concatenate([v[k] for v in validations]) for k in validations[0]}
    return joined, validation


def plot_run(run_dir: Path, out_dir: Path | None = None, window: int = 50) -> list[Path]:
    """Write the figures of :data:`FIGURES` as PNGs; returns their paths."""
    run_dir = Path(run_dir)
    m, validation = read_run(run_dir)
    out_dir = Path(out_dir) if out_dir is not None else run_dir / "plots"
    window = max(1, min(window, len(m["episode"])))
    x = m["episode"]
    name = run_dir.name
    checks = []
    if validation is not None:
        checks = [
            ("validation success (greedy)", validation["episode"], validation["success_rate"]),
            ("validation collision", validation["episode"], validation["collision_rate"]),
        ]
    return [
        _figure(
            x,
            [("return", m["return"], True)],
            "episode reward",
            f"Average reward ({name})",
            out_dir / "reward.png",
            window,
        ),
        _figure(
            x,
            [("length", m["length"], True)],
            "steps",
            f"Episode length ({name})",
            out_dir / "length.png",
            window,
        ),
        _figure(
            x,
            [("success", m["success"], False), ("collision", m["collision"], False)],
            "rate",
            f"Success and collision ({name})",
            out_dir / "success.png",
            window,
            checks,
        ),
        _figure(
            x,
            [
                ("max |roll|", m["roll_max_abs_deg"], True),
                ("mean |roll|", m["roll_mean_abs_deg"], True),
            ],
            "roll (deg)",
            f"Roll angle vs episode ({name})",
            out_dir / "roll.png",
            window,
        ),
        _figure(
            x,
            [("mean pitch", m["pitch_mean_deg"], True)],
            "pitch (deg)",
            f"Pitch angle vs episode ({name})",
            out_dir / "pitch.png",
            window,
        ),
        _figure(
            x,
            [("mean |yaw-rate command|", m["yaw_rate_mean_abs_deg_s"], True)],
            "deg/s (or deg of roll)",
            f"Yaw command vs episode ({name})",
            out_dir / "yaw.png",
            window,
        ),
        _figure(
            x,
            [("sharp commands", m["sharp_share"], True)],
            "share of steps",
            f"Share of sharpest turn commands ({name})",
            out_dir / "sharp.png",
            window,
        ),
    ]
