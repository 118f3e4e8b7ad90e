"""Model-free baselines (the ``rl`` extra): PPO, TRPO and SAC as Learners on any scenario."""

from .env import ActionRepeat, ScenarioEnv, observation
from .learner import ALGORITHMS, SB3Learner, SB3Policy, rl_available

__all__ = ["ALGORITHMS", "ActionRepeat", "SB3Learner", "SB3Policy", "ScenarioEnv", "observation", "rl_available"]
