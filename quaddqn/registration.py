"""Gymnasium ids of the built-in arenas; cheap to import (the env loads on ``make``).

``gymnasium.make("quaddqn/Wobbles-D-v0")`` gives a :class:`~quaddqn.env.QuadNavEnv`,
``gymnasium.make_vec(id, num_envs=16, vectorization_mode="vector_entry_point")`` the natively
batched :class:`~quaddqn.env.NavVectorEnv`; every ``NavConfig`` field is a keyword argument.
"""

from __future__ import annotations

import gymnasium as gym

ENV_IDS = {
    "quaddqn/Blocks-v0": {"arena": "blocks", "zone": "goals"},
    "quaddqn/Blocks-Avoid-v0": {"arena": "blocks", "zone": "avoid"},
    "quaddqn/Wobbles-A-v0": {"arena": "wobbles", "zone": "A"},
    "quaddqn/Wobbles-B-v0": {"arena": "wobbles", "zone": "B"},
    "quaddqn/Wobbles-C-v0": {"arena": "wobbles", "zone": "C"},
    "quaddqn/Wobbles-D-v0": {"arena": "wobbles", "zone": "D"},
    "quaddqn/Wobbles-v0": {"arena": "wobbles", "zone": "all"},
}


def register_envs() -> None:
    """Register every id of :data:`ENV_IDS` (again is a no-op)."""
    for env_id, kwargs in ENV_IDS.items():
        if env_id not in gym.registry:
            gym.register(
                env_id,
                entry_point="quaddqn.env:QuadNavEnv",
                kwargs=dict(kwargs),
                vector_entry_point="quaddqn.env:NavVectorEnv",
                max_episode_steps=None,
            )
