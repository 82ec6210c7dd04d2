"""Statistics of the episodes in flight, one definition for training's ``metrics.csv`` and for
``quaddqn eval``: the paper's roll, pitch and yaw figures and the share of sharp commands.

A command is **sharp** when its magnitude is the action set's largest (e.g. +-40 deg/s of
``yaw5``, +-15 deg of ``roll3``). Angles come from the env's ``info`` (``roll_deg``,
``pitch_deg``, ``yaw_deg`` of every drone after the step).
"""

from __future__ import annotations

import numpy as np

#: The columns :meth:`EpisodeStats.row` gives, as ``metrics.csv`` and eval rows name them.
COLUMNS = (
    "roll_mean_abs_deg",
    "roll_max_abs_deg",
    "pitch_mean_deg",
    "yaw_mean_abs_deg",
    "yaw_rate_mean_abs_deg_s",
    "sharp_share",
)


def sharp(command_deg: np.ndarray, values_deg) -> np.ndarray:
    """Whether each command is one of the action set's sharpest (largest magnitude)."""
    return np.abs(command_deg) >= np.abs(np.asarray(values_deg, dtype=float)).max()


class EpisodeStats:
    """Per-drone sums of the episode in flight (``values``, saved for an exact resume)."""

    NAMES = ("roll_abs", "roll_max", "pitch", "yaw_abs", "yaw_rate_abs", "sharp", "steps")

    def __init__(self, n: int, values_deg) -> None:
        self.values = np.zeros((n, len(self.NAMES)))
        self.values_deg = np.asarray(values_deg, dtype=float)

    def add(self, info: dict, actions: np.ndarray, active: np.ndarray | None = None) -> None:
        """Add one step of every drone (or of the ``active`` ones) from the env's ``info``."""
        command = self.values_deg[np.asarray(actions)]
        v = self.values if active is None else self.values[active]
        pick = slice(None) if active is None else active
        roll = np.abs(info["roll_deg"][pick])
        v[:, 0] += roll
        v[:, 1] = np.maximum(v[:, 1], roll)
        v[:, 2] += info["pitch_deg"][pick]
        v[:, 3] += np.abs(info["yaw_deg"][pick])
        v[:, 4] += np.abs(command[pick])
        v[:, 5] += sharp(command[pick], self.values_deg)
        v[:, 6] += 1
        if active is not None:
            self.values[active] = v

    def row(self, i: int) -> dict[str, float]:
        """Drone ``i``'s episode so far as :data:`COLUMNS`."""
        v = self.values[i]
        n = max(v[6], 1.0)
        return dict(
            zip(COLUMNS, (v[0] / n, v[1], v[2] / n, v[3] / n, v[4] / n, v[5] / n), strict=True)
        )

    def clear(self, i: int) -> None:
        self.values[i] = 0.0
