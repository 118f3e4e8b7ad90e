"""The ``mcpilco`` kind: MC-PILCO with the settings of one of its presets."""

from __future__ import annotations

from ...core.errors import ConfigError, unknown_name
from ..kind import ControllerKind

__all__ = ["KIND"]


def _mcpilco_check(plant, sim, task, s) -> str | None:
    if task.cost is None or task.constraints.u_high is None:
        return "mcpilco needs a task cost and input bounds"
    if getattr(task.cost, "time_varying", False):
        from .experiments import PRESETS

        sc = PRESETS.get(s.get("preset"))
        if sc is not None and not sc.config.policy.tracking:
            tracking = [n for n, v in PRESETS.items() if v.config.policy.tracking]
            return (f"the task tracks a reference, and preset {s['preset']!r} has no tracking policy "
                    f"(presets with one: {tracking})")
    return None


def _mcpilco(plant, sim, task, rng, *, preset, schedule, trials):
    from .experiments import PRESETS, build

    if preset not in PRESETS:
        raise unknown_name("MC-PILCO preset", preset, list(PRESETS))
    if schedule not in ("paper", "fast", "smoke"):
        raise ConfigError(f"mcpilco schedule must be paper, fast or smoke, got {schedule!r}")
    _, _, trainer = build(preset, smoke_run=schedule == "smoke", fast_run=schedule == "fast", n_trials=trials)
    if task.success is not None:
        trainer.success = task.success
    return trainer


KIND = ControllerKind("mcpilco", _mcpilco, {"preset": "cartpole-se-p2", "schedule": "fast", "trials": None},
                      _mcpilco_check, learner=True,
                      description="MC-PILCO (GP particles, RBF policy) with one preset's settings")
