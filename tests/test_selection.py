"""How best.pt is picked: validation split evenly over zones, and the confirmation of the best
few validated networks on a second set of episodes (an exact resume included)."""

from __future__ import annotations

import csv
from dataclasses import replace
from pathlib import Path

import pytest
import torch
from conftest import tiny_config, with_run

from quaddqn.agent import load_policy
from quaddqn.checkpoint import load_checkpoint, save_checkpoint
from quaddqn.evaluate import run_episodes, summarise
from quaddqn.runconfig import RunConfig
from quaddqn.seeds import confirmation_seed, validation_seed
from quaddqn.selection import describe_pick, validation_score
from quaddqn.train import Trainer, resume


def _rows(path: Path) -> list[dict]:
    with open(path, newline="") as handle:
        return list(csv.DictReader(handle))


def _episodes(zone: str, episodes: int, **run):
    return with_run(tiny_config(1, zone=zone), steps=0, episodes=episodes, validate_every=4, **run)


def test_an_fp32_network_evaluates_as_it_validated_on_a_cpu_with_hardware_bf16(
    tmp_path, monkeypatch
):
    """``quaddqn eval`` flies a network in the precision it was trained and validated in: an
    fp32 run's best.pt, loaded where bf16 is native, flies its validation episodes again to the
    same returns (in bf16 they would differ)."""
    import quaddqn.machine

    trainer = Trainer(_episodes("A", 8, validate_episodes=4), tmp_path / "run", seed=3)
    trainer.start()
    trainer.run(progress=False)
    best = load_checkpoint(tmp_path / "run" / "best.pt")
    assert best["config"]["dqn"]["precision"] == "fp32"
    xeon = quaddqn.machine.CPU("Intel Xeon", "x86_64", frozenset({"avx512f", "amx_bf16"}), 1)
    monkeypatch.setattr(quaddqn.machine, "detect", lambda *args: xeon)
    assert quaddqn.machine.resolve("auto").precision == "bf16"  # what "auto" would fly in
    config, act = load_policy(tmp_path / "run" / "best.pt")
    again = summarise(run_episodes(config, act, 4, reset_seed=validation_seed))
    for key in ("success_rate", "collision_rate", "mean_return", "mean_length"):
        assert best["validation"][key] == again[key], key


def test_validation_splits_its_episodes_evenly_over_the_zones(tmp_path):
    # B is trained on twice as often as A, but validated as often: the targets are per zone.
    trainer = Trainer(_episodes("A,B,B", 8, validate_episodes=5), tmp_path / "run", seed=2)
    trainer.start()
    trainer.run(progress=False)
    rows = _rows(tmp_path / "run" / "validation.csv")
    assert {"success_A", "success_B"} <= set(rows[0]) and len(rows) >= 2

    best = load_checkpoint(tmp_path / "run" / "best.pt")
    config, act = load_policy(tmp_path / "run" / "best.pt")
    a = run_episodes(replace(config, zone="A"), act, 3, reset_seed=validation_seed)
    b = run_episodes(replace(config, zone="B"), act, 2, reset_seed=validation_seed)
    again = summarise(a + b)
    assert best["validation"]["episodes"] == 5
    assert best["validation"]["success_rate"] == again["success_rate"]
    assert best["validation"]["collision_rate"] == again["collision_rate"]
    assert best["validation"]["mean_return"] == again["mean_return"]  # the same episodes
    row = next(r for r in rows if int(r["episode"]) == best["episodes"])
    for zone in "AB":
        assert float(row[f"success_{zone}"]) == again["by_zone"][zone]["success_rate"]
        assert best["validation"]["zone_success"][zone] == again["by_zone"][zone]["success_rate"]
    assert float(row["score"]) == pytest.approx(validation_score(again))


