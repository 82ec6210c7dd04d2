"""A trained policy from a checkpoint alone: what ``eval`` and ``replay`` fly."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

import numpy as np

from quaddqn.checkpoint import first_line, load_checkpoint
from quaddqn.dqn import DQNConfig, DQNLearner
from quaddqn.env import ACTION_SETS, NavConfig
from quaddqn.errors import QuaddqnError

POLICY_KIND = "quaddqn-policy"


def load_policy(
    path: Path, arena: str | None = None, zone: str | None = None
) -> tuple[NavConfig, Callable[[dict[str, np.ndarray]], np.ndarray]]:
    """The env config recorded in checkpoint ``path`` (arena/zone replaced if given) and its
    greedy policy. The checkpoint is loaded with ``weights_only=True``: it cannot run code."""
    path = Path(path)
    payload = load_checkpoint(path, required=("kind",))
    if payload["kind"] != POLICY_KIND:
        raise QuaddqnError(
            f"{path}: kind: {payload['kind']!r} is not a policy checkpoint "
            f"(use latest.pt or best.pt)"
        )
    for key in ("config", "model"):
        if key not in payload:
            raise QuaddqnError(f"{path}: {key}: missing from the checkpoint")
    config = payload["config"]
    if not isinstance(config, dict) or not all(
        isinstance(config.get(k), dict) for k in ("env", "dqn")
    ):
        raise QuaddqnError(f"{path}: config: missing its env or dqn table")
    env_data = dict(config["env"])
    if arena is not None:
        env_data["arena"] = arena
    if zone is not None:
        env_data["zone"] = zone
    # The zones as their files say: a run's training augmentations are not part of its task.
    env_config = NavConfig.from_dict(env_data, source=f"{path.name}: config.env").for_evaluation()
    dqn_config = DQNConfig.from_dict(config["dqn"], source=f"{path.name}: config.dqn")
    # The checkpoint's model is the greedy policy already (the average, if training kept one).
    # Its float32 weights fly in the precision they were trained and validated in, so that an
    # evaluation flies as the validation did on any CPU; but a network trained in bf16 flies in
    # fp32 where bf16 would be emulated, not slowed down by it (quaddqn.machine decides).
    trained = dqn_config.precision  # as resolved for training ("auto" in older checkpoints)
    dqn_config = replace(
        dqn_config,
        policy_average=0.0,
        precision="fp32" if trained == "fp32" else "auto",
        channels_last=None,
    )
    n_actions = len(ACTION_SETS[env_config.action_set].values_deg)
    learner = DQNLearner(
        n_actions,
        dqn_config,
        image_hw=(env_config.height, _width(env_config)),
        in_frames=env_config.frame_stack,
    )
    try:
        learner.online.load_state_dict(payload["model"])
    except (RuntimeError, KeyError, TypeError, AttributeError, ValueError) as exc:
        raise QuaddqnError(
            f"{path}: model: does not fit the network its config describes ({first_line(exc)})"
        ) from None
    learner.online.eval()

    def act(obs: dict[str, np.ndarray]) -> np.ndarray:
        q = learner.q_values(obs)
        if not np.all(np.isfinite(q)):
            raise QuaddqnError(f"{path}: model: the network outputs non-finite Q-values")
        return q.argmax(axis=1).astype(np.int64)

    return env_config, act


def _width(config: NavConfig) -> int:
    return config.width * (3 if config.camera_rig == "wide" else 1)
