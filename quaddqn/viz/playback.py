"""``quaddqn replay``: draw a recorded episode to a GIF or MP4."""

from __future__ import annotations

from pathlib import Path

import imageio.v2 as imageio
import numpy as np

from quaddqn.errors import QuaddqnError
from quaddqn.recording import Recording
from quaddqn.viz.views import EpisodeView

VIDEO_SUFFIXES = (".gif", ".mp4")


def check_video_path(out: Path) -> Path:
    """``out`` if its suffix is a video format this tool writes, else a clear error."""
    out = Path(out)
    if out.suffix.lower() not in VIDEO_SUFFIXES:
        raise QuaddqnError(f"{out}: --out: must end in .gif, .mp4 or .html")
    return out


def write_video(recording: Recording, out: Path, action_labels: list[str] | None = None) -> int:
    """Draw every step of ``recording`` into ``out`` (.gif or .mp4); returns the frame count."""
    out = check_video_path(out)
    if len(recording) == 0:
        raise QuaddqnError(f"{out}: the recording has no steps")
    first_depth = np.asarray(recording.depths[0], dtype=np.float32)
    view = EpisodeView(
        recording.scene,
        recording.goal,
        recording.checkpoints,
        recording.max_range_m,
        first_depth.shape,
    )
    positions = np.array(recording.positions)
    fps = 1.0 / recording.control_period_s
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(f".{out.stem}.tmp{out.suffix}")
    total = 0.0
    try:
        if out.suffix.lower() == ".gif":
            writer = imageio.get_writer(tmp, mode="I", duration=1000.0 / fps, loop=0)
        else:
            writer = imageio.get_writer(tmp, fps=fps, codec="libx264", macro_block_size=1)
        with writer:
            for t in range(len(recording)):
                total += recording.rewards[t]
                action = recording.actions[t]
                label = (
                    "-" if action < 0 else (action_labels[action] if action_labels else str(action))
                )
                time_s = t * recording.control_period_s
                caption = (
                    f"{recording.zone}  step {t:4d}  t {time_s:5.1f} s  action {label:>9}"
                    f"  reward {recording.rewards[t]:+6.2f}  return {total:+7.1f}"
                )
                if t == len(recording) - 1 and recording.end_reason:
                    caption += f"  [{recording.end_reason}]"
                frame = view.frame(
                    positions[: t + 1],
                    recording.yaws[t],
                    np.asarray(recording.depths[t], dtype=np.float32),
                    recording.scene.at_time(time_s),
                    caption,
                )
                writer.append_data(frame)
        tmp.replace(out)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        raise QuaddqnError(f"{out}: cannot write: {exc}") from None
    finally:
        view.close()
    return len(recording)
