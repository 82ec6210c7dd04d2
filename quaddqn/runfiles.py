"""The files of a run folder beside its checkpoints: ``metrics.csv``, ``validation.csv`` and
TensorBoard scalars as training writes them (:class:`RunFiles`, with the progress bar), the
rows a resumed run keeps (:func:`truncate_rows`), the folder's lock (:class:`RunLock`) and the
signals that stop a run cleanly (:class:`StopRequest`)."""

from __future__ import annotations

import csv
import logging
import os
import signal
import threading
from pathlib import Path

try:
    import fcntl
except ImportError:  # not POSIX: run folders go unlocked
    fcntl = None

from quaddqn import files
from quaddqn.episodes import COLUMNS as EPISODE_COLUMNS
from quaddqn.errors import QuaddqnError

logger = logging.getLogger(__name__)

METRIC_COLUMNS = (
    "episode",
    "global_step",
    "zone",
    "return",
    "length",
    "success",
    "collision",
    "end_reason",
    "checkpoints",
    "path_length_m",
    "min_clearance_m",
    *EPISODE_COLUMNS,  # roll, pitch, yaw, sharp commands (quaddqn.episodes)
    "epsilon",
    "demo",  # 1: the planner flew this episode (dqn.demo_share)
    "wall_s",
)
VALIDATION_COLUMNS = (
    "episode",
    "global_step",
    "success_rate",
    "collision_rate",
    "timeout_rate",
    "mean_return",
    "mean_length",
    "score",
    "best",
)


class RunFiles:
    """What a running trainer writes as it goes: a ``metrics.csv`` row and TensorBoard scalars
    per finished episode, periodic scalars (SPS, epsilon, losses), and the progress bar.

    Line-buffered: a failed write (a full disk) surfaces at the row that failed, as a
    :class:`QuaddqnError` naming the file."""

    def __init__(self, run_dir: Path, global_step: int, episodes: int, total: int | None,
                 progress: bool) -> None:  # fmt: skip
        from torch.utils.tensorboard import SummaryWriter
        from tqdm import tqdm

        self.metrics_path = Path(run_dir) / "metrics.csv"
        self.writer = SummaryWriter(str(Path(run_dir) / "tb"), purge_step=global_step or None)
        try:
            self._metrics = open(self.metrics_path, "a", newline="", buffering=1)  # noqa: SIM115
        except OSError as exc:
            self.writer.close()
            raise QuaddqnError(f"{self.metrics_path}: cannot write: {exc.strerror}") from None
        self._table = files.csv_writer(self._metrics, METRIC_COLUMNS)
        self.bar = tqdm(
            total=total, initial=episodes, disable=not progress, unit="ep", dynamic_ncols=True
        )

    def episode(self, row: dict) -> None:
        """One finished episode's row, in ``metrics.csv`` and TensorBoard."""
        self._table.writerow(row)
        step = row["global_step"]
        for key, name in (
            ("return", "episodic_return"),
            ("length", "episodic_length"),
            ("success", "success"),
            ("roll_max_abs_deg", "roll_max_abs_deg"),
            ("sharp_share", "sharp_share"),
        ):
            self.writer.add_scalar(f"charts/{name}", row[key], step)

    def episodes_done(self, n: int) -> None:
        self._metrics.flush()
        self.bar.update(n)

    def scalars(self, step: int, sps: float, epsilon: float, losses: dict, success: float) -> None:
        """The periodic scalars and the progress bar's figures."""
        self.writer.add_scalar("charts/SPS", sps, step)
        self.writer.add_scalar("charts/epsilon", epsilon, step)
        self.writer.add_scalar("losses/td_loss", losses["td_loss"], step)
        self.writer.add_scalar("losses/q_values", losses["q_values"], step)
        self.bar.set_postfix(
            success=f"{success:.2f}", eps=f"{epsilon:.2f}", sps=f"{sps:.0f}", step=step
        )

    def validation(self, step: int, summary: dict) -> None:
        for key in ("success_rate", "collision_rate", "mean_return"):
            self.writer.add_scalar(f"validation/{key}", summary[key], step)

    def close_rows(self) -> None:
        """Close the progress bar and ``metrics.csv`` (TensorBoard stays open for what the
        run's end writes)."""
        self.bar.close()
        self._metrics.close()

    def close(self) -> None:
        self.writer.flush()
        self.writer.close()


