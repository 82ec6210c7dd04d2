"""Stable-Baselines3's DQN with quaddqn's network and settings (for comparisons; needs SB3).

SB3's ``DQN`` is plain DQN (``max_a Q_target(s', a)``), float32, NCHW, with its own replay
buffer; everything else is mapped from a :class:`~quaddqn.dqn.DQNConfig`: the network (the
:class:`~quaddqn.dqn.QNetwork` trunk and dense layer as SB3's features extractor, SB3's linear
head on top: the same shape, the same parameter count), learning rate and Adam epsilon, batch,
memory, learning starts, updates per env step, target interval, n-step returns, gamma, gradient
clipping, and the linear epsilon and learning-rate schedules. SB3 always uses the Huber loss,
and its n-step returns do not support Dict observations (SB3 2.9), so its targets are one-step
with this env.

``pip install stable-baselines3`` (the ``peers`` extra) first.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3 import DQN
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from stable_baselines3.common.utils import LinearSchedule
from stable_baselines3.common.vec_env import VecEnv

from quaddqn.dqn import DQNConfig, QNetwork


class QuaddqnFeatures(BaseFeaturesExtractor):
    """:class:`QNetwork` up to its dense hidden layer; SB3 adds the linear head."""

    def __init__(self, observation_space: gym.spaces.Dict, hidden: int = 512) -> None:
        super().__init__(observation_space, features_dim=hidden)
        depth = observation_space["depth"]
        net = QNetwork(1, depth.shape[0], depth.shape[1:], goal_dim=3, hidden=hidden)
        self.trunk, self.hidden = net.trunk, net.hidden  # the head is dropped

    def forward(self, obs: dict[str, torch.Tensor]) -> torch.Tensor:
        features = self.trunk(obs["depth"] / 255.0)  # (B, 1600) at 84x84
        return self.hidden(torch.cat([features, obs["goal"]], dim=1))  # (B, hidden)


def make_dqn(env: VecEnv, config: DQNConfig, seed: int, device: str = "cpu") -> DQN:
    """SB3's DQN on ``env`` (a VecEnv of ``QuadNavEnv``) with the settings of ``config``.

    ``config.train_freq`` env steps become ``max(train_freq // n_envs, 1)`` vec steps with
    enough gradient steps each to keep the same updates per env step. The epsilon schedule is
    set per phase with :func:`set_epsilon`.
    """
    n = env.num_envs
    vec_steps = max(config.train_freq // n, 1)
    gradient_steps = max(1, round(config.gradient_steps * vec_steps * n / config.train_freq))
    model = DQN(
        "MultiInputPolicy",
        env,
        learning_rate=config.lr,
        buffer_size=config.buffer_size,
        learning_starts=config.learning_starts,
        batch_size=config.batch_size,
        gamma=config.gamma,
        train_freq=vec_steps,
        gradient_steps=gradient_steps,
        n_steps=1 if isinstance(env.observation_space, gym.spaces.Dict) else config.n_step,
        target_update_interval=config.target_update_interval,
        max_grad_norm=config.max_grad_norm,
        policy_kwargs={
            "features_extractor_class": QuaddqnFeatures,
            "features_extractor_kwargs": {"hidden": config.hidden},
            "net_arch": [],
            "normalize_images": False,
            "optimizer_kwargs": {"eps": config.adam_eps},
        },
        device=device,
        seed=seed,
    )
    set_epsilon(model, config.eps_start, config.eps_end, config.eps_decay_steps, 10**9)
    set_learning_rate(model, config, 10**9)
    return model


def set_epsilon(model: DQN, start: float, end: float, decay_steps: int, budget_steps: int) -> None:
    """Epsilon falls linearly from ``start`` to ``end`` over ``decay_steps`` env steps of the
    next ``model.learn(budget_steps, ...)`` call (SB3 counts progress in that call's budget)."""
    fraction = _fraction(decay_steps, budget_steps)
    model.exploration_initial_eps, model.exploration_final_eps = start, end
    model.exploration_fraction = fraction
    model.exploration_schedule = LinearSchedule(start, end, fraction)


def set_learning_rate(model: DQN, config: DQNConfig, budget_steps: int) -> None:
    """Adam's rate of the next ``model.learn(budget_steps, ...)`` call: ``config.lr``, or its
    linear anneal to ``config.lr_end`` over ``config.lr_decay_steps`` env steps
    (:meth:`DQNConfig.learning_rate`), in SB3's progress over that call's budget."""
    if config.lr_end is None:  # constant (SB3's LinearSchedule divides by its fraction)
        model.lr_schedule = LinearSchedule(config.lr, config.lr, 1.0)
        return
    fraction = _fraction(config.lr_decay_steps, budget_steps)
    model.lr_schedule = LinearSchedule(config.lr, config.lr_end, fraction)


def _fraction(decay_steps: int, budget_steps: int) -> float:
    """The share of a ``learn(budget_steps)`` call's progress that ``decay_steps`` env steps are."""
    return min(1.0, decay_steps / max(budget_steps, 1))


def greedy_policy(model: DQN):
    """A policy callable for :func:`quaddqn.evaluate.run_episodes`: batch obs -> actions."""

    def act(obs: dict[str, np.ndarray]) -> np.ndarray:
        actions, _ = model.predict(obs, deterministic=True)
        return np.asarray(actions, dtype=np.int64)

    return act
