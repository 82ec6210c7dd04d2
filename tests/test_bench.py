"""Smoke tests of ``quaddqn bench env`` and ``bench train``: their figures and JSON keys (the
figures themselves are throughputs of a shared machine, never asserted)."""

from __future__ import annotations

import json

import pytest
from click.testing import CliRunner

from quaddqn.cli import main

ENV_KEYS = ["steps_per_s", "single_steps_per_s", "batched_steps_per_s", "drones", "threads"]
TRAIN_KEYS = ["steps_per_s", "update_ms", "sample_ms", "act_ms", "env_step_ms"]


def test_bench_env_reports_its_figures():
    from quaddqn.bench.env import run

    result = run(drones=2, seconds=0.03)
    assert all(key in result for key in ENV_KEYS)
    assert result["drones"] == 2 and result["threads"] >= 1
    assert result["steps_per_s"] == result["batched_steps_per_s"] > 0
    assert result["single_steps_per_s"] > 0
    assert result["substeps_per_step"] == 100  # 0.2 s at 500 Hz


def test_bench_env_command_writes_json(tmp_path):
    out = tmp_path / "env.json"
    result = CliRunner().invoke(
        main, ["bench", "env", "--drones", "2", "--seconds", "0.03", "--json", str(out)]
    )
    assert result.exit_code == 0, result.output
    figures = json.loads(out.read_text())
    assert all(key in figures for key in ENV_KEYS) and figures["zone"] == "D"
    assert "steps_per_s: " in result.output


def test_bench_env_refuses_no_drones():
    result = CliRunner().invoke(main, ["bench", "env", "--drones", "0"])
    assert result.exit_code == 2


def test_bench_train_times_learning_steps(tmp_path):
    from quaddqn.bench.train import measure, prepare, summarise

    small = {"learning_starts": 40, "buffer_size": 400, "batch_size": 4}
    trainer = prepare(tmp_path, "wobbles", "A", dqn=small, warmup_steps=8)
    assert trainer.global_step > 48
    m = measure(trainer, 16)
    assert m["env_steps"] == 16 and m["updates"] == 4  # one gradient step per 4 env steps
    figures = summarise(trainer, m)
    assert all(figures[key] > 0 for key in TRAIN_KEYS)
    shares = [figures[f"{key}_pct"] for key in ("act", "env", "sample", "update", "other")]
    assert sum(shares) == pytest.approx(100.0)
    assert type(trainer.learner).update is trainer.learner.update.__func__  # unwrapped again


@pytest.mark.slow
def test_bench_train_command_writes_json(tmp_path):
    out = tmp_path / "train.json"
    result = CliRunner().invoke(main, ["bench", "train", "--steps", "8", "--json", str(out)])
    assert result.exit_code == 0, result.output
    figures = json.loads(out.read_text())
    assert all(key in figures for key in [*TRAIN_KEYS, "threads", "torch_threads"])
