"""``[run] focus_failures``: after each validation, a share of the training episodes goes to
the zones in proportion to their validation failure rate; drawn reproducibly, resumed exactly,
and off by default (a run without it draws its zones as before)."""

from __future__ import annotations

import csv
from collections import Counter

import numpy as np
import pytest
from conftest import assert_resumes_exactly, tiny_config, with_run
from conftest import metric_rows as _rows

from quaddqn import train
from quaddqn.env import NavConfig, NavSimulator
from quaddqn.errors import QuaddqnError
from quaddqn.runconfig import RunConfig
from quaddqn.train import Trainer, failure_shares


def _focus_config(steps: int, focus: float = 0.8):
    config = tiny_config(steps, zone="A,B,B")
    return with_run(config, validate_every=6, validate_episodes=8, focus_failures=focus)


def test_failure_shares_by_hand():
    by_zone = {
        "a": {"episodes": 10, "success_rate": 1.0},  # (0 + 1) / 12
        "b": {"episodes": 10, "success_rate": 0.5},  # (5 + 1) / 12
        "D": {"episodes": 10, "success_rate": 0.8},  # (2 + 1) / 12
    }
    # D listed twice keeps its double share in both halves
    shares = failure_shares(["a", "b", "D", "D"], by_zone, 0.5)
    expected = 0.5 * np.full(4, 0.25) + 0.5 * np.array([1, 6, 3, 3]) / 13
    np.testing.assert_allclose(shares, expected, rtol=1e-12)
    assert shares.sum() == pytest.approx(1.0)
    np.testing.assert_allclose(failure_shares(["a", "b"], by_zone, 0.0), [0.5, 0.5])
    # every failure rate alike: the listed shares whatever the focus
    alike = {z: {"episodes": 4, "success_rate": 0.25} for z in "ab"}
    np.testing.assert_allclose(failure_shares(["a", "b", "b"], alike, 1.0), [1 / 3] * 3)
    # a zone the validation did not fly counts as failing every time: (n + 1) / (n + 2) = 1
    np.testing.assert_allclose(
        failure_shares(["a", "c"], by_zone, 1.0), np.array([1, 12]) / 13, rtol=1e-12
    )


def test_zone_weights_choose_the_zone_each_reset():
    sim = NavSimulator(NavConfig(zone="A,B"), 1)
    sim.zone_weights = np.array([0.0, 1.0])
    for _ in range(6):
        sim.reset_drone(0)
        assert sim.zone_names[sim.zone_of[0]] == "B"
    state = sim.state_dict()
    again = NavSimulator(NavConfig(zone="A,B"), 1)
    again.load_state_dict(state)
    np.testing.assert_array_equal(again.zone_weights, [0.0, 1.0])
    with pytest.raises(ValueError, match="zone_weights: 2 for 3 zones"):
        NavSimulator(NavConfig(zone="A,B,D"), 1).load_state_dict(state)


def test_a_focused_run_draws_its_zones_by_the_last_validation(tmp_path):
    trainer = Trainer(_focus_config(700), tmp_path / "run", seed=5)
    trainer.start()
    seen = []
    focus = trainer.focus

    def watching_focus(summary):
        focus(summary)
        seen.append((dict(summary["by_zone"]), trainer.env.sim.zone_weights))

    trainer.focus = watching_focus
    trainer.run(progress=False)
    assert len(seen) >= 3
    for by_zone, weights in seen:
        np.testing.assert_allclose(weights, failure_shares(["A", "B", "B"], by_zone, 0.8))
    rows = _rows(tmp_path / "run" / "metrics.csv")
    assert Counter(r["zone"] for r in rows).keys() == {"A", "B"}


def test_a_focused_run_resumes_exactly(tmp_path, monkeypatch):
    # a tiny network fails every validation episode, which would leave every zone its listed
    # share: draw the shares from the validation's returns instead, which move with the
    # network, so that any validation that set them would change the zones drawn after it
    def by_returns(zones, by_zone, focus):
        returns = sum(abs(by_zone[z]["mean_return"]) for z in set(zones))
        return np.random.default_rng(int(returns * 1e6)).dirichlet(np.ones(len(zones)))

    monkeypatch.setattr(train, "failure_shares", by_returns)
    resumed = assert_resumes_exactly(_focus_config, 480, tmp_path, seed=6)
    assert len(set(resumed.env.sim.zone_weights)) > 1
    # the first half's end was validated off the every-6 grid (and that changed nothing)
    with open(tmp_path / "split" / "validation.csv", newline="") as handle:
        validated = [int(r["episode"]) for r in csv.DictReader(handle)]
    assert any(e % 6 for e in validated[:-1]), validated


def test_focus_off_leaves_the_zones_drawn_as_before(tmp_path):
    plain = Trainer(_focus_config(160, focus=0.0), tmp_path / "plain", seed=7)
    plain.start()
    plain.run(progress=False)
    assert plain.env.sim.zone_weights is None


def test_focus_failures_is_validated():
    with pytest.raises(QuaddqnError, match=r"run config: focus_failures: must be in \[0, 1\]"):
        RunConfig(focus_failures=1.5)
    with pytest.raises(QuaddqnError, match="focus_failures: must be 0 without validation"):
        RunConfig(focus_failures=0.5, validate_every=0)
