"""Demonstrations: a share of training episodes flown by the planner, stored like any other
(marked in the replay memory), drawn reproducibly, resumed exactly, left out of the network's
own training score; and DQfD's large-margin loss on them."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch
from conftest import assert_resumes_exactly, tiny_config
from conftest import metric_rows as _rows

from quaddqn.dqn import DQNConfig, DQNLearner, large_margin_loss
from quaddqn.env import NavConfig
from quaddqn.errors import QuaddqnError
from quaddqn.memory import DEMO
from quaddqn.planner import PlannerPolicy
from quaddqn.train import Trainer


def _demo_config(steps: int, share: float = 0.5):
    config = tiny_config(steps, zone="B")
    return replace(config, dqn=replace(config.dqn, demo_share=share))


def test_demo_episodes_fly_the_planner_s_actions_and_are_marked(tmp_path):
    trainer = Trainer(_demo_config(240), tmp_path / "run", seed=1)
    trainer.start()
    # a second planner on the same simulator says what a demonstrating drone must do
    shadow = PlannerPolicy(trainer.config.env)
    shadow.bind(trainer.env.sim)
    flown = []
    step = trainer.env.step

    def recording_step(actions):
        flown.append(np.array(actions, copy=True))
        return step(actions)

    trainer.env.step = recording_step
    checked, rows, demo_steps = 0, [], 0
    while not trainer.done():
        expected = {int(i): shadow.action(int(i)) for i in np.flatnonzero(trainer.demo)}
        demo_steps += int(trainer.demo.sum())
        rows += trainer.step()
        for i, action in expected.items():
            assert flown[-1][i] == action
            checked += 1
    demos = [r for r in rows if r["demo"] == 1]
    assert 0 < len(demos) < len(rows), "about half the episodes should be demonstrations"
    assert checked > 0
    # every step the planner flew, and only those, is marked in the replay memory (240 steps
    # on two drones fill less than the ring)
    assert trainer.memory.written.max() < trainer.memory.slots
    assert int(((trainer.memory.flags & DEMO) > 0).sum()) == demo_steps
    # the network's training score counts its own episodes only
    own = [float(r["success"]) for r in rows if r["demo"] == 0][-trainer.recent_success.maxlen :]
    assert list(trainer.recent_success) == own


def test_demos_leave_a_run_without_them_as_it_was(tmp_path):
    plain = Trainer(tiny_config(160, zone="B"), tmp_path / "plain", seed=2)
    plain.start()
    plain.run(progress=False)
    assert plain.planner is None and not plain.demo.any()
    rows = _rows(tmp_path / "plain" / "metrics.csv")
    assert rows and all(r["demo"] == "0" for r in rows)


def test_a_run_with_demos_resumes_exactly(tmp_path):
    assert_resumes_exactly(_demo_config, 320, tmp_path, seed=3)
    assert any(r["demo"] == "1" for r in _rows(tmp_path / "split" / "metrics.csv"))


def test_demo_share_is_validated_and_needs_yaw_rate_actions():
    with pytest.raises(QuaddqnError, match="demo_share"):
        DQNConfig(demo_share=1.0)
    config = _demo_config(40)
    config = replace(config, env=NavConfig(zone="B", action_set="roll3"))
    with pytest.raises(QuaddqnError, match=r"action_set: the planner \(dqn.demo_share\)"):
        Trainer(config, Path("/nonexistent/never-made"), seed=0)


def test_demo_zones_keep_demonstrations_to_the_zones_named(tmp_path):
    config = tiny_config(400, zone="A,B")
    config = replace(config, dqn=replace(config.dqn, demo_share=0.9, demo_zones="B"))
    trainer = Trainer(config, tmp_path / "run", seed=4)
    trainer.start()
    trainer.run(progress=False)
    rows = _rows(tmp_path / "run" / "metrics.csv")
    demos = [r for r in rows if r["demo"] == "1"]
    assert demos and all(r["zone"] == "B" for r in demos)
    assert any(r["zone"] == "A" for r in rows)


def test_demo_zones_must_name_zones_of_the_run():
    config = tiny_config(40, zone="A,B")
    config = replace(config, dqn=replace(config.dqn, demo_share=0.5, demo_zones="B,D"))
    with pytest.raises(QuaddqnError, match=r"dqn: demo_zones: 'D' is not a zone of this run"):
        Trainer(config, Path("/nonexistent/never-made"), seed=0)


def test_the_large_margin_loss_against_its_formula():
    q = torch.tensor([[1.0, 2.0, 0.5], [3.0, 1.0, 0.0], [0.0, 5.0, 0.0]])
    action = torch.tensor([0, 0, 2])
    # row 0: max(1 + 0, 2 + 0.8, 0.5 + 0.8) - 1 = 1.8; row 1: a_E leads by 2 > 0.8, so 0;
    # row 2 is not a demonstration and counts for nothing
    demo = torch.tensor([1.0, 1.0, 0.0])
    assert float(large_margin_loss(q, action, demo, 0.8)) == pytest.approx((1.8 + 0.0) / 2)
    assert float(large_margin_loss(q, action, torch.zeros(3), 0.8)) == 0.0


def _demo_batch(rng: np.random.Generator, size: int, demo: float) -> dict[str, np.ndarray]:
    return {
        "depth": rng.integers(0, 255, (size, 1, 84, 84), dtype=np.uint8),
        "next_depth": rng.integers(0, 255, (size, 1, 84, 84), dtype=np.uint8),
        "goal": rng.normal(size=(size, 3)).astype(np.float32),
        "next_goal": rng.normal(size=(size, 3)).astype(np.float32),
        "action": np.full(size, 3),
        "reward": np.zeros(size, np.float32),
        "terminated": np.ones(size, np.float32),
        "discount": np.full(size, 0.99**3, np.float32),
        "demo": np.full(size, demo, np.float32),
    }


def test_the_margin_teaches_the_demonstrators_action_and_is_off_by_default():
    rng = np.random.default_rng(0)
    batch = _demo_batch(rng, 16, 1.0)
    config = DQNConfig(demo_margin=0.8, lr=1e-3, precision="fp32", channels_last=False)
    taught = DQNLearner(5, config)
    for _ in range(40):
        taught.update(batch)
    obs = {"depth": batch["depth"], "goal": batch["goal"]}
    q = taught.q_values(obs)
    others = np.delete(q, 3, axis=1)
    # terminal zero rewards pull every taken Q to 0; the margin lifts the demonstrator's
    # action above the others, which a TD loss alone leaves where the weights put them
    assert (q[:, 3] > others.max(axis=1)).all()
    # with demo 0 everywhere, or demo_margin 0, the update is the TD update alone
    fresh = [DQNLearner(5, config), DQNLearner(5, replace(config, demo_margin=0.0))]
    undemo = _demo_batch(np.random.default_rng(1), 16, 0.0)
    for learner in fresh:
        learner.update(undemo)
    a, b = (learner.online.state_dict() for learner in fresh)
    for key in a:
        torch.testing.assert_close(a[key], b[key], rtol=0, atol=0)


def test_demo_margin_and_weight_are_validated():
    with pytest.raises(QuaddqnError, match="demo_margin"):
        DQNConfig(demo_margin=-0.1)
    with pytest.raises(QuaddqnError, match="demo_weight"):
        DQNConfig(demo_weight=-1.0)