class RunLock:
    """An exclusive ``flock`` on ``RUN_DIR/.lock`` (which holds the owner's pid), so that a
    second trainer in a live run folder is refused instead of interleaving two runs'
    checkpoints. The kernel drops the lock when its process dies, SIGKILL included."""

    def __init__(self, run_dir: Path) -> None:
        self.fd: int | None = None
        if fcntl is None:
            return
        path = run_dir / ".lock"
        try:
            fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        except OSError as exc:
            raise QuaddqnError(
                f"{path}: cannot create the run folder's lock: {exc.strerror}"
            ) from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            owner = os.pread(fd, 32, 0).decode(errors="replace").strip() or "?"
            os.close(fd)
            raise QuaddqnError(
                f"{run_dir}: another quaddqn process (pid {owner}) is training in this run folder"
            ) from None
        except OSError as exc:  # a file system without locks: go on unlocked
            logger.warning("%s: cannot lock the run folder: %s", run_dir, exc.strerror)
            os.close(fd)
            return
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        self.fd = fd

    def release(self) -> None:
        """Drop the lock (closing the file drops the ``flock``)."""
        if self.fd is not None:
            os.close(self.fd)
            self.fd = None


class StopRequest:
    """SIGINT/SIGTERM set a flag the loop checks between steps, so a signal that lands inside
    native code (a Numba or torch call) is never lost; a second SIGINT interrupts at once.

    Outside the main thread (a sweep's trial runs in a thread of a Ray worker) signals cannot
    be caught: whoever runs the thread stops its loop with :attr:`everywhere` (a sweep's
    trial, when its sweep is stopped: :func:`quaddqn.sweep.run_trial`), and the loop stops
    as it does on a signal."""

    #: set by a process's own handlers before a loop starts (a try trained side by side): a
    #: signal that came before the loop's handlers stops the loop as it starts
    early = False
    #: set from any thread: every loop of this process stops, as on a signal
    everywhere = threading.Event()

    def __init__(self) -> None:
        self.signalled = StopRequest.early
        self._previous = {}
        if threading.current_thread() is not threading.main_thread():
            return
        self._previous = {
            sig: signal.signal(sig, self._handle) for sig in (signal.SIGINT, signal.SIGTERM)
        }

    @property
    def requested(self) -> bool:
        """Whether the loop is to stop: a signal came, or :attr:`everywhere` is set."""
        return self.signalled or StopRequest.everywhere.is_set()

    def _handle(self, signum, frame) -> None:
        if self.signalled and signum == signal.SIGINT:
            raise KeyboardInterrupt
        self.signalled = True

    def restore(self) -> None:
        """Put back the handlers from before (once)."""
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)
        self._previous = {}


def csv_header(path: Path) -> tuple[str, ...] | None:
    """The column names of a CSV file's first line (``None`` if it has none)."""
    try:
        with open(path, newline="") as handle:
            header = next(csv.reader(handle), None)
    except OSError:
        return None
    return tuple(header) if header else None


def truncate_rows(path: Path, columns: tuple[str, ...], last_episode: int) -> None:
    """Keep the header and the rows whose first column is at most ``last_episode`` (rows written
    after the checkpoint are redone by the resumed run)."""
    if not path.is_file():
        files.write_text(path, files.csv_text(columns, []))
        return
    lines = list(files.csv_lines(path))  # one line ending, whatever an older run wrote
    kept = lines[:1] + [line for line in lines[1:] if row_through(line, columns, last_episode)]
    files.write_text(path, "".join(kept))


def row_through(line: str, columns: tuple[str, ...], last_episode: int) -> bool:
    """Whether ``line`` is a whole row (a kill mid-write can leave a part of one) whose first
    column is at most ``last_episode``."""
    cells = line.rstrip("\r\n").split(",")
    return len(cells) == len(columns) and cells[0].isdigit() and int(cells[0]) <= last_episode
