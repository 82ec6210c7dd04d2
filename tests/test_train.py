"""Training runs: exact resume, the run folder, and train -> eval -> replay -> plot from the CLI."""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch
from click.testing import CliRunner
from conftest import metric_rows as _metrics
from conftest import tiny_config, with_run

from quaddqn.checkpoint import load_checkpoint
from quaddqn.cli import main
from quaddqn.runconfig import TrainConfig
from quaddqn.train import Trainer, resume


def _dqn_keys(config, **dqn):
    return replace(config, dqn=replace(config.dqn, **dqn))


@pytest.mark.parametrize(
    ("average", "priority"), [(0.0, 0.0), (0.9, 0.0), (0.0, 0.6)]
)  # the policy: the online net, its average; a prioritized replay
def test_resumed_run_matches_an_uninterrupted_one(tmp_path, average, priority):
    def config(steps):
        return _dqn_keys(tiny_config(steps, policy_average=average), priority_alpha=priority)

    straight = Trainer(config(320), tmp_path / "straight", seed=3)
    straight.start()
    straight.run(progress=False)
    if priority:  # the priorities moved off the new transitions' one value
        assert len(np.unique(straight.memory.priorities)) > 10

    first = Trainer(config(160), tmp_path / "split", seed=3)
    first.start()
    first.run(progress=False)
    second = resume(tmp_path / "split", steps=320)
    assert second.global_step == 160
    second.run(progress=False)

    assert straight.learner.updates == second.learner.updates > 0
    for a, b in [
        (straight.learner.online.state_dict(), second.learner.online.state_dict()),
        (straight.learner.policy_state_dict(), second.learner.policy_state_dict()),
    ]:
        for key in a:
            torch.testing.assert_close(a[key], b[key], rtol=0, atol=0)
    assert _metrics(tmp_path / "straight" / "metrics.csv") == _metrics(
        tmp_path / "split" / "metrics.csv"
    )
    np.testing.assert_array_equal(straight.env.sim.state, second.env.sim.state)
    for name in ("metrics.csv", "validation.csv"):  # one line ending, appends and resume alike
        assert b"\r" not in (tmp_path / "split" / name).read_bytes()


def test_resume_gives_an_older_run_s_csv_files_one_line_ending(tmp_path):
    first = Trainer(tiny_config(160), tmp_path / "run", seed=3)
    first.start()
    first.run(progress=False)
    metrics = tmp_path / "run" / "metrics.csv"
    lines = metrics.read_text().splitlines()
    # What runs written before the fix hold: a \n header, \r\n rows.
    metrics.write_bytes((lines[0] + "\n" + "".join(x + "\r\n" for x in lines[1:])).encode())
    resume(tmp_path / "run", steps=240).run(progress=False)
    data = metrics.read_bytes()
    assert b"\r" not in data and data.decode().splitlines()[: len(lines)] == lines


def test_run_folder_holds_config_metrics_checkpoints_and_tensorboard(tmp_path):
    trainer = Trainer(tiny_config(200), tmp_path / "run", seed=0)
    trainer.start()
    trainer.run(progress=False)
    run = tmp_path / "run"
    assert (
        TrainConfig.from_dict(__import__("tomllib").loads((run / "config.toml").read_text()))
        == trainer.config
    )
    rows = _metrics(run / "metrics.csv")
    assert len(rows) == trainer.episodes > 0
    assert {"return", "success", "roll_max_abs_deg", "sharp_share"} <= set(rows[0])
    policy = load_checkpoint(run / "latest.pt", required=("model", "config"))
    assert policy["kind"] == "quaddqn-policy"
    assert list((run / "tb").iterdir())
    assert not list(run.glob(".*.tmp"))


