"""quaddqn: learn quadcopter obstacle avoidance from depth images with Double DQN."""

import os

# OpenMP workers that spin while they wait collapse throughput on a shared 2-core machine (a
# descheduled team member stalls the whole parallel region); set before Numba or torch load it.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
# ... but a short spin before sleeping keeps back-to-back parallel calls from paying a wake-up
# each (measured: 2-thread render speed-up 1.06-1.34x without, 1.59-1.74x with).
os.environ.setdefault("GOMP_SPINCOUNT", "100000")

from quaddqn.errors import QuaddqnError  # noqa: E402
from quaddqn.registration import ENV_IDS, register_envs  # noqa: E402

register_envs()

__all__ = ["ENV_IDS", "QuaddqnError", "register_envs"]
__version__ = "0.1.0"
