"""``quaddqn sweep``: trials on a local Ray train the run folders ``quaddqn train`` writes, a
killed sweep continues with ``--resume``, and a bad sweep file stops in one line."""

from __future__ import annotations

import contextlib
import csv
import json
import logging
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from click.testing import CliRunner
from conftest import tiny_config, toml_text

from quaddqn.cli import main
from quaddqn.sweepfile import load

#: metrics.csv's one wall-clock column; every other column is the same bit for bit.
CLOCK_COLUMNS = {"wall_s"}


def write_config(folder: Path, steps: int, checkpoint_interval: int = 10_000) -> Path:
    config = tiny_config(steps)
    path = folder / "tiny.toml"
    path.write_text(
        toml_text(
            config.env,
            config.dqn,
            num_envs=2,
            episodes=0,
            steps=steps,
            threads=1,
            checkpoint_interval=checkpoint_interval,
            best_window=5,
            validate_every=2,
            validate_episodes=4,
        )
    )
    return path


def write_sweep(folder: Path, seeds=(0, 1), extra: str = "") -> Path:
    path = folder / "grid.toml"
    path.write_text(
        f'[sweep]\nconfig = ["tiny.toml"]\nseeds = {list(seeds)}\ncurriculum = false\n'
        f"{extra}\n[eval]\nepisodes = 2\n"
    )
    return path


def deterministic(path: Path) -> list[dict]:
    """metrics.csv's rows without the wall-clock column."""
    with open(path, newline="") as handle:
        rows = list(csv.DictReader(handle))
    assert rows, f"{path}: no episodes"
    return [{k: v for k, v in row.items() if k not in CLOCK_COLUMNS} for row in rows]


def log_time(path: Path, text: str) -> str:
    """The time stamp of the first line of a trial's ``sweep.log`` that holds ``text``."""
    for line in path.read_text().splitlines():
        if text in line:
            return line[:19]
    raise AssertionError(f"{path}: no line with {text!r}")


def reference(folder: Path, config: Path, seed: int) -> Path:
    """``quaddqn train`` of ``config`` with ``seed``: its run folder."""
    run_dir = folder / f"train-seed{seed}"
    args = ["train", "--config", str(config), "--seed", str(seed), "--run-dir", str(run_dir)]
    result = CliRunner().invoke(main, [*args, "--no-curriculum", "--quiet"])
    assert result.exit_code == 0, result.output
    return run_dir


def assert_like_train(trial_dir: Path, train_dir: Path) -> None:
    assert deterministic(trial_dir / "metrics.csv") == deterministic(train_dir / "metrics.csv")
    assert (trial_dir / "validation.csv").read_bytes() == (
        train_dir / "validation.csv"
    ).read_bytes()
    assert (trial_dir / "config.toml").read_bytes() == (train_dir / "config.toml").read_bytes()