def test_confirmation_picks_the_best_of_the_top_candidates_over_both_sets(tmp_path):
    run = tmp_path / "run"
    config = _episodes("A", 16, validate_episodes=4, confirm_top=2, confirm_episodes=6)
    trainer = Trainer(config, run, seed=4)
    trainer.start()
    trainer.run(progress=False)

    validations = _rows(run / "validation.csv")
    ranked = sorted(validations, key=lambda r: (float(r["score"]), int(r["episode"])))
    top = sorted(int(r["episode"]) for r in ranked[-2:])
    kept = sorted(int(p.stem.split("-")[1]) for p in (run / "candidates").glob("*.pt"))
    assert len(validations) >= 4 and kept == top

    confirmations = _rows(run / "confirmation.csv")
    assert sorted(int(r["episode"]) for r in confirmations) == top
    assert sum(int(r["chosen"]) for r in confirmations) == 1
    for r in confirmations:  # an independent re-flight of each candidate, on both seed sets
        config, act = load_policy(run / "candidates" / f"episode-{int(r['episode']):06d}.pt")
        first = run_episodes(config, act, 4, reset_seed=validation_seed)
        second = run_episodes(config, act, 6, reset_seed=confirmation_seed)
        assert float(r["validation_score"]) == validation_score(summarise(first))
        assert float(r["confirmation_score"]) == validation_score(summarise(second))
        assert float(r["score"]) == validation_score(summarise(first + second))
    chosen = max(confirmations, key=lambda r: (float(r["score"]), int(r["episode"])))
    assert int(chosen["chosen"]) == 1
    best = load_checkpoint(run / "best.pt")
    assert best["episodes"] == int(chosen["episode"]) and best["pooled"]["episodes"] == 10
    assert "validation_rows" not in best
    line = describe_pick(best)
    assert (
        f"episode {best['episodes']}; confirmation success" in line and "over 10 episodes" in line
    )
    candidate = load_checkpoint(run / "candidates" / f"episode-{best['episodes']:06d}.pt")
    for key, value in best["model"].items():
        torch.testing.assert_close(candidate["model"][key], value, rtol=0, atol=0)


def test_a_run_stopped_before_its_confirmation_confirms_when_resumed(tmp_path):
    config = _episodes("A", 16, validate_episodes=4, confirm_top=2)
    straight = Trainer(config, tmp_path / "straight", seed=4)
    straight.start()
    straight.run(progress=False)

    # Split at a validation: the first leg's validations are the straight run's first ones.
    first = Trainer(with_run(config, episodes=8), tmp_path / "split", seed=4)
    first.start()
    first.run(progress=False)
    resume(tmp_path / "split", episodes=16).run(progress=False)
    for name in ("validation.csv", "confirmation.csv"):
        assert (tmp_path / "split" / name).read_text() == (tmp_path / "straight" / name).read_text()

    # Killed after its last save but before the confirmation: resuming confirms.
    path = tmp_path / "split" / "resume.pt"
    payload = load_checkpoint(path)
    payload["counters"]["confirmed_at"] = -1
    save_checkpoint(path, payload)
    (tmp_path / "split" / "confirmation.csv").unlink()
    (tmp_path / "split" / "best.pt").unlink()
    again = resume(tmp_path / "split")
    again.run(progress=False)
    assert (tmp_path / "split" / "confirmation.csv").read_text() == (
        tmp_path / "straight" / "confirmation.csv"
    ).read_text()
    a = load_checkpoint(tmp_path / "split" / "best.pt")["model"]
    b = load_checkpoint(tmp_path / "straight" / "best.pt")["model"]
    for key in a:
        torch.testing.assert_close(a[key], b[key], rtol=0, atol=0)


@pytest.mark.parametrize(
    "run, key",
    [
        ({"confirm_top": -1}, "confirm_top"),
        ({"confirm_episodes": -1}, "confirm_episodes"),
        ({"confirm_top": 2, "validate_every": 0}, "confirm_top"),
        ({"validate_episodes": 10**8}, "validate_episodes"),
        ({"stop_success": 1.5}, "stop_success"),
        ({"stop_success": 0.9, "validate_every": 0}, "stop_success"),
    ],
)
def test_bad_selection_settings_name_their_key(run, key):
    from quaddqn.errors import QuaddqnError

    with pytest.raises(QuaddqnError, match=key):
        RunConfig(**run)


def test_validation_score_ranks_the_weakest_zone_first_then_success_then_collisions():
    def summary(success, collision, ret=0.0, zones=None):
        s = {"success_rate": success, "collision_rate": collision, "mean_return": ret}
        if zones:
            s["by_zone"] = {z: {"success_rate": v} for z, v in zones.items()}
        return s

    # One zone: success first, then fewer collisions, then return (50-episode steps: 0.02).
    assert validation_score(summary(0.96, 0.04)) > validation_score(summary(0.94, 0.0, 100.0))
    assert validation_score(summary(0.96, 0.02)) > validation_score(summary(0.96, 0.04, 100.0))
    assert validation_score(summary(0.96, 0.02, 5.0)) > validation_score(summary(0.96, 0.02, 1.0))
    # Several zones: a network that flies every zone beats one with a higher mean.
    even = summary(0.92, 0.08, zones={"A": 0.92, "B": 0.92, "C": 0.92, "D": 0.92})
    lopsided = summary(0.95, 0.05, zones={"A": 1.0, "B": 1.0, "C": 1.0, "D": 0.8})
    assert validation_score(even) > validation_score(lopsided)
    # Avoid only (no goal): the longest survival.
    assert validation_score(summary(0.0, 1.0, 40.0), has_goal=False) == 40.0