def test_bad_config_file_names_the_key(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[dqn]\nlearning_rate = 0.1\n")
    result = CliRunner().invoke(
        main, ["train", "--config", str(bad), "--run-dir", str(tmp_path / "r")]
    )
    assert result.exit_code == 2
    assert "bad.toml" in result.output and "learning_rate" in result.output
    assert not (tmp_path / "r").exists()


def test_train_eval_replay_plot_from_the_cli(tmp_path):
    config = tmp_path / "tiny.toml"
    config.write_text(
        "[env]\nmax_steps = 30\n[dqn]\nbuffer_size = 1000\nlearning_starts = 32\n"
        "batch_size = 8\nhidden = 32\nprecision = 'fp32'\n[run]\nnum_envs = 2\nthreads = 1\n"
    )
    run = tmp_path / "run"
    runner = CliRunner()
    result = runner.invoke(
        main,
        [
            "train",
            "--arena",
            "wobbles",
            "--zone",
            "A",
            "--steps",
            "120",
            "--config",
            str(config),
            "--run-dir",
            str(run),
            "--quiet",
        ],
    )
    assert result.exit_code == 0, result.output
    assert "finished:" in result.output
    picked = load_checkpoint(run / "best.pt")["episodes"]  # the last network's validation
    assert f"best.pt: the network of episode {picked}; validation success" in result.output
    out_json = tmp_path / "eval.json"
    result = runner.invoke(
        main,
        [
            "eval",
            str(run / "latest.pt"),
            "--episodes",
            "3",
            "--json",
            str(out_json),
            "--record",
            str(tmp_path / "rec"),
        ],
    )
    assert result.exit_code == 0, result.output
    summary = json.loads(out_json.read_text())
    for key in (
        "episodes",
        "success_rate",
        "collision_rate",
        "timeout_rate",
        "mean_return",
        "mean_length",
        "mean_path_ratio",
    ):
        assert key in summary
    assert summary["episodes"] == 3
    gif = tmp_path / "ep.gif"
    result = runner.invoke(
        main, ["replay", str(tmp_path / "rec" / "episode_0000.npz"), "--out", str(gif)]
    )
    assert result.exit_code == 0, result.output
    assert gif.read_bytes()[:3] == b"GIF"
    mp4 = tmp_path / "ep.mp4"
    result = runner.invoke(main, ["replay", str(run / "latest.pt"), "--out", str(mp4)])
    assert result.exit_code == 0, result.output
    assert mp4.stat().st_size > 1000
    result = runner.invoke(main, ["plot", str(run), "--out", str(tmp_path / "plots")])
    assert result.exit_code == 0, result.output
    assert (tmp_path / "plots" / "roll.png").is_file()


def test_eval_of_a_baseline_writes_the_json_keys(tmp_path):
    out = tmp_path / "reactive.json"
    result = CliRunner().invoke(
        main,
        [
            "eval",
            "--policy",
            "reactive",
            "--arena",
            "wobbles",
            "--zone",
            "C",
            "--episodes",
            "2",
            "--json",
            str(out),
        ],
    )
    assert result.exit_code == 0, result.output
    summary = json.loads(out.read_text())
    assert summary["episodes"] == 2 and len(summary["rows"]) == 2


def test_ctrl_c_saves_and_resume_continues(tmp_path):
    run = tmp_path / "run"
    config = tmp_path / "tiny.toml"
    config.write_text(
        "[env]\nmax_steps = 30\n[dqn]\nbuffer_size = 1000\nlearning_starts = 32\n"
        "batch_size = 8\nhidden = 32\nprecision = 'fp32'\n[run]\nnum_envs = 2\n"
        "threads = 1\n"
    )
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "quaddqn.cli",
            "train",
            "--zone",
            "A",
            "--steps",
            "1000000",
            "--config",
            str(config),
            "--run-dir",
            str(run),
            "--quiet",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, "OMP_NUM_THREADS": "1"},
    )
    deadline = time.time() + 120
    metrics = run / "metrics.csv"
    while time.time() < deadline and not (
        metrics.exists() and len(metrics.read_text().splitlines()) > 2
    ):
        time.sleep(0.2)
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    assert "Traceback" not in err
    assert "continue with: quaddqn train --resume" in out
    saved = load_checkpoint(run / "resume.pt", required=("counters",))
    assert saved["counters"]["global_step"] > 0
    trainer = resume(run, steps=saved["counters"]["global_step"] + 10)
    summary = trainer.run(progress=False)
    assert summary["global_step"] >= saved["counters"]["global_step"] + 10


@pytest.mark.parametrize("flags", [["--resume", "nowhere"], ["--init", "missing.pt"]])
def test_missing_paths_are_one_line_errors(flags, tmp_path):
    result = CliRunner().invoke(
        main,
        ["train", *flags, "--run-dir", str(tmp_path / "r")]
        if flags[0] == "--init"
        else ["train", *flags],
    )
    assert result.exit_code == 2
    assert len(result.output.strip().splitlines()) == 1