@pytest.fixture(scope="module")
def killed_sweep(tmp_path_factory):
    """A 2-trial sweep on a local Ray, one trial at a time, killed (SIGKILL, the sweep and its
    Ray) once the first trial has written a checkpoint, then continued with ``--resume`` two at
    a time: the first trial resumes from its checkpoint, the second runs from scratch,
    uninterrupted."""
    pytest.importorskip("ray.tune")
    folder = tmp_path_factory.mktemp("sweep")
    config = write_config(folder, steps=300, checkpoint_interval=50)
    sweep = write_sweep(folder)
    out = folder / "out"
    first = out / "runs" / "base-seed0"
    command = [sys.executable, "-m", "quaddqn.cli", "sweep", str(sweep), "--out", str(out)]
    process = subprocess.Popen(
        [*command, "--max-concurrent", "1"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )
    try:
        deadline = time.monotonic() + 90
        while not (first / "resume.pt").is_file() and process.poll() is None:
            assert time.monotonic() < deadline, "no trial checkpointed"
            time.sleep(0.05)
    finally:
        os.killpg(process.pid, signal.SIGKILL)  # the sweep and the Ray it started
        process.wait()
    killed = {"first_done": (first / "trial.json").exists(),
              "second_started": (out / "runs" / "base-seed1").exists()}  # fmt: skip
    # what Tune logs on restore about the trials (one warning each for those not started)
    tune_log = logging.getLogger("ray.tune.analysis.experiment_analysis")
    records: list[logging.LogRecord] = []
    handler = logging.Handler(logging.WARNING)
    handler.emit = records.append
    tune_log.addHandler(handler)
    try:
        result = CliRunner().invoke(
            main, ["sweep", str(sweep), "--out", str(out), "--resume", "--max-concurrent", "2"]
        )
    finally:
        tune_log.removeHandler(handler)
    return {"folder": folder, "config": config, "sweep": sweep, "out": out, "killed": killed,
            "result": result, "tune_warnings": [r.getMessage() for r in records]}  # fmt: skip


def test_a_killed_sweep_resumes_and_completes(killed_sweep):
    assert killed_sweep["killed"] == {"first_done": False, "second_started": False}
    result = killed_sweep["result"]
    assert result.exit_code == 0, result.output
    assert killed_sweep["tune_warnings"] == []  # trials not started yet are not news
    out = killed_sweep["out"]
    first = out / "runs" / "base-seed0"
    assert "resuming" in (first / "sweep.log").read_text()  # from its checkpoint, not afresh
    # the sweep started one at a time; resumed with --max-concurrent 2, the second trial
    # starts before the first has finished
    first_done = log_time(first / "sweep.log", "finished:")
    assert log_time(out / "runs" / "base-seed1" / "sweep.log", "") <= first_done
    for seed in (0, 1):
        trial = out / "runs" / f"base-seed{seed}"
        for name in ("best.pt", "latest.pt", "eval_A.json", "trial.json"):
            assert (trial / name).is_file(), name
        assert json.loads((trial / "eval_A.json").read_text())["episodes"] == 2


def test_trials_write_what_train_writes_bit_for_bit(killed_sweep):
    """Both trials, the resumed one and the uninterrupted one, against ``quaddqn train`` with
    the same seed and config: metrics.csv (but its clock), validation.csv and config.toml."""
    for seed in (0, 1):
        trial = killed_sweep["out"] / "runs" / f"base-seed{seed}"
        assert_like_train(trial, reference(killed_sweep["folder"], killed_sweep["config"], seed))


def test_the_summary_is_markdown_csv_and_curves(killed_sweep):
    out, sweep = killed_sweep["out"], killed_sweep["sweep"]
    assert "| base | A | 0 1 |" in (out / "summary.md").read_text()
    with open(out / "summary.csv", newline="") as handle:
        (row,) = list(csv.DictReader(handle))
    assert row["variant"] == "base" and row["seeds"] == "0 1"
    assert float(row["env_steps_mean"]) == 300
    assert (out / "curves.png").stat().st_size > 0
    again = CliRunner().invoke(main, ["sweep", str(sweep), "--out", str(out), "--summary"])
    assert again.exit_code == 0, again.output  # --summary alone: the folders again, no Ray
    assert "| base | A | 0 1 |" in again.output
    twice = CliRunner().invoke(main, ["sweep", str(sweep), "--out", str(out)])
    assert twice.exit_code == 2 and "--resume" in twice.output  # a second sweep there: refused


def test_a_sigint_to_the_sweep_saves_its_trials_where_they_are(tmp_path):
    """SIGINT to the sweep's driver, as Ctrl-C sends it, once its trial has trained a few
    episodes: the trial stops as ``quaddqn train`` does on Ctrl-C, saving ``resume.pt`` at the
    episode and step it reached (its periodic checkpoint is past its budget, so no other
    ``resume.pt`` can be there), and the sweep ends interrupted (exit 130), not failed."""
    pytest.importorskip("ray.tune")
    from quaddqn.checkpoint import load_checkpoint

    write_config(tmp_path, steps=5000, checkpoint_interval=100_000)
    sweep = write_sweep(tmp_path, seeds=(0,))
    out = tmp_path / "out"
    trial = out / "runs" / "base-seed0"
    log = tmp_path / "sweep.out"
    with open(log, "w") as handle:
        process = subprocess.Popen(
            [sys.executable, "-m", "quaddqn.cli", "sweep", str(sweep), "--out", str(out)],
            stdout=handle,
            stderr=subprocess.STDOUT,
            start_new_session=True,  # the signal reaches the driver alone
        )
    try:
        deadline = time.monotonic() + 120
        while process.poll() is None:
            lines = (trial / "metrics.csv").read_text() if (trial / "metrics.csv").is_file() else ""
            if lines.count("\n") > 4:  # the header and 4 episodes
                break
            assert time.monotonic() < deadline, "the trial logged no episodes"
            time.sleep(0.05)
        os.kill(process.pid, signal.SIGINT)
        process.wait(timeout=120)
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(process.pid, signal.SIGKILL)  # the Ray it started, whatever happened
        process.wait()
    output = log.read_text()
    assert process.returncode == 130, output
    assert "interrupted: 0 of 1 trials finished" in output
    assert "Traceback" not in output and "did not complete" not in output  # a stop, not a failure
    assert (trial / "resume.pt").is_file(), "the trial did not save where it stopped"
    rows = deterministic(trial / "metrics.csv")
    counters = load_checkpoint(trial / "resume.pt")["counters"]
    assert counters["episodes"] == len(rows) >= 4
    assert int(rows[-1]["global_step"]) <= counters["global_step"] < 5000
    assert "interrupted at episode" in (trial / "sweep.log").read_text()
    assert not (out / "stopping").exists()


def run_bad(tmp_path, text: str, *args: str):
    write_config(tmp_path, steps=100)
    path = tmp_path / "bad.toml"
    path.write_text(text)
    return CliRunner().invoke(main, ["sweep", str(path), "--out", str(tmp_path / "o"), *args])


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ('[sweep]\nconfig = ["tiny.toml"]\ncpus_per_trial = 0\n',
         "bad.toml: sweep.cpus_per_trial: must be >= 1, got 0"),
        ('[sweep]\nconfig = ["tiny.toml"]\nseeds = [1, 1]\n',
         "bad.toml: sweep.seeds: must be different seeds, got (1, 1)"),
        ('[sweep]\nconfig = ["tiny.toml"]\nbogus = 1\n', "bad.toml: sweep.bogus: unknown key"),
        ('[sweep]\nconfig = ["missing.toml"]\n',
         "bad.toml: sweep.config[0]: no such config file 'missing.toml'"),
        ('[sweep]\nconfig = ["tiny.toml"]\n[eval]\nepisodes = -1\n',
         "bad.toml: eval.episodes: must be in [0, "),
        ('[sweep]\nconfig = ["tiny.toml"]\n[variants.x]\ndqn = { gamma = 2.0 }\n',
         "bad.toml: variants.x: dqn.gamma: must be"),
        ('[sweep]\nconfig = ["tiny.toml"]\n[bogus]\n', "bad.toml: bogus: unknown table"),
        ("[sweep\n", "bad.toml: not valid TOML"),
    ],
)  # fmt: skip
def test_a_bad_sweep_file_is_one_line_and_exit_2(tmp_path, text, message):
    result = run_bad(tmp_path, text)
    assert result.exit_code == 2, result.output
    lines = result.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"quaddqn: error: {message}"), result.output
    assert not (tmp_path / "o").exists()


