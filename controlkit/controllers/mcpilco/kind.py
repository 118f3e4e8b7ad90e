"""The ``mcpilco`` kind: MC-PILCO with the settings of one of its presets."""

from __future__ import annotations

import functools
from typing import Any

from ...core.errors import ConfigError, UnknownNameError, unknown_name
from ..kind import ControllerKind, same_setting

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


def _trainer(preset: str, schedule: str, trials: int | None) -> Any:
    """The preset's `MCPilco` trainer under the schedule; an unknown preset or schedule raises."""
    from .experiments import PRESETS, build

    if preset not in PRESETS:
        raise unknown_name("MC-PILCO preset", preset, list(PRESETS))
    if schedule not in ("paper", "fast", "smoke"):
        raise ConfigError(f"mcpilco schedule must be paper, fast or smoke, got {schedule!r}")
    return build(preset, smoke_run=schedule == "smoke", fast_run=schedule == "fast", n_trials=trials)[2]


def _mcpilco(plant, sim, task, rng, *, preset, schedule, trials):
    trainer = _trainer(preset, schedule, trials)
    if task.success is not None:
        trainer.success = task.success
    return trainer


def _changed(d: dict[str, Any], default: dict[str, Any]) -> dict[str, Any]:
    """The entries of config dict ``d`` that differ from ``default`` (nested configs: their differing entries)."""
    out = {}
    for k, v in d.items():
        ref = default.get(k)
        if isinstance(v, dict) and isinstance(ref, dict):
            sub = _changed(v, ref)
            if sub:
                out[k] = sub
        elif k not in default or not same_setting(v, ref):
            out[k] = v
    return out


@functools.lru_cache(maxsize=64)
def _resolved(preset: str, schedule: str, trials: int | None) -> dict[str, Any]:
    from .config import MCPilcoConfig

    try:
        cfg = _trainer(preset, schedule, trials).config
    except (ConfigError, UnknownNameError):
        return {}  # refused by the kind when it is built
    return _changed(cfg.to_dict(), MCPilcoConfig().to_dict())


def _mcpilco_resolve(s: dict[str, Any]) -> dict[str, Any]:
    """The preset's MC-PILCO settings under the schedule, where they differ from `MCPilcoConfig`'s defaults.

    A setting MC-PILCO gains later is left out while at its default, so results stored before it
    existed keep their identity; a preset whose contents change gets another.
    """
    return _resolved(s["preset"], s["schedule"], s["trials"])


KIND = ControllerKind("mcpilco", _mcpilco, {"preset": "cartpole-se-p2", "schedule": "fast", "trials": None},
                      _mcpilco_check, learner=True,
                      description="MC-PILCO (GP particles, RBF policy) with one preset's settings",
                      resolve=_mcpilco_resolve)