SHORT_HOP = """
name = "hop"
bounds = { min = [0.0, 0.0, 0.0], max = [20.0, 10.0, 4.0] }
[zones.A]
start = [1.0, 5.0, 1.5]
goal = [4.0, 5.0, 1.5]
"""


def test_stop_success_ends_the_run_on_the_first_network_confirmed_at_it(tmp_path):
    # A goal 3 m ahead in an empty zone: nearly any network reaches it, so the first
    # validation reaches the target and its confirmation decides.
    arena_file = tmp_path / "hop.toml"
    arena_file.write_text(SHORT_HOP)
    base = _episodes("A", 40, validate_episodes=4, confirm_episodes=6)
    config = replace(base, env=replace(base.env, arena=str(arena_file)))
    plain = Trainer(config, tmp_path / "plain", seed=3)
    plain.start()
    plain.run(progress=False)
    first = _rows(tmp_path / "plain" / "validation.csv")[0]
    target = 0.5
    assert float(first["success_rate"]) >= target

    run = tmp_path / "stop"
    stopping = Trainer(with_run(config, stop_success=target), run, seed=3)
    stopping.start()
    summary = stopping.run(progress=False)
    assert stopping.done() and not summary["interrupted"]
    checks = _rows(run / "stop_checks.csv")
    stopped = [r for r in checks if r["stopped"] == "1"]
    assert stopped == checks[-1:]
    episode = int(stopped[0]["episode"])
    assert summary["episodes"] == episode == int(first["episode"]) < 40
    # Training until the stop is that of the run without it, row for row.
    plain_rows = _rows(tmp_path / "plain" / "metrics.csv")[:episode]
    for a, b in zip(_rows(run / "metrics.csv"), plain_rows, strict=True):
        assert {k: v for k, v in a.items() if k != "wall_s"} == {
            k: v for k, v in b.items() if k != "wall_s"
        }
    # best.pt is the stopping network; its confirmation, flown again independently, agrees.
    best = load_checkpoint(run / "best.pt")
    assert best["episodes"] == episode and best["pooled"]["episodes"] == 10
    policy_config, act = load_policy(run / "best.pt")
    again = summarise(run_episodes(policy_config, act, 6, reset_seed=confirmation_seed))
    assert float(stopped[0]["confirmation_success"]) == again["success_rate"] >= target
    assert "over 10 episodes" in describe_pick(best)
    # A stopped run is finished: resuming, even with a larger budget, trains nothing.
    resumed = resume(run, episodes=80)
    assert resumed.done()
    assert resumed.run(progress=False)["episodes"] == episode
    assert _rows(run / "stop_checks.csv") == checks


def test_a_network_a_stop_check_flew_is_not_flown_again_by_the_confirmation(tmp_path, monkeypatch):
    # Checks that never stop (stop_success 1.0; start headings drawn within 90 degrees of the
    # goal's, so that a short run misses some): the confirmation at the end reuses their
    # flights and picks as it does without them.
    import quaddqn.selection as selection

    arena_file = tmp_path / "hop.toml"
    arena_file.write_text(SHORT_HOP + "randomize = { start_yaw_deg = 90.0 }\n")
    base = _episodes("A", 12, validate_episodes=4, confirm_top=2, confirm_episodes=12)
    config = replace(base, env=replace(base.env, arena=str(arena_file)))
    plain = Trainer(config, tmp_path / "plain", seed=5)
    plain.start()
    plain.run(progress=False)

    flights = []
    fly = selection.fly_validation

    def counted(env, zones, act, n, seed_of):
        flights.append(seed_of)
        return fly(env, zones, act, n, seed_of)

    monkeypatch.setattr(selection, "fly_validation", counted)
    run = tmp_path / "checked"
    checked = Trainer(with_run(config, stop_success=1.0, stop_check=0.01), run, seed=5)
    checked.start()
    checked.run(progress=False)
    checks = _rows(run / "stop_checks.csv")
    assert checks and all(r["stopped"] == "0" for r in checks)
    assert (run / "confirmation.csv").read_text() == (
        tmp_path / "plain" / "confirmation.csv"
    ).read_text()
    # One confirmation flight a network: the stop checks', and the confirmation's of the kept
    # networks no check flew.
    kept = {int(r["episode"]) for r in _rows(run / "confirmation.csv")}
    checked_eps = {int(r["episode"]) for r in checks}
    assert flights.count(confirmation_seed) == len(checks) + len(kept - checked_eps)