@pytest.mark.parametrize(
    "content",
    [
        b"\xff\xfe garbage",
        b"episode,return\n1,2\n",
        b"",
        b"episode,return,length,success,collision\n0,1.5,10,0,1\n1,abc,10,0,1\n",
    ],
)
def test_plot_refuses_a_broken_metrics_file_in_one_line(tmp_path, content):
    (tmp_path / "metrics.csv").write_bytes(content)
    result = CliRunner().invoke(main, ["plot", str(tmp_path)])
    assert result.exit_code == 2, result.output
    assert len(result.output.strip().splitlines()) == 1
    assert "metrics.csv" in result.output


@pytest.mark.parametrize("table", ["env", "dqn"])
def test_the_frame_stack_is_the_env_s_and_an_older_dqn_key_moves_there(tmp_path, table):
    import tomllib

    config = tmp_path / "stack.toml"
    config.write_text(f"[{table}]\nframe_stack = 3\n")
    run = tmp_path / "run"
    args = ["train", "--zone", "A", "--steps", "4", "--num-envs", "1", "--quiet"]
    result = CliRunner().invoke(main, [*args, "--config", str(config), "--run-dir", str(run)])
    assert result.exit_code == 0, result.output
    resolved = tomllib.loads((run / "config.toml").read_text())
    assert resolved["env"]["frame_stack"] == 3 and "frame_stack" not in resolved["dqn"]
    policy = load_checkpoint(run / "latest.pt")
    assert policy["model"]["trunk.0.weight"].shape[1] == 3  # the observation's frames
    clash = tmp_path / "clash.toml"
    clash.write_text("[env]\nframe_stack = 3\n[dqn]\nframe_stack = 2\n")
    result = CliRunner().invoke(main, [*args, "--config", str(clash), "--run-dir", str(run / "x")])
    assert result.exit_code == 2 and "frame_stack" in result.output


def test_init_starts_from_the_checkpoint_and_explores_from_a_lower_epsilon(tmp_path):
    config = tmp_path / "tiny.toml"
    config.write_text(
        "[env]\nmax_steps = 20\n[dqn]\nbuffer_size = 500\nlearning_starts = 16\n"
        "batch_size = 8\nhidden = 32\nprecision = 'fp32'\n[run]\nnum_envs = 2\n"
    )
    runner = CliRunner()
    first = tmp_path / "first"
    result = runner.invoke(
        main,
        [
            "train",
            "--zone",
            "A",
            "--steps",
            "40",
            "--config",
            str(config),
            "--run-dir",
            str(first),
            "--quiet",
        ],
    )
    assert result.exit_code == 0, result.output
    second = tmp_path / "second"
    result = runner.invoke(
        main,
        [
            "train",
            "--zone",
            "B",
            "--steps",
            "4",
            "--config",
            str(config),
            "--init",
            str(first / "latest.pt"),
            "--run-dir",
            str(second),
            "--quiet",
        ],
    )
    assert result.exit_code == 0, result.output
    import tomllib

    resolved = tomllib.loads((second / "config.toml").read_text())
    assert resolved["dqn"]["eps_start"] == 0.3
    pretrained = load_checkpoint(first / "latest.pt")["model"]
    started = load_checkpoint(second / "latest.pt")["model"]
    for key in pretrained:  # 4 steps, no update yet: the weights are the pretrained ones
        torch.testing.assert_close(pretrained[key], started[key], rtol=0, atol=0)


