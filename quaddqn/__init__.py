"""quaddqn: learn quadcopter obstacle avoidance from depth images with Double DQN."""

from quaddqn.errors import QuaddqnError

__all__ = ["QuaddqnError"]
__version__ = "0.1.0"
