"""The ``ppo``, ``trpo`` and ``sac`` kinds (stable-baselines3 / sb3-contrib, the ``rl`` extra).

This module imports neither gymnasium nor torch: without the extra the kinds load and their check
says what is missing. Their defaults are `SB3Learner`'s own (a test compares them).
"""

from __future__ import annotations

from ..kind import ControllerKind
from .available import ALGORITHMS, rl_available

__all__ = ["ALGORITHMS", "PPO", "SAC", "TRPO", "rl_available"]

def _rl_check(plant, sim, task, s) -> str | None:
    why = rl_available()
    if why is not None:
        return why
    if task.constraints.finite_input_box() is None:
        return "a model-free learner acts inside the task's input box; the task gives no finite bounds"
    if (task.cost if s["reward"] == "cost" else task.reward) is None:
        return f"reward={s['reward']!r}: the task has no {'cost' if s['reward'] == 'cost' else 'reward'}"
    return None


def _rl(algorithm: str):
    def make(plant, sim, task, rng, **s):
        from .learner import SB3Learner

        return SB3Learner(algorithm, **s)
    return make


_RL_DEFAULTS = {"total_steps": 200_000, "n_envs": 4, "reward": "cost", "policy_kwargs": {}, "algo_kwargs": {},
                "normalize": False, "eval_every": None, "eval_episodes": 5, "keep_best": True}
#: SAC learns off-policy from one environment (a gradient step per environment step), as sb3 runs it
_SAC_DEFAULTS = {**_RL_DEFAULTS, "n_envs": 1}


PPO = ControllerKind("ppo", _rl("ppo"), _RL_DEFAULTS, _rl_check, learner=True,
                     description="PPO (stable-baselines3, the rl extra) on the scenario, reward = -cost")
TRPO = ControllerKind("trpo", _rl("trpo"), _RL_DEFAULTS, _rl_check, learner=True,
                      description="TRPO (sb3-contrib, the rl extra) on the scenario, reward = -cost")
SAC = ControllerKind("sac", _rl("sac"), _SAC_DEFAULTS, _rl_check, learner=True,
                     description="SAC (stable-baselines3, rl extra; off-policy) on the scenario, reward = -cost")
