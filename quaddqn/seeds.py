"""The reset-seed ranges that keep training, validation and evaluation episodes apart.

Training resets its drones with seeds below :data:`EVAL_SEED_BASE` (and draws later layouts from
its own generator). ``quaddqn eval --seed s`` flies episode ``j`` from :func:`eval_seed`
``(s, j)``; the validation that picks ``best.pt`` during training flies episode ``j`` from
:func:`validation_seed` ``(j)``, above every evaluation seed. So ``best.pt`` is never chosen on
the episodes it is then evaluated on. The confirmation of the best few validated networks
(:mod:`quaddqn.selection`) flies episode ``j`` from :func:`confirmation_seed` ``(j)``, a second
set above the validation seeds.
"""

from __future__ import annotations

#: Evaluation seeds start here; training seeds stay below it.
EVAL_SEED_BASE = 1_000_000_000
#: Evaluation seed ``s`` owns ``EVAL_SEED_STRIDE`` episodes; there are ``EVAL_SEEDS`` of them.
EVAL_SEED_STRIDE, EVAL_SEEDS = 100_000, 10_000
#: Validation seeds start here, above every evaluation seed.
VALIDATION_SEED_BASE = EVAL_SEED_BASE + EVAL_SEED_STRIDE * EVAL_SEEDS


def eval_seed(seed: int, episode: int) -> int:
    """The reset seed of evaluation episode ``episode`` for evaluation seed ``seed``."""
    return EVAL_SEED_BASE + seed * EVAL_SEED_STRIDE + episode


def validation_seed(episode: int) -> int:
    """The reset seed of validation episode ``episode`` (the same set for every validation)."""
    return VALIDATION_SEED_BASE + episode


#: Validation episodes per set: the confirmation set starts this far above the validation set.
VALIDATION_SET_SIZE = 10_000_000


def confirmation_seed(episode: int) -> int:
    """The reset seed of confirmation episode ``episode`` (a set apart from validation's)."""
    return VALIDATION_SEED_BASE + VALIDATION_SET_SIZE + episode
