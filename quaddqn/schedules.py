"""Schedules of training: pure functions of absolute counters, so a resumed run continues them.

Every schedule takes the counters a checkpoint stores (``global_step``: env steps summed over all
drones; ``episode``: episodes started) and nothing else, so there is no schedule state to save.
"""

from __future__ import annotations

import numpy as np


def linear_decay(global_step: int, start: float, end: float, decay_steps: int) -> float:
    """A rate at ``global_step`` (epsilon, the learning rate): ``start`` falling linearly to
    ``end`` over ``decay_steps`` env steps, then held at ``end``. ``decay_steps <= 0`` means
    ``end`` at once.
    """
    if decay_steps <= 0 or global_step >= decay_steps:
        return float(end)
    fraction = max(global_step, 0) / decay_steps
    return float(start + fraction * (end - start))


def episode_max_steps(
    episode: int, base: int = 1000, slope: float = 20.0, cap: int | None = None
) -> int:
    """Step limit of episode ``episode`` (0-based): ``base + slope * episode``, at most ``cap``.

    The paper's authors let the limit grow with training (1000 + 20 per episode) so that early,
    aimless episodes end soon. ``slope = 0`` gives a fixed limit; ``cap = None`` no ceiling.
    """
    steps = int(base + slope * max(episode, 0))
    if cap is not None:
        steps = min(steps, int(cap))
    return max(steps, 1)


def crossings(prev_step: int, step: int, interval: int) -> int:
    """How many multiples of ``interval`` the counter passed going from ``prev_step`` to ``step``.

    A batched env advances ``global_step`` by the number of drones at once; an event due "every
    ``interval`` env steps" (a gradient step, a target sync, a checkpoint) happens this many times,
    which keeps its rate independent of the number of drones. ``interval <= 0`` means never.
    """
    if interval <= 0 or step <= prev_step:
        return 0
    return step // interval - prev_step // interval


def epsilon_greedy(greedy, n: int, n_actions: int, epsilon: float, rng) -> np.ndarray:
    """Actions ``(n,)`` int64: each drone's greedy action (``greedy()``, called only if some
    drone needs it) replaced, with probability ``epsilon``, by a uniform random one.

    Draws exactly ``n`` uniforms and then ``n`` random actions from ``rng`` on every call,
    whatever ``epsilon`` is, so the stream of random numbers does not depend on the Q-values.
    """
    explore = rng.random(n) < epsilon
    random_actions = rng.integers(0, n_actions, size=n)
    if explore.all():
        return random_actions.astype(np.int64)
    return np.where(explore, random_actions, np.asarray(greedy())).astype(np.int64)
