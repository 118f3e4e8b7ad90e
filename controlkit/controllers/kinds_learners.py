"""The learner kinds (fit on the scenario's simulator first): factories and checks.

`controlkit.controllers.registry` names them.
"""

from __future__ import annotations

from ..core.errors import ConfigError, unknown_name

__all__: list[str] = []


def _learned_check(plant, sim, task, s) -> str | None:
    from .sampling import OPTIMIZERS

    if task.cost is None:
        return "learned-mpc minimises the task's cost; the task has none"
    if task.constraints.finite_input_box() is None:
        return "learned-mpc samples inside the task's input box; the task gives no finite bounds"
    if sim.measurement.ny != sim.nx:
        return f"learned-mpc learns on measured states; the scenario measures {sim.measurement.ny} of {sim.nx}"
    if s["optimizer"] not in OPTIMIZERS:
        return f"unknown optimizer {s['optimizer']!r}; expected one of {sorted(OPTIMIZERS)}"
    return None


def _learned(plant, sim, task, rng, **s):
    from ..models.ensemble import EnsembleConfig
    from .sampling.learned import LearnedMPC, LearnedMPCConfig

    ens = dict(s.pop("ensemble", None) or {})
    if "hidden" in ens:
        ens["hidden"] = tuple(ens["hidden"])
    if "gp_drop_inputs" in s:
        s["gp_drop_inputs"] = tuple(s["gp_drop_inputs"])
    cfg = LearnedMPCConfig(**s, **({"ensemble": EnsembleConfig(**{**_ENSEMBLE, **ens})}))
    return LearnedMPC(cfg)


def _gp_mpc(plant, sim, task, rng, **s):
    return _learned(plant, sim, task, rng, model="gp", controller="nmpc", **s)


def _gp_mpc_check(plant, sim, task, s) -> str | None:
    from ..core.plant import SymbolicPlant

    if not hasattr(sim, "plant") or not isinstance(sim.plant, SymbolicPlant):
        return "gp-mpc takes its sizes and input bounds from a CasADi plant; the simulator has none"
    return _learned_check(plant, sim, task, {"optimizer": "mppi"})


_ENSEMBLE = {"hidden": (64, 64), "epochs": 60, "batch_size": 256}


# ---------------------------------------------------------------------------------- PPO / TRPO / SAC
def _rl_check(plant, sim, task, s) -> str | None:
    from .rl import rl_available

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
        from .rl import SB3Learner

        return SB3Learner(algorithm, **s)
    return make


_RL_DEFAULTS = {"total_steps": 200_000, "n_envs": 4, "reward": "cost", "policy_kwargs": {}, "algo_kwargs": {},
                "normalize": False, "eval_every": None, "eval_episodes": 5, "keep_best": True}
#: SAC learns off-policy from one environment (a gradient step per environment step), as sb3 runs it
_SAC_DEFAULTS = {**_RL_DEFAULTS, "n_envs": 1}


# ---------------------------------------------------------------------------------------- MC-PILCO
def _mcpilco_check(plant, sim, task, s) -> str | None:
    if task.cost is None or task.constraints.u_high is None:
        return "mcpilco needs a task cost and input bounds"
    if getattr(task.cost, "time_varying", False):
        from .mcpilco.scenarios import SCENARIOS

        sc = SCENARIOS.get(s.get("preset"))
        if sc is not None and not sc.config.policy.tracking:
            tracking = [n for n, v in SCENARIOS.items() if v.config.policy.tracking]
            return (f"the task tracks a reference, and preset {s['preset']!r} has no tracking policy "
                    f"(presets with one: {tracking})")
    return None


def _mcpilco(plant, sim, task, rng, *, preset, schedule, trials):
    from .mcpilco.scenarios import SCENARIOS, build

    if preset not in SCENARIOS:
        raise unknown_name("MC-PILCO preset", preset, list(SCENARIOS))
    if schedule not in ("paper", "fast", "smoke"):
        raise ConfigError(f"mcpilco schedule must be paper, fast or smoke, got {schedule!r}")
    _, _, trainer = build(preset, smoke_run=schedule == "smoke", fast_run=schedule == "fast", n_trials=trials)
    if task.success is not None:
        trainer.success = task.success
    return trainer
