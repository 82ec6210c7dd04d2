"""Episode statistics: one definition for training's metrics and for eval."""

from __future__ import annotations

import numpy as np
import pytest

from quaddqn.episodes import COLUMNS, EpisodeStats, sharp


def test_sharp_commands_are_the_largest_of_the_action_set():
    values = (-40.0, -20.0, 0.0, 20.0, 40.0)
    assert sharp(np.array(values), values).tolist() == [True, False, False, False, True]


def test_the_sums_give_the_paper_s_figures():
    stats = EpisodeStats(2, (-15.0, 0.0, 15.0))
    steps = [
        ({"roll_deg": np.array([-10.0, 1.0]), "pitch_deg": np.array([2.0, 0.0]),
          "yaw_deg": np.array([-30.0, 5.0])}, np.array([0, 1])),
        ({"roll_deg": np.array([4.0, -3.0]), "pitch_deg": np.array([-1.0, 0.0]),
          "yaw_deg": np.array([10.0, 5.0])}, np.array([2, 2])),
    ]  # fmt: skip
    for info, actions in steps:
        stats.add(info, actions)
    row = stats.row(0)
    assert list(row) == list(COLUMNS)
    assert row == pytest.approx(
        {
            "roll_mean_abs_deg": 7.0,
            "roll_max_abs_deg": 10.0,
            "pitch_mean_deg": 0.5,
            "yaw_mean_abs_deg": 20.0,
            "yaw_rate_mean_abs_deg_s": 15.0,
            "sharp_share": 1.0,
        }
    )
    assert stats.row(1)["sharp_share"] == 0.5
    stats.add(steps[0][0], steps[0][1], active=np.array([False, True]))
    assert stats.values[0, 6] == 2 and stats.values[1, 6] == 3
    stats.clear(0)
    assert stats.row(0)["roll_max_abs_deg"] == 0.0


def test_train_and_eval_name_the_columns_alike():
    from quaddqn.env import NavConfig
    from quaddqn.evaluate import run_episodes
    from quaddqn.runfiles import METRIC_COLUMNS

    assert set(COLUMNS) <= set(METRIC_COLUMNS)
    config = NavConfig(zone="A", max_steps=5)
    straight = 2  # yaw5: 0 deg/s
    rows = run_episodes(config, lambda obs: np.full(len(obs["depth"]), straight), 2, num_envs=2)
    assert all(set(COLUMNS) <= set(row) for row in rows)
    assert all(row["sharp_share"] == 0.0 for row in rows)  # 0 deg/s is never sharp
