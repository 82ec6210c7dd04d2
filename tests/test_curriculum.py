"""Curricula: the phases' order and configs, the hand-over of the network, resume in the middle
of a phase, and the plain command on a tiny budget."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest
import torch
from click.testing import CliRunner

from quaddqn import curriculum as curricula
from quaddqn.arena import builtin_dir
from quaddqn.checkpoint import load_checkpoint
from quaddqn.cli import main
from quaddqn.curriculum import Curriculum, CurriculumRun, Phase, builtin, parse, plan
from quaddqn.errors import QuaddqnError
from quaddqn.runconfig import INIT_EPS_START, TrainConfig
from quaddqn.train import Trainer

TINY = {
    "env": {"max_steps": 40},
    "dqn": {
        "buffer_size": 2000,
        "learning_starts": 64,
        "batch_size": 8,
        "target_update_interval": 50,
        "eps_decay_steps": 300,
        "hidden": 32,
        "precision": "fp32",
    },
    "run": {"num_envs": 2, "threads": 1, "validate_every": 4, "validate_episodes": 2},
}
TINY_TOML = """
[env]
max_steps = 40
[dqn]
buffer_size = 2000
learning_starts = 64
batch_size = 8
hidden = 32
precision = 'fp32'
[run]
num_envs = 2
threads = 1
validate_every = 4
validate_episodes = 2
"""


def _wobbles(zone):
    return builtin(builtin_dir() / "wobbles.toml", zone)


def test_the_built_in_curricula():
    d = _wobbles("D")
    assert [(p.name, p.zone, p.episodes) for p in d.phases] == [("AB", "A,B", 300), ("D", "D", 300)]
    assert [p.tries for p in d.phases] == [1, 3] and d.phases[1].run["stop_success"] == 0.98
    assert [p.zone for p in _wobbles("all").phases] == ["A,B", "D", "all"]
    assert _wobbles("A") is None and [p.zone for p in _wobbles("A,B").phases] == ["A,B"]
    blocks = builtin(builtin_dir() / "blocks.toml", "goals")
    assert [p.zone for p in blocks.phases] == ["avoid", "goals"]


def test_the_generality_curriculum_keeps_the_dense_families_out():
    from quaddqn.arena import resolve_zones

    general = _wobbles("general")
    assert [p.name for p in general.phases] == ["AB", "D", "walls", "general"]
    assert general.phases[:2] == _wobbles("D").phases  # the protocol, then generality
    trained = {label for p in general.phases for label, _ in resolve_zones("wobbles", p.zone)}
    families = {"pillars", "slalom", "streets", "mix", "rooms"}
    assert {label for label in trained if label.startswith("fields:")} == {
        f"fields:{f}" for f in families
    }  # the dense pillars and mix held out
    assert {"A", "B", "D", "blocks:goals"} <= trained
    walls, mixed = general.phases[2:]
    assert walls.zone == "fields:slalom" and walls.steps < mixed.steps  # walls with gaps first
    assert walls.env == {"augment_mirror": True}
    assert mixed.env == {"augment_mirror": True, "action_set": "yaw5_slow"}  # it can slow down
    assert mixed.dqn["lr_end"] < mixed.dqn.get("lr", 1e-4)  # the rate annealed
    assert general.env == {**_wobbles("D").env, "hfov_deg": 120.0}  # a wider camera throughout
    assert general.dqn == {**_wobbles("D").dqn, "priority_alpha": 0.6}  # prioritized replay


def test_a_copy_of_a_built_in_arena_has_no_built_in_curriculum(tmp_path):
    shutil.copy(builtin_dir() / "wobbles.toml", tmp_path / "wobbles.toml")
    assert builtin(tmp_path / "wobbles.toml", "D") is None


def test_the_plan_layers_defaults_curriculum_phase_user_and_flags():
    user = [("user.toml", {"dqn": {"lr": 5e-5, "learning_starts": 900}})]
    flags = {"env": {"arena": "wobbles"}, "dqn": {"seed": 4}, "run": {"num_envs": 2}}
    phases = plan(_wobbles("D"), user, flags)
    (first_name, first, _), (second_name, second, _) = phases
    assert (first_name, second_name) == ("AB", "D")
    assert (first["env"]["zone"], second["env"]["zone"]) == ("A,B", "D")
    assert first["run"]["episodes"] == 300 and second["run"]["episodes"] == 300
    assert [p.tries for p in phases] == [1, 3]
    for data in (first, second):
        assert data["env"]["frame_stack"] == 4 and "frame_stack" not in data["dqn"]
        assert data["dqn"]["train_freq"] == 2 and data["dqn"]["lr"] == 5e-5
        assert data["dqn"]["seed"] == 4 and data["run"]["num_envs"] == 2
        assert data["dqn"]["learning_starts"] == 900  # the user's file wins over the phase's
    assert first["dqn"]["eps_start"] == 1.0
    assert second["dqn"]["eps_start"] == INIT_EPS_START  # from a pretrained network
    plain = plan(_wobbles("D"), [], flags)
    assert plain[1][1]["dqn"]["learning_starts"] == 500
    short = plan(_wobbles("D"), [], flags, episodes=100)
    assert [data["run"]["episodes"] for _, data, _ in short] == [50, 50]
    by_steps = plan(_wobbles("D"), [], flags, steps=1000)
    budgets = [(d["run"]["episodes"], d["run"]["steps"]) for _, d, _ in by_steps]
    assert budgets == [(0, 500), (0, 500)]


@pytest.mark.parametrize(
    ("table", "key"),
    [
        ({"phases": [{"name": "a", "zone": "A", "episodes": 5, "colour": 1}]}, "phases[0].colour"),
        ({"phases": [{"name": "a", "zone": "A", "episodes": "5"}]}, "phases[0].episodes"),
        ({"phases": [{"name": "a", "zone": "A"}]}, "phases[0]"),
        ({"phases": []}, "phases"),
        ({"dqn": 3, "phases": [{"name": "a", "zone": "A", "episodes": 1}]}, "dqn"),
        ({"enabled": "no"}, "enabled"),
        ({"phases": [{"name": "a", "zone": "A", "episodes": 5, "tries": 0}]}, "phases[0]"),
    ],
)
def test_a_bad_curriculum_table_names_the_file_and_key(table, key):
    with pytest.raises(QuaddqnError, match=f"my.toml: curriculum.{key}".replace("[", r"\[")):
        parse(table, "my.toml")


def _tiny_curriculum(learning_starts_2=None, tries=1, first_learns=True):
    second = {} if learning_starts_2 is None else {"learning_starts": learning_starts_2}
    # stop_success is out of reach on B at this budget: every try is flown
    run = {"stop_success": 1.0} if tries > 1 else {}
    first = {} if first_learns else {"learning_starts": 10_000}
    return Curriculum(
        dqn={"learning_starts": 64},
        phases=(
            Phase(name="first", zone="A", steps=160, dqn=first),
            Phase(name="second", zone="B", steps=160, dqn=second, run=run, tries=tries),
        ),
    )


def _create(path, curriculum, seed=2, env=None, tiny=TINY):
    tiny = {**tiny, "dqn": {k: v for k, v in tiny["dqn"].items() if k != "learning_starts"}}
    if env:
        tiny["env"] = {**tiny["env"], **env}
    phases = plan(curriculum, [("tiny", tiny)], {"dqn": {"seed": seed}})
    return CurriculumRun.create(path, phases, seed=seed)


def _same_weights(a, b):
    a, b = load_checkpoint(a)["model"], load_checkpoint(b)["model"]
    for key in a:
        torch.testing.assert_close(a[key], b[key], rtol=0, atol=0)


def test_a_phase_of_several_tries_flies_each_from_the_same_network_and_hands_on_the_best(
    tmp_path,
):
    runner = _create(tmp_path / "run", _tiny_curriculum(learning_starts_2=10_000, tries=2))
    lines = []
    assert not runner.run(progress=False, echo=lines.append)["interrupted"]
    run = tmp_path / "run"
    assert [p.name for p in sorted(run.iterdir()) if p.is_dir()] == [
        "1-first",
        "2-second",
        "2-second-try2",
    ]
    assert any("try 2 of 2, seed 10002" in line for line in lines)
    # Both tries start from the first phase's pick (no learning at this budget) and fly
    # episodes of their own seeds.
    for folder in ("2-second", "2-second-try2"):
        _same_weights(run / "1-first" / "best.pt", run / folder / "latest.pt")
    one = (run / "2-second" / "metrics.csv").read_text()
    two = (run / "2-second-try2" / "metrics.csv").read_text()
    assert one.splitlines()[1] != two.splitlines()[1]
    phase = curricula.read_state(run)["phases"][1]
    assert [(t["folder"], t["seed"], t["stopped"]) for t in phase["tried"]] == [
        ("2-second", 2, False),
        ("2-second-try2", 10002, False),
    ]
    scores = {t["folder"]: t["score"] for t in phase["tried"]}
    for folder, score in scores.items():
        assert load_checkpoint(run / folder / "best.pt")["score"] == score
    picked = max(scores, key=scores.get)
    assert phase["picked"] == picked
    _same_weights(run / picked / "best.pt", run / "best.pt")
    assert curricula.final_checkpoint(run) == run / "best.pt"
    assert [p.name for p in curricula.phase_dirs(run)] == ["1-first", "2-second", "2-second-try2"]


def test_a_curriculum_interrupted_in_a_later_try_resumes_to_the_same_networks(
    tmp_path, monkeypatch
):
    straight = _create(tmp_path / "straight", _tiny_curriculum(tries=2))
    straight.run(progress=False, echo=lambda _: None)

    split = _create(tmp_path / "split", _tiny_curriculum(tries=2))
    real_step, calls = Trainer.step, {"n": 0}

    def step(self):
        if self.seed == 10002:
            calls["n"] += 1
            if calls["n"] == 30:
                raise KeyboardInterrupt
        return real_step(self)

    monkeypatch.setattr(Trainer, "step", step)
    summary = split.run(progress=False, echo=lambda _: None)
    assert summary["interrupted"] and summary["phase"] == "second"
    assert len(curricula.read_state(tmp_path / "split")["phases"][1]["tried"]) == 1
    monkeypatch.setattr(Trainer, "step", real_step)
    assert not CurriculumRun.open(tmp_path / "split").run(progress=False, echo=lambda _: None)[
        "interrupted"
    ]
    for name in ("2-second/latest.pt", "2-second-try2/latest.pt", "best.pt"):
        _same_weights(tmp_path / "straight" / name, tmp_path / "split" / name)
    a = curricula.read_state(tmp_path / "straight")["phases"][1]
    b = curricula.read_state(tmp_path / "split")["phases"][1]
    assert a["tried"] == b["tried"] and a["picked"] == b["picked"]


def _hop(tmp_path, tiny=TINY):
    """A goal 3 m ahead in an empty zone, in tries: the first validation reaches the target."""
    hop = tmp_path / "hop.toml"
    hop.write_text(
        'name = "hop"\nbounds = { min = [0.0, 0.0, 0.0], max = [20.0, 10.0, 4.0] }\n'
        "[zones.A]\nstart = [1.0, 5.0, 1.5]\ngoal = [4.0, 5.0, 1.5]\n"
    )
    curriculum = Curriculum(
        dqn={"learning_starts": 64},
        phases=(Phase(name="hop", zone="A", episodes=40, tries=3, run={"stop_success": 0.5}),),
    )
    return _create(tmp_path / "run", curriculum, env={"arena": str(hop)}, tiny=tiny)


def test_a_try_that_meets_stop_success_ends_its_phase(tmp_path):
    runner = _hop(tmp_path)
    runner.run(progress=False, echo=lambda _: None)
    run = tmp_path / "run"
    assert [p.name for p in sorted(run.iterdir()) if p.is_dir()] == ["1-hop"]
    phase = curricula.read_state(run)["phases"][0]
    assert [(t["folder"], t["stopped"]) for t in phase["tried"]] == [("1-hop", True)]
    assert phase["picked"] == "1-hop"
    assert load_checkpoint(run / "best.pt")["episodes"] < 40


def test_each_phase_starts_from_the_network_the_last_one_picked(tmp_path):
    # The second phase learns nothing (learning starts after its budget), so its network is
    # the one it was handed.
    runner = _create(tmp_path / "run", _tiny_curriculum(learning_starts_2=10_000))
    lines = []
    summary = runner.run(progress=False, echo=lines.append)
    assert not summary["interrupted"]
    run = tmp_path / "run"
    assert [p.name for p in sorted(run.iterdir()) if p.is_dir()] == ["1-first", "2-second"]
    assert lines[0].startswith("phase 1/2 first") and any("phase 2/2 second" in x for x in lines)
    handed = load_checkpoint(run / "1-first" / "best.pt")["model"]
    kept = load_checkpoint(run / "2-second" / "latest.pt")["model"]
    for key in handed:
        torch.testing.assert_close(handed[key], kept[key], rtol=0, atol=0)
    top = load_checkpoint(run / "best.pt")
    assert top["config"]["env"]["zone"] == "B"
    last = load_checkpoint(run / "2-second" / "best.pt")
    assert top["episodes"] == last["episodes"] and top["model"].keys() == last["model"].keys()
    for key in top["model"]:
        torch.testing.assert_close(top["model"][key], last["model"][key], rtol=0, atol=0)
    assert curricula.read_state(run)["finished"] == 2
    config = TrainConfig.from_dict(curricula.read_state(run)["phases"][1]["config"])
    assert config.dqn.eps_start == INIT_EPS_START and config.env.zone == "B"


def test_a_phase_on_another_action_set_starts_from_the_last_phase_s_q_values(tmp_path):
    # The second phase flies yaw5_slow and learns nothing: its network is the one handed on,
    # each yaw rate's output row given to both of its speeds.
    curriculum = Curriculum(
        dqn={"learning_starts": 64},
        phases=(
            Phase(name="first", zone="A", steps=160),
            Phase(
                name="second",
                zone="B",
                steps=80,
                env={"action_set": "yaw5_slow"},
                dqn={"learning_starts": 10_000},
            ),
        ),
    )
    assert not _create(tmp_path / "run", curriculum).run(progress=False)["interrupted"]
    run = tmp_path / "run"
    handed = load_checkpoint(run / "1-first" / "best.pt")["model"]
    kept = load_checkpoint(run / "2-second" / "latest.pt")["model"]
    for key in handed:
        rows = [0, 1, 2, 3, 4] * 2 if key.startswith("head.") else slice(None)
        torch.testing.assert_close(handed[key][rows], kept[key], rtol=0, atol=0)
    result = CliRunner().invoke(main, ["eval", str(run), "--episodes", "2"])
    assert result.exit_code == 0, result.output


def test_a_curriculum_interrupted_mid_phase_resumes_to_the_same_networks(tmp_path, monkeypatch):
    straight = _create(tmp_path / "straight", _tiny_curriculum())
    straight.run(progress=False, echo=lambda _: None)

    split = _create(tmp_path / "split", _tiny_curriculum())
    real_step, calls = Trainer.step, {"n": 0}

    def step(self):
        if self.config.env.zone == "B":
            calls["n"] += 1
            if calls["n"] == 30:
                raise KeyboardInterrupt  # what Ctrl-C does to the loop
        return real_step(self)

    monkeypatch.setattr(Trainer, "step", step)
    summary = split.run(progress=False, echo=lambda _: None)
    assert summary["interrupted"] and summary["phase"] == "second"
    assert curricula.read_state(tmp_path / "split")["finished"] == 1
    monkeypatch.setattr(Trainer, "step", real_step)
    resumed = CurriculumRun.open(tmp_path / "split")
    assert not resumed.run(progress=False, echo=lambda _: None)["interrupted"]

    for name in ("1-first/latest.pt", "2-second/latest.pt", "best.pt"):
        a = load_checkpoint(tmp_path / "straight" / name)["model"]
        b = load_checkpoint(tmp_path / "split" / name)["model"]
        for key in a:
            torch.testing.assert_close(a[key], b[key], rtol=0, atol=0)


def test_the_plain_command_trains_the_curriculum_and_eval_takes_the_folder(tmp_path):
    config = tmp_path / "tiny.toml"
    config.write_text(TINY_TOML)
    run = tmp_path / "run"
    runner = CliRunner()
    args = ["train", "--arena", "wobbles", "--zone", "D", "--episodes", "6", "--quiet"]
    result = runner.invoke(main, [*args, "--config", str(config), "--run-dir", str(run)])
    assert result.exit_code == 0, result.output
    assert (
        "curriculum: AB (zone A,B, 3 episodes) -> D (zone D, 3 episodes a try, up to 3 tries)"
        in result.output
    )
    assert "compute: fp32" in result.output
    assert (run / "1-AB" / "metrics.csv").is_file() and (run / "best.pt").is_file()
    result = runner.invoke(main, ["eval", str(run), "--episodes", "2"])
    assert result.exit_code == 0, result.output
    assert "best.pt on wobbles zone D" in result.output
    result = runner.invoke(main, ["plot", str(run), "--out", str(tmp_path / "plots")])
    assert result.exit_code == 0 and (tmp_path / "plots" / "success.png").is_file()
    result = runner.invoke(main, ["train", "--resume", str(run)])
    assert result.exit_code == 0 and "2 of 2 phases finished" in result.output
    longer = runner.invoke(main, ["train", "--resume", str(run), "--episodes", "9"])
    assert longer.exit_code == 2 and "keeps its phases' budgets" in longer.output
    named = Path(longer.output.split("--resume ")[-1].split()[0])
    assert named.parent == run and (named / "metrics.csv").is_file()
    again = runner.invoke(main, [*args, "--config", str(config), "--run-dir", str(run)])
    assert again.exit_code == 2 and "holds a run already" in again.output

    alone = tmp_path / "alone"
    result = runner.invoke(
        main, [*args, "--no-curriculum", "--config", str(config), "--run-dir", str(alone)]
    )
    assert result.exit_code == 0, result.output
    assert (alone / "metrics.csv").is_file() and not (alone / "curriculum.toml").exists()
    off = tmp_path / "off.toml"
    off.write_text("[curriculum]\nenabled = false\n")
    result = runner.invoke(
        main,
        [*args, "--config", str(config), "--config", str(off), "--run-dir", str(tmp_path / "o")],
    )
    assert result.exit_code == 0 and (tmp_path / "o" / "metrics.csv").is_file()


def test_tries_are_grouped_two_cores_a_try_only_where_threads_are_left_to_the_machine():
    assert curricula.concurrent_tries(3, threads=0, cores=2) == 1  # a try keeps two threads
    assert curricula.concurrent_tries(3, threads=0, cores=4) == 2
    assert curricula.concurrent_tries(3, threads=0, cores=5) == 2
    assert curricula.concurrent_tries(3, threads=0, cores=16) == 3
    assert curricula.concurrent_tries(3, threads=1, cores=2) == 1  # a fixed thread count
    assert curricula.concurrent_tries(3, threads=0, cores=1) == 1
    assert curricula.concurrent_tries(1, threads=0, cores=8) == 1
    assert curricula.try_groups(3, 2) == [[0, 1], [2]]
    assert curricula.try_groups(3, 1) == [[0], [1], [2]]
    assert curricula.try_groups(2, 3) == [[0, 1]]


#: One after another on two threads: the numerics of tries side by side on 4 cores.
TWO_THREADS = {**TINY, "run": {**TINY["run"], "threads": 2}}


def _side_by_side(monkeypatch, cores=4):
    """Threads left to the machine, which has ``cores`` cores: tries train side by side."""
    import quaddqn.machine

    monkeypatch.setattr(quaddqn.machine, "usable_cores", lambda: cores)
    return {**TINY, "run": {**TINY["run"], "threads": 0}}


#: The phases before the tries learn nothing in the side-by-side tests: they run on 2 threads
#: one way and on the (mocked) 4 cores the other, and where the CPU's convolutions round
#: differently by thread count (seen on an AMD EPYC with AVX-512) their networks would differ
#: in the last bits. The tries themselves run on two threads both ways.
SIDE_BY_SIDE = {"tries": 2, "first_learns": False}


def test_tries_side_by_side_train_as_they_do_one_after_another(tmp_path, monkeypatch):
    # One after another on two threads each, and side by side on 4 cores, two cores a try.
    straight = _create(tmp_path / "straight", _tiny_curriculum(**SIDE_BY_SIDE), tiny=TWO_THREADS)
    straight.run(progress=False, echo=lambda _: None)
    side = _create(
        tmp_path / "side", _tiny_curriculum(**SIDE_BY_SIDE), tiny=_side_by_side(monkeypatch)
    )
    lines = []
    assert not side.run(progress=False, echo=lines.append)["interrupted"]
    assert any("phase second try 2: validation at episode" in line for line in lines)
    for name in ("2-second", "2-second-try2"):
        one, two = tmp_path / "straight" / name, tmp_path / "side" / name
        assert (one / "validation.csv").read_text() == (two / "validation.csv").read_text()
        _same_weights(one / "latest.pt", two / "latest.pt")
        assert TrainConfig.from_dict(load_checkpoint(two / "latest.pt")["config"]).run.threads == 2
    a = curricula.read_state(tmp_path / "straight")["phases"][1]
    b = curricula.read_state(tmp_path / "side")["phases"][1]
    assert a["tried"] == b["tried"] and a["picked"] == b["picked"]
    assert (a.get("concurrent"), b["concurrent"]) == (1, 2)
    _same_weights(tmp_path / "straight" / "best.pt", tmp_path / "side" / "best.pt")


def test_a_try_side_by_side_that_meets_stop_success_is_picked_before_later_ones(
    tmp_path, monkeypatch
):
    runner = _hop(tmp_path, tiny=_side_by_side(monkeypatch))
    runner.run(progress=False, echo=lambda _: None)
    run = tmp_path / "run"
    phase = curricula.read_state(run)["phases"][0]
    # tries 1 and 2 side by side; try 1 stops, so try 2 (finished or cancelled) is not picked
    # and try 3 never starts
    assert phase["tried"][0]["folder"] == "1-hop" and phase["tried"][0]["stopped"]
    assert phase["picked"] == "1-hop" and not (run / "1-hop-try3").exists()
    assert load_checkpoint(run / "best.pt")["episodes"] < 40


def test_tries_side_by_side_stopped_by_a_signal_resume_to_the_same_networks(tmp_path, monkeypatch):
    import os
    import signal
    import threading
    import time

    straight = _create(tmp_path / "straight", _tiny_curriculum(**SIDE_BY_SIDE), tiny=TWO_THREADS)
    straight.run(progress=False, echo=lambda _: None)
    split = _create(
        tmp_path / "split", _tiny_curriculum(**SIDE_BY_SIDE), tiny=_side_by_side(monkeypatch)
    )
    tries = [tmp_path / "split" / name for name in ("2-second", "2-second-try2")]

    def stop_once_both_train() -> None:
        deadline = time.monotonic() + 300
        while time.monotonic() < deadline:
            if all((folder / "metrics.csv").is_file() for folder in tries):
                break
            time.sleep(0.02)
        os.kill(os.getpid(), signal.SIGTERM)  # as `kill PID` of the command would

    threading.Thread(target=stop_once_both_train, daemon=True).start()
    assert split.run(progress=False, echo=lambda _: None)["interrupted"]
    assert not CurriculumRun.open(tmp_path / "split").run(progress=False, echo=lambda _: None)[
        "interrupted"
    ]
    for name in ("2-second", "2-second-try2"):
        one, two = tmp_path / "straight" / name, tmp_path / "split" / name
        assert (one / "validation.csv").read_text() == (two / "validation.csv").read_text()
        _same_weights(one / "latest.pt", two / "latest.pt")
    a = curricula.read_state(tmp_path / "straight")["phases"][1]
    b = curricula.read_state(tmp_path / "split")["phases"][1]
    assert a["tried"] == b["tried"] and a["picked"] == b["picked"]
