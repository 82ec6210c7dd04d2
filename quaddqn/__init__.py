"""quaddqn: learn quadcopter obstacle avoidance from depth images with Double DQN."""

from quaddqn.errors import QuaddqnError
from quaddqn.registration import ENV_IDS, register_envs

register_envs()

__all__ = ["ENV_IDS", "QuaddqnError", "register_envs"]
__version__ = "0.1.0"
