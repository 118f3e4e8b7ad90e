"""Model-free baselines (the ``rl`` extra): PPO, TRPO and SAC as Learners on any scenario.

The names are loaded on first use, so that the kinds (`controlkit.controllers.rl.kinds`) load
without gymnasium and stable-baselines3.
"""

from __future__ import annotations

from ...core.lazy import lazy_getattr
from .available import ALGORITHMS, rl_available

_WHERE = {"ActionRepeat": "env", "ScenarioEnv": "env", "observation": "env", "SB3Learner": "learner",
          "SB3Policy": "learner"}

__all__ = ["ALGORITHMS", "ActionRepeat", "SB3Learner", "SB3Policy", "ScenarioEnv", "observation", "rl_available"]


__getattr__ = lazy_getattr(__name__, _WHERE, globals())
