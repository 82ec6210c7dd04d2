"""quaddqn: learn quadcopter obstacle avoidance from depth images with Double DQN."""

import os

# OpenMP workers sleep while they wait (a spinning, descheduled team member stalls a shared
# machine), after a short spin that spares back-to-back parallel calls a wake-up each
# (benchmarks/README.md); set before Numba or torch load OpenMP.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
os.environ.setdefault("GOMP_SPINCOUNT", "100000")

from quaddqn.errors import QuaddqnError  # noqa: E402
from quaddqn.registration import ENV_IDS, register_envs  # noqa: E402

register_envs()

__all__ = ["ENV_IDS", "QuaddqnError", "register_envs"]
__version__ = "0.1.0"
