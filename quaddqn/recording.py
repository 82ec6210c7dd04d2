"""Episode recordings: what ``quaddqn replay`` draws, saved as plain ``.npz`` files.

A recording holds the episode's scene (obstacles at time 0 and their movers), goal (and its
radius) and checkpoints, the action set's name, the camera's horizontal field of view, and per
step the drone's position, yaw, attitude quaternion (body to world, w x y z), depth frame
(metres, float16), action and reward. Files load with ``allow_pickle=False``: a recording from a
stranger is data, never code.

Format versions: 2 added ``quats``, ``goal_radius_m``, ``action_set`` and ``hfov_deg``. A
version 1 file still loads: its attitude is taken level at the recorded yaw
(:attr:`Recording.attitude_recorded` is then false), its goal radius 0, its action set unknown
("") and its field of view 90 deg.
"""

from __future__ import annotations

import math
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from quaddqn.errors import QuaddqnError
from quaddqn.files import atomic_write
from quaddqn.sim.scene import Scene

RECORDING_VERSION = 2


@dataclass
class Recording:
    """One episode of one drone (see the module docstring); arrays grow with :meth:`add`."""

    scene: Scene
    goal: np.ndarray | None
    checkpoints: np.ndarray
    control_period_s: float
    max_range_m: float
    zone: str = ""
    goal_radius_m: float = 0.0
    action_set: str = ""
    hfov_deg: float = 90.0
    attitude_recorded: bool = True
    positions: list = field(default_factory=list)
    yaws: list = field(default_factory=list)
    quats: list = field(default_factory=list)
    depths: list = field(default_factory=list)
    actions: list = field(default_factory=list)
    rewards: list = field(default_factory=list)
    end_reason: str = ""

    def add(
        self,
        position: np.ndarray,
        yaw_rad: float,
        depth_m: np.ndarray,
        action: int,
        reward: float,
        quat: np.ndarray | None = None,
    ) -> None:
        """Append one step (``action`` -1 and ``reward`` 0 for the first frame); ``quat`` the
        attitude (w, x, y, z), level at ``yaw_rad`` where it is not given."""
        self.positions.append(np.asarray(position, dtype=np.float64).copy())
        self.yaws.append(float(yaw_rad))
        self.quats.append(
            level_quat(yaw_rad) if quat is None else np.asarray(quat, dtype=np.float64).copy()
        )
        self.depths.append(np.asarray(depth_m, dtype=np.float16))
        self.actions.append(int(action))
        self.rewards.append(float(reward))

    def __len__(self) -> int:
        return len(self.positions)

    def save(self, path: Path) -> Path:
        """Write the recording to ``path`` (``.npz``) atomically."""
        path = Path(path)
        arrays = {
            "version": np.array(RECORDING_VERSION),
            "bounds": self.scene.bounds,
            "boxes": self.scene.boxes,
            "cylinders": self.scene.cylinders,
            "movers": self.scene.movers,
            "goal": np.zeros(0) if self.goal is None else np.asarray(self.goal),
            "checkpoints": self.checkpoints,
            "control_period_s": np.array(self.control_period_s),
            "max_range_m": np.array(self.max_range_m),
            "zone": np.array(self.zone),
            "goal_radius_m": np.array(self.goal_radius_m),
            "action_set": np.array(self.action_set),
            "hfov_deg": np.array(self.hfov_deg),
            "end_reason": np.array(self.end_reason),
            "positions": np.array(self.positions),
            "yaws": np.array(self.yaws),
            "quats": np.array(self.quats).reshape(len(self.quats), 4),
            "depths": np.array(self.depths),
            "actions": np.array(self.actions),
            "rewards": np.array(self.rewards),
        }
        with atomic_write(path) as handle:
            np.savez_compressed(handle, **arrays)
        return path

    @classmethod
    def load(cls, path: Path) -> Recording:
        """Read a recording written by :meth:`save`."""
        path = Path(path)
        try:
            with np.load(path, allow_pickle=False) as data:
                version = int(data["version"])
                if version > RECORDING_VERSION:
                    raise QuaddqnError(
                        f"{path}: recording version {version} is newer than this "
                        f"quaddqn reads ({RECORDING_VERSION})"
                    )
                _check_arrays(path, data)
                goal = data["goal"]
                rec = cls(
                    scene=Scene(data["bounds"], data["boxes"], data["cylinders"], data["movers"]),
                    goal=goal if goal.size else None,
                    checkpoints=data["checkpoints"],
                    control_period_s=float(data["control_period_s"]),
                    max_range_m=float(data["max_range_m"]),
                    zone=str(data["zone"]),
                    end_reason=str(data["end_reason"]),
                )
                rec.positions = list(data["positions"])
                rec.yaws = list(data["yaws"])
                if version >= 2:
                    rec.goal_radius_m = float(data["goal_radius_m"])
                    rec.action_set = str(data["action_set"])
                    rec.hfov_deg = float(data["hfov_deg"])
                    rec.quats = list(data["quats"])
                else:
                    rec.attitude_recorded = False
                    rec.quats = [level_quat(yaw) for yaw in rec.yaws]
                rec.depths = list(data["depths"])
                rec.actions = list(data["actions"])
                rec.rewards = list(data["rewards"])
        except QuaddqnError:
            raise
        except FileNotFoundError:
            raise QuaddqnError(f"{path}: no such recording") from None
        except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile) as exc:
            raise QuaddqnError(f"{path}: not a quaddqn recording ({exc})") from None
        return rec


def level_quat(yaw_rad: float) -> np.ndarray:
    """The attitude quaternion (w, x, y, z) of a level body at ``yaw_rad`` about +z."""
    half = 0.5 * float(yaw_rad)
    return np.array([math.cos(half), 0.0, 0.0, math.sin(half)])


def _check_arrays(path: Path, data) -> None:
    """Raise QuaddqnError naming the first per-step array or setting of an ``.npz`` that does
    not fit the others (a file not written by :meth:`Recording.save`, or damaged)."""
    positions = data["positions"]
    n = len(positions) if positions.ndim else 0
    expected = {"positions": (n, 3), "yaws": (n,), "actions": (n,), "rewards": (n,)}
    if int(data["version"]) >= 2:
        expected["quats"] = (n, 4)
    for key, shape in expected.items():
        if data[key].shape != shape:
            raise QuaddqnError(f"{path}: {key}: shape {data[key].shape}, expected {shape}")
    depths = data["depths"]
    if depths.ndim != 3 or len(depths) != n:
        raise QuaddqnError(f"{path}: depths: shape {depths.shape}, expected ({n}, H, W)")
    for key in ("control_period_s", "max_range_m"):
        value = float(data[key])
        if not (math.isfinite(value) and value > 0):
            raise QuaddqnError(f"{path}: {key}: must be a finite number > 0, got {value}")
    if int(data["version"]) >= 2:
        value = float(data["goal_radius_m"])
        if not (math.isfinite(value) and value >= 0):
            raise QuaddqnError(f"{path}: goal_radius_m: must be a finite number >= 0, got {value}")
        value = float(data["hfov_deg"])
        if not 0 < value < 180:
            raise QuaddqnError(f"{path}: hfov_deg: must be in (0, 180), got {value}")
