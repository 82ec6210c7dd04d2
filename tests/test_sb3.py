"""quaddqn.sb3: SB3's DQN gets quaddqn's network shape and settings."""

from __future__ import annotations

import pytest

pytest.importorskip("stable_baselines3")

from stable_baselines3.common.env_util import make_vec_env  # noqa: E402
from stable_baselines3.common.logger import configure  # noqa: E402

from quaddqn.dqn import DQNConfig, QNetwork  # noqa: E402
from quaddqn.env import QuadNavEnv  # noqa: E402
from quaddqn.sb3 import make_dqn, set_epsilon, set_learning_rate  # noqa: E402


@pytest.fixture(scope="module")
def vec_env():
    return make_vec_env(QuadNavEnv, n_envs=4, seed=0, env_kwargs={"zone": "A"})


def _count(module) -> int:
    return sum(p.numel() for p in module.parameters())


def test_network_has_quaddqns_shape(vec_env):
    model = make_dqn(vec_env, DQNConfig(hidden=64, buffer_size=100), seed=0)
    ours = QNetwork(vec_env.action_space.n, goal_dim=3, hidden=64)
    assert _count(model.q_net) == _count(ours)
    assert _count(model.q_net_target) == _count(ours)


@pytest.mark.parametrize(("train_freq", "vec_steps", "gradient_steps"), [(4, 1, 1), (2, 1, 2)])
def test_updates_per_env_step_match(vec_env, train_freq, vec_steps, gradient_steps):
    config = DQNConfig(train_freq=train_freq, hidden=32, buffer_size=100)
    model = make_dqn(vec_env, config, seed=0)
    assert model.train_freq.frequency == vec_steps
    assert model.gradient_steps == gradient_steps
    # The model's own updates per env step equal quaddqn's 1 / train_freq (its frequency in
    # vec steps of num_envs env steps each, its gradient steps per round).
    per_env_step = model.gradient_steps / (model.train_freq.frequency * model.n_envs)
    assert per_env_step == 1 / train_freq


def test_epsilon_schedule_over_env_steps(vec_env):
    model = make_dqn(vec_env, DQNConfig(hidden=32, buffer_size=100), seed=0)
    set_epsilon(model, 0.3, 0.05, decay_steps=1_000, budget_steps=10_000)
    # SB3's schedules take the progress remaining: 1 at the start, 0 at the end of the budget
    assert model.exploration_schedule(1.0) == pytest.approx(0.3)
    assert model.exploration_schedule(1.0 - 500 / 10_000) == pytest.approx(0.175)
    assert model.exploration_schedule(0.5) == pytest.approx(0.05)


def test_learning_rate_schedule_over_env_steps(vec_env):
    config = DQNConfig(hidden=32, buffer_size=100, lr=1e-4, lr_end=1e-5, lr_decay_steps=2_000)
    model = make_dqn(vec_env, DQNConfig(hidden=32, buffer_size=100, lr=1e-4), seed=0)
    assert model.lr_schedule(1.0) == pytest.approx(1e-4)  # no anneal: the rate stays
    assert model.lr_schedule(0.0) == pytest.approx(1e-4)
    set_learning_rate(model, config, budget_steps=10_000)
    for step in (0, 500, 1_000, 2_000, 5_000):
        progress_remaining = 1.0 - step / 10_000
        assert model.lr_schedule(progress_remaining) == pytest.approx(config.learning_rate(step))
    model.set_logger(configure(None, []))  # learn() sets one; the update records the rate
    model._current_progress_remaining = 1.0 - 1_000 / 10_000
    model._update_learning_rate(model.policy.optimizer)  # what SB3 does before each update
    assert model.policy.optimizer.param_groups[0]["lr"] == pytest.approx(5.5e-5)