def test_variant_keeps_only_the_variants_named(tmp_path):
    write_config(tmp_path, steps=100)
    path = tmp_path / "g.toml"
    path.write_text(
        '[sweep]\nconfig = ["tiny.toml"]\nseeds = [0, 1]\ncurriculum = false\n'
        "[variants.plain]\n[variants.duel]\ndqn = { dueling = true }\n[variants.small]\n"
        "run = { num_envs = 1 }\n"
    )
    whole = load(path, out=tmp_path / "o")
    kept = load(path, out=tmp_path / "o", variants=("small", "duel"))
    assert [t["name"] for t in kept.trials] == [
        t["name"] for t in whole.trials if not t["name"].startswith("plain")
    ]  # the file's order, each trial as the whole sweep plans it
    assert kept.trials == [t for t in whole.trials if not t["name"].startswith("plain")]
    result = run_bad(tmp_path, path.read_text(), "--variant", "duel", "--variant", "wide")
    assert result.exit_code == 2, result.output
    assert result.output.strip() == (
        "quaddqn: error: --variant: bad.toml has no variant 'wide' "
        "(its variants: plain, duel, small)"
    )
    assert not (tmp_path / "o").exists()


def test_without_ray_sweep_says_how_to_install_it(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray now raises ImportError
    result = run_bad(tmp_path, '[sweep]\nconfig = ["tiny.toml"]\n')
    assert result.exit_code == 2
    assert result.output.strip() == (
        "quaddqn: error: quaddqn sweep needs Ray Tune: pip install 'quaddqn[ray]'"
    )


def test_a_ray_that_does_not_start_is_one_line_and_exit_2(tmp_path, monkeypatch):
    ray = pytest.importorskip("ray")

    def init(**options):
        raise Exception("The current node timed out during startup. This could happen ...")

    monkeypatch.setattr(ray, "init", init)
    result = run_bad(tmp_path, '[sweep]\nconfig = ["tiny.toml"]\n', "--max-concurrent", "2")
    assert result.exit_code == 2, result.output
    assert result.output.strip() == (
        "quaddqn: error: ray: a local Ray (2 CPUs) did not start: "
        "The current node timed out during startup. This could happen ..."
    )


def test_the_grid_is_arenas_zones_variants_seeds(tmp_path):
    write_config(tmp_path, steps=100)
    (tmp_path / "v.toml").write_text("[dqn]\ndueling = true\n")
    path = tmp_path / "g.toml"
    path.write_text(
        '[sweep]\nconfig = ["tiny.toml"]\nzones = ["A", "A,B"]\nseeds = [3, 4]\n'
        "curriculum = false\ncpus_per_trial = 2\n"
        '[variants.plain]\n[variants.duel]\nconfig = ["v.toml"]\n'
        "[variants.small]\nrun = { num_envs = 1 }\n"
    )
    sweep = load(path, out=tmp_path / "o")
    names = [t["name"] for t in sweep.trials]
    assert names[:4] == ["plain-A-seed3", "plain-A-seed4", "duel-A-seed3", "duel-A-seed4"]
    assert len(names) == 12 and "small-AB-seed4" in names
    duel = next(t for t in sweep.trials if t["name"] == "duel-A-seed3")
    assert duel["layers"][-1] == ["v.toml", {"dqn": {"dueling": True}}]
    assert duel["threads"] == 2 and duel["run_dir"] == str(tmp_path / "o/runs/duel-A-seed3")


def test_the_experiment_sweeps_are_valid(tmp_path):
    root = Path(__file__).resolve().parents[1] / "experiments"
    for name in ("wobbles.toml", "blocks.toml", "ablations.toml"):
        sweep = load(root / name, out=tmp_path / name)
        assert sweep.trials, name
    ablations = load(root / "ablations.toml", out=tmp_path)
    assert len(ablations.trials) == 18  # 6 variants x 3 seeds


def test_finished_trials_carried_without_checkpoints_are_not_trained_again(killed_sweep, tmp_path):
    """A finished trial is its ``trial.json``: trial folders copied to another machine without
    their checkpoints (what a results folder in git holds) make a new sweep there run none of
    them again, and its summary is the first machine's."""
    out, sweep = killed_sweep["out"], killed_sweep["sweep"]
    carried = tmp_path / "out"
    shutil.copytree(out / "runs", carried / "runs", ignore=shutil.ignore_patterns("*.pt"))
    logs = {p: p.read_text() for p in carried.rglob("sweep.log")}
    result = CliRunner().invoke(main, ["sweep", str(sweep), "--out", str(carried)])
    assert result.exit_code == 0, result.output
    assert "(0 to run)" in result.output
    assert {p: p.read_text() for p in carried.rglob("sweep.log")} == logs  # nothing trained
    assert not list(carried.rglob("*.pt"))
    assert (carried / "summary.md").read_text() == (out / "summary.md").read_text()


def test_the_summary_names_the_machine_of_every_trial(killed_sweep, tmp_path):
    """Each group's CPU and precision (from its trials' ``config.toml``), and each seed's where
    finished trials were carried from another kind of machine."""
    from quaddqn.machine import detect

    precision = tiny_config(300).dqn.precision  # the trials' (fp32)
    here = f"{detect().kind} {precision}"
    out, sweep = killed_sweep["out"], killed_sweep["sweep"]
    assert f"| {here} |" in (out / "summary.md").read_text()
    carried = tmp_path / "out"
    shutil.copytree(out / "runs", carried / "runs", ignore=shutil.ignore_patterns("*.pt"))
    config = carried / "runs" / "base-seed1" / "config.toml"
    text = config.read_text()
    assert f'cpu = "{detect().kind}"' in text
    config.write_text(text.replace(f'cpu = "{detect().kind}"', 'cpu = "Intel Xeon (amx)"'))
    result = CliRunner().invoke(main, ["sweep", str(sweep), "--out", str(carried), "--summary"])
    assert result.exit_code == 0, result.output
    there = f"Intel Xeon (amx) {precision}"
    assert f"| {here}: seed 0; {there}: seed 1 |" in result.output
    with open(carried / "trials.csv", newline="") as handle:
        machines = {row["trial"]: row["machine"] for row in csv.DictReader(handle)}
    assert machines == {"base-seed0": here, "base-seed1": there}