@pytest.mark.parametrize("average", [0.0, 0.9])  # the policy: the online net, its average
def test_validation_picks_best_pt_on_its_own_seeds_and_leaves_training_alone(tmp_path, average):
    from quaddqn.agent import load_policy
    from quaddqn.evaluate import run_episodes, summarise
    from quaddqn.seeds import validation_seed

    config = tiny_config(400, policy_average=average)
    plain = Trainer(with_run(config, validate_every=0), tmp_path / "plain", seed=5)
    plain.start()
    plain.run(progress=False)
    checked = Trainer(
        with_run(config, validate_every=4, validate_episodes=6), tmp_path / "val", seed=5
    )
    checked.start()
    checked.run(progress=False)

    # Validation flies its own env: training is bit for bit the same without it.
    a, b = plain.learner.online.state_dict(), checked.learner.online.state_dict()
    for key in a:
        torch.testing.assert_close(a[key], b[key], rtol=0, atol=0)
    assert _metrics(tmp_path / "plain" / "metrics.csv") == _metrics(
        tmp_path / "val" / "metrics.csv"
    )

    with open(tmp_path / "val" / "validation.csv", newline="") as handle:
        rows = list(csv.DictReader(handle))
    episodes = [int(r["episode"]) for r in rows]
    assert episodes == sorted(episodes) and episodes[-1] == checked.episodes
    assert len(rows) == len({e // 4 for e in episodes[:-1]}) + 1 >= 3
    scores = [float(r["score"]) for r in rows]
    best_row = max(i for i, s in enumerate(scores) if s == max(scores))
    assert int(rows[best_row]["best"]) == 1
    best = load_checkpoint(tmp_path / "val" / "best.pt")
    assert best["episodes"] == int(rows[best_row]["episode"])
    # An independent re-run of best.pt on the validation seeds gives the recorded success rate.
    config, act = load_policy(tmp_path / "val" / "best.pt")
    again = summarise(run_episodes(config, act, 6, num_envs=3, reset_seed=validation_seed))
    assert again["success_rate"] == float(rows[best_row]["success_rate"])
    assert again["collision_rate"] == best["validation"]["collision_rate"]
    # latest.pt holds the policy: the average of the online weights when averaging is on.
    latest = load_checkpoint(tmp_path / "val" / "latest.pt")["model"]
    online = checked.learner.online.state_dict()
    for key, value in checked.learner.policy_state_dict().items():
        torch.testing.assert_close(latest[key], value, rtol=0, atol=0)
        assert torch.equal(latest[key], online[key]) == (average == 0)


def test_validation_seeds_lie_apart_from_evaluation_seeds():
    from quaddqn.seeds import (
        EVAL_SEED_BASE,
        EVAL_SEED_STRIDE,
        EVAL_SEEDS,
        eval_seed,
        validation_seed,
    )

    highest_eval = eval_seed(EVAL_SEEDS - 1, EVAL_SEED_STRIDE - 1)
    assert EVAL_SEED_BASE <= eval_seed(0, 0) < highest_eval < validation_seed(0)
    assert eval_seed(1, 0) == eval_seed(0, EVAL_SEED_STRIDE)  # seed s owns a stride each
    result = CliRunner().invoke(main, ["eval", "--policy", "random", "--seed", str(EVAL_SEEDS)])
    assert result.exit_code == 2 and "--seed" in result.output


def test_resume_drops_validation_rows_written_after_the_checkpoint(tmp_path):
    config = with_run(tiny_config(200), validate_every=3, validate_episodes=2)
    first = Trainer(config, tmp_path / "run", seed=1)
    first.start()
    first.run(progress=False)
    path = tmp_path / "run" / "validation.csv"
    kept = path.read_text()
    with open(path, "a") as out:  # a row that a killed run wrote after its last checkpoint
        out.write(f"{first.episodes + 2},999,1.0,0.0,0.0,1.0,10,1.0,1\n")
    again = resume(tmp_path / "run")
    assert path.read_text() == kept
    assert again.selector.validated_at == first.episodes
    assert again.selector.best_score == first.selector.best_score


def test_the_trainer_keeps_torch_on_the_threads_it_asked_for(tmp_path):
    code = (
        "import torch\n"
        "from quaddqn.train import Trainer\nfrom quaddqn.runconfig import TrainConfig, RunConfig\n"
        "from quaddqn.env import NavConfig\n"
        "config = TrainConfig(env=NavConfig(zone='A', max_steps=20),\n"
        "                     run=RunConfig(num_envs=2, episodes=1, threads=1))\n"
        f"trainer = Trainer(config, {str(tmp_path / 'run')!r})\n"
        "trainer.start()\n"
        "trainer.step()\n"
        "print(torch.get_num_threads())\n"
    )
    env = {k: v for k, v in os.environ.items() if k not in ("OMP_NUM_THREADS",)}
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True
    )
    assert out.stdout.strip().splitlines()[-1] == "1"


def test_plot_draws_validations_and_refuses_a_broken_validation_file(tmp_path):
    from quaddqn.runfiles import METRIC_COLUMNS
    from quaddqn.viz.plots import read_validation

    rows = [",".join(str(e) if c == "episode" else "1" for c in METRIC_COLUMNS) for e in (0, 1)]
    (tmp_path / "metrics.csv").write_text("\n".join([",".join(METRIC_COLUMNS), *rows]) + "\n")
    (tmp_path / "validation.csv").write_text(
        "episode,global_step,success_rate,collision_rate\n1,30,0.5,0.25\n"
    )
    np.testing.assert_array_equal(
        read_validation(tmp_path / "validation.csv")["success_rate"], [0.5]
    )
    result = CliRunner().invoke(main, ["plot", str(tmp_path)])
    assert result.exit_code == 0, result.output
    assert (tmp_path / "plots" / "success.png").stat().st_size > 1000
    (tmp_path / "validation.csv").write_text("episode,success_rate\n1,abc\n")
    result = CliRunner().invoke(main, ["plot", str(tmp_path)])
    assert result.exit_code == 2, result.output
    assert len(result.output.strip().splitlines()) == 1 and "validation.csv" in result.output


def test_truncation_drops_a_row_a_kill_left_half_written(tmp_path):
    from quaddqn.runfiles import VALIDATION_COLUMNS
    from quaddqn.runfiles import truncate_rows as _truncate_csv

    path = tmp_path / "validation.csv"
    whole = ",".join(VALIDATION_COLUMNS) + "\n" + "50,900,0.5,0.5,0.0,1.0,10,0.5,1\n"
    path.write_text(whole + "100,1800,0.7\n" + "4")  # a cut row, then a cut episode number
    _truncate_csv(path, VALIDATION_COLUMNS, 100)
    assert path.read_text() == whole


def test_the_speed_choices_learn_what_the_plain_learner_learns(tmp_path):
    # The layout (channels-last convolutions, the first on space-to-depth frames) and the
    # thread count are speed choices made per machine: a short run's losses with them equal,
    # to float32 rounding, those of the plain NCHW learner on one thread.
    from dataclasses import replace

    losses = {}
    for name, channels_last, threads in (("plain", False, 1), ("fast", True, 2)):
        config = tiny_config(160)
        config = replace(
            config,
            dqn=replace(config.dqn, precision="fp32", channels_last=channels_last),
            run=replace(config.run, threads=threads),
        )
        trainer = Trainer(config, tmp_path / name, seed=1)
        trainer.start()
        update, record = trainer.learner.update, []

        def logged(batch, update=update, record=record):
            out = update(batch)
            record.append(out["td_loss"])
            return out

        trainer.learner.update = logged
        trainer.run(progress=False)
        losses[name] = record
    assert len(losses["plain"]) == len(losses["fast"]) >= 20
    np.testing.assert_allclose(losses["fast"], losses["plain"], rtol=1e-4)


def test_a_short_training_s_numbers_stay_put(tmp_path):
    # tests/data/pinned_run.json: the same run (zones A,B, 240 env steps, fp32, one thread) as
    # the trainer wrote it before the trainer, config and episode statistics were reorganised;
    # the reorganisation changed no number (bit for bit on the CPU that wrote the file).
    pinned = json.loads((Path(__file__).parent / "data" / "pinned_run.json").read_text())
    dqn = {"buffer_size": 2000, "learning_starts": 64, "train_freq": 4, "batch_size": 8,
           "target_update_interval": 50, "eps_decay_steps": 300, "hidden": 32,
           "channels_last": True, "precision": "fp32"}  # fmt: skip
    run = {"num_envs": 2, "episodes": 0, "steps": 240, "threads": 1, "validate_every": 4,
           "validate_episodes": 4}  # fmt: skip
    config = TrainConfig.from_dict(
        {"env": {"zone": "A,B", "max_steps": 40}, "dqn": dqn, "run": run}
    )
    trainer = Trainer(config, tmp_path / "run", seed=5)
    trainer.start()
    losses, update = [], trainer.learner.update
    trainer.learner.update = lambda batch: (out := update(batch), losses.append(out["td_loss"]))[0]
    trainer.run(progress=False)
    rows = _metrics(tmp_path / "run" / "metrics.csv")
    assert len(rows) == len(pinned["metrics"])
    for row, want in zip(rows, pinned["metrics"], strict=True):
        for key, value in want.items():
            try:
                assert float(row[key]) == pytest.approx(float(value), rel=1e-5, abs=1e-9), key
            except ValueError:
                assert row[key] == value, key
    np.testing.assert_allclose(losses, pinned["losses"], rtol=1e-3)
    with open(tmp_path / "run" / "validation.csv", newline="") as handle:
        validations = list(csv.DictReader(handle))
    assert [v["episode"] for v in validations] == [v["episode"] for v in pinned["validation"]]
    for got, want in zip(validations, pinned["validation"], strict=True):
        assert float(got["success_rate"]) == float(want["success_rate"])


@pytest.mark.parametrize(
    ("table", "key", "value", "rule"),
    [
        ("env", "frame_stack", 0, "must be >= 1, got 0"),
        ("dqn", "gamma", 1.5, "must be in [0, 1], got 1.5"),
        ("dqn", "precision", "fp16", "must be auto, fp32 or bf16, got 'fp16'"),
        ("dqn", "priority_alpha", 1.5, "must be in [0, 1], got 1.5"),
        ("run", "num_envs", 0, "must be >= 1, got 0"),
        ("run", "threads", -1, "must be >= 0 (0: every usable core), got -1"),
    ],
)
def test_every_table_refuses_a_value_out_of_range_the_same_way(table, key, value, rule):
    from quaddqn.errors import QuaddqnError

    with pytest.raises(QuaddqnError) as info:
        TrainConfig.from_dict({table: {key: value}}, source="my.toml")
    assert str(info.value) == f"my.toml: {table}.{key}: {rule}"


def test_a_prioritized_replay_refuses_zone_shares_in_one_line():
    from quaddqn.errors import QuaddqnError

    both = {"dqn": {"priority_alpha": 0.5, "balance_zones": True}}
    with pytest.raises(QuaddqnError) as info:
        TrainConfig.from_dict(both, source="my.toml")
    assert str(info.value).startswith("my.toml: dqn.priority_alpha: must be 0 with balance_zones")


def test_init_hands_the_q_values_on_to_another_action_set_of_the_same_mode(tmp_path):
    config = tmp_path / "tiny.toml"
    config.write_text(
        "[env]\nmax_steps = 20\n[dqn]\nbuffer_size = 500\nlearning_starts = 16\n"
        "batch_size = 8\nhidden = 32\nprecision = 'fp32'\n[run]\nnum_envs = 2\n"
    )
    runner = CliRunner()

    def train(run, steps, *more):
        args = ["train", "--zone", "A", "--steps", str(steps), "--config", str(config)]
        return runner.invoke(main, [*args, *more, "--run-dir", str(tmp_path / run), "--quiet"])

    result = train("yaw5", 40)
    assert result.exit_code == 0, result.output
    start = tmp_path / "yaw5" / "latest.pt"
    slow = tmp_path / "slow.toml"
    slow.write_text("[env]\naction_set = 'yaw5_slow'\n")
    result = train("slow", 4, "--config", str(slow), "--init", str(start))
    assert result.exit_code == 0, result.output
    pretrained = load_checkpoint(start)["model"]
    started = load_checkpoint(tmp_path / "slow" / "latest.pt")["model"]
    # Each yaw rate at half speed starts from the full-speed one's row; the rest is as it was.
    for key in ("head.weight", "head.bias"):
        assert started[key].shape[0] == 10
        torch.testing.assert_close(started[key], pretrained[key][[0, 1, 2, 3, 4] * 2])
    for key in pretrained.keys() - {"head.weight", "head.bias"}:
        torch.testing.assert_close(pretrained[key], started[key], rtol=0, atol=0)
    roll = tmp_path / "roll.toml"
    roll.write_text("[env]\naction_set = 'roll3'\n")
    result = train("roll", 4, "--config", str(roll), "--init", str(start))
    assert result.exit_code == 2
    assert str(start) in result.output and "env.action_set" in result.output
    assert "Traceback" not in result.output
