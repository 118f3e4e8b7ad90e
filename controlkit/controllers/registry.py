"""Controller kinds by name: how `controlkit.compare` builds a controller (or learner) for a scenario.

Each kind is a `ControllerKind`: its settings with their defaults, a ``check`` that says why it
does not fit a scenario (or None), and ``build(settings)``, which returns the factory
``(plant, sim, task, rng) -> Controller | Learner`` of the `ControllerFactory` contract. Plain
controllers are derived from the task, so nobody re-derives an equilibrium or weights by hand:

* ``lqr``: discrete LQR at the plant's equilibrium at the task's target, Q and R the Hessians of
  the task's stage cost there; ``q`` / ``r`` (diagonals) replace them, and where the cost has no
  input term and no ``r`` is given, R = 0.1 · max(diag Q) · I; ``q_floor`` · max(diag Q) · I is
  added to Q (a semi-definite cost Hessian can leave a mode undetectable). Designed on an RK4
  discretisation of the nominal plant (``design_scheme``, ``design_substeps``);
* ``computed-torque`` and ``pd``: joint-space tracking of ``task.reference`` (rigid-body plants);
* ``nmpc``: nonlinear MPC with the task's cost on the nominal plant (`controlkit.controllers.mpc`);
* ``sampling-mpc``: a derivative-free sequence optimiser (``optimizer``: random, cem, mppi, abc,
  cannon; ``budget`` sequences per step) on the nominal plant (`controlkit.controllers.sampling`);
* ``zero``: u = 0, the do-nothing baseline;
* ``learned-mpc``: the learner that runs sampling MPC on an NN ensemble fitted to random data and
  to its own episodes (`controlkit.controllers.sampling.learned`);
* ``energy-lqr``: energy-pumping swing-up switching to the ``lqr`` design near upright
  (`controlkit.controllers.energy`);
* ``ppo`` / ``trpo``: model-free learners (stable-baselines3 / sb3-contrib, the ``rl`` extra)
  on the scenario as a gymnasium environment (`controlkit.controllers.rl`);
* ``gp-mpc``: the same loop with a GP (speed integration) as the model and NMPC on its posterior
  mean written in CasADi (`controlkit.models.gp_mean_function`); by default one random episode,
  then four GP-MPC episodes;
* ``mcpilco``: the MC-PILCO learner with the settings of one of its presets.

More kinds come from the ``controlkit.controllers`` entry point group or `register_controller`.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from importlib.metadata import entry_points
from typing import Any

import numpy as np

from ..core.errors import ConfigError, unknown_name
from .kinds_learners import (
    _RL_DEFAULTS,
    _SAC_DEFAULTS,
    _gp_mpc,
    _gp_mpc_check,
    _learned,
    _learned_check,
    _mcpilco,
    _mcpilco_check,
    _rl,
    _rl_check,
)
from .kinds_model import (
    _computed_torque,
    _energy,
    _energy_check,
    _lqr,
    _lqr_check,
    _nmpc,
    _nmpc_check,
    _pd,
    _sampling,
    _sampling_check,
    _tracking_check,
    _zero,
    cost_weights,
)

__all__ = ["CONTROLLERS", "ControllerKind", "available_controllers", "cost_weights", "load_controller",
           "register_controller"]

CONTROLLER_GROUP = "controlkit.controllers"

Factory = Callable[[Any, Any, Any, np.random.Generator], Any]


@dataclass(frozen=True)
class ControllerKind:
    """A named way to build a controller from a scenario.

    Attributes:
        name: Registry key.
        make: ``make(plant, sim, task, rng, **settings) -> Controller | Learner``.
        defaults: Accepted settings and their defaults (an unknown key is an error).
        check: ``check(plant, sim, task, settings) -> reason | None``: why it cannot run there.
        learner: Whether it is a `Learner` (fit on the simulator first).
        description: One line.
    """

    name: str
    make: Callable[..., Any]
    defaults: Mapping[str, Any] = field(default_factory=dict)
    check: Callable[[Any, Any, Any, Mapping[str, Any]], str | None] = lambda plant, sim, task, s: None
    learner: bool = False
    description: str = ""

    def settings(self, given: Mapping[str, Any] | None = None) -> dict[str, Any]:
        """The defaults updated with ``given``; unknown keys raise `ConfigError` listing the valid ones."""
        given = dict(given or {})
        bad = sorted(set(given) - set(self.defaults))
        if bad:
            raise ConfigError(f"controller kind {self.name!r}: unknown setting(s) {bad}; "
                              f"expected some of {sorted(self.defaults) or '(none)'}")
        return {**self.defaults, **given}

    def build(self, settings: Mapping[str, Any] | None = None) -> Factory:
        """The factory ``(plant, sim, task, rng) -> Controller | Learner`` with these settings."""
        s = self.settings(settings)

        def factory(plant: Any, sim: Any, task: Any, rng: np.random.Generator) -> Any:
            return self.make(plant, sim, task, rng, **s)

        factory.check = lambda plant, sim, task: self.check(plant, sim, task, s)  # type: ignore[attr-defined]
        factory.learner = self.learner  # type: ignore[attr-defined]
        return factory


CONTROLLERS: dict[str, ControllerKind] = {
    "zero": ControllerKind("zero", _zero, description="u = 0: the do-nothing baseline"),
    "lqr": ControllerKind("lqr", _lqr, {"q": None, "r": None, "q_floor": 1e-6, "design_scheme": "rk4",
                                        "design_substeps": 4},
                          _lqr_check,
                          description="discrete LQR at the target equilibrium, weights from the task cost's Hessian"),
    "computed-torque": ControllerKind("computed-torque", _computed_torque, {"kp": 900.0, "kd": 60.0},
                                      _tracking_check(True),
                                      description="inverse dynamics of the plant's own model + PD on the reference"),
    "pd": ControllerKind("pd", _pd, {"kp": 1.0, "kd": 0.01}, _tracking_check(False),
                         description="joint PD on the reference (MC-PILCO's poorly tuned exploration PD)"),
    "nmpc": ControllerKind("nmpc", _nmpc, {"solver": "gn-rti", "horizon": 50, "substeps": 1, "terminal_weight": 1.0,
                                           "max_iter": 100, "compile": False, "convexify_margin": 1e-7,
                                           "qp_solver": "hpipm", "hessian_floor": 1e-2},
                           _nmpc_check,
                           description="nonlinear MPC on the nominal plant (multiple shooting; gn-rti, ipopt, sqp "
                                       "or rti)"),
    "sampling-mpc": ControllerKind(
        "sampling-mpc", _sampling,
        {"optimizer": "mppi", "horizon": 15, "knots": None, "budget": 1000, "options": {}, "predict_scheme": "rk4",
         "predict_substeps": 1, "terminal_weight": 1.0}, _sampling_check,
        description="sampling MPC (random, cem, mppi, abc, cannon) on the nominal CasADi plant"),
    "learned-mpc": ControllerKind(
        "learned-mpc", _learned,
        {"optimizer": "mppi", "horizon": 15, "knots": None, "budget": 300, "optimizer_options": {},
         "random_steps": 500, "iterations": 10, "episode_steps": None, "ensemble": {}, "warm_start": True},
        _learned_check, learner=True,
        description="sampling MPC on an NN ensemble learned in a loop (random data, MPC episodes, refits)"),
    "energy-lqr": ControllerKind(
        "energy-lqr", _energy,
        {"k_energy": 6.0, "k_base": 0.2, "k_base_velocity": 0.2, "catch_angle": 0.5, "release_angle": 1.2,
         "kick": 0.5, "q": None, "r": None}, _energy_check,
        description="energy-pumping swing-up (Åström-Furuta) handing over to LQR near upright"),
    "ppo": ControllerKind("ppo", _rl("ppo"), _RL_DEFAULTS, _rl_check, learner=True,
                          description="PPO (stable-baselines3, the rl extra) on the scenario, reward = -cost"),
    "trpo": ControllerKind("trpo", _rl("trpo"), _RL_DEFAULTS, _rl_check, learner=True,
                           description="TRPO (sb3-contrib, the rl extra) on the scenario, reward = -cost"),
    "sac": ControllerKind("sac", _rl("sac"), _SAC_DEFAULTS, _rl_check, learner=True,
                          description="SAC (stable-baselines3, rl extra; off-policy) on the scenario, reward = -cost"),
    "gp-mpc": ControllerKind(
        "gp-mpc", _gp_mpc,
        {"horizon": 30, "random_steps": None, "iterations": 4, "episode_steps": None, "nmpc": {"solver": "ipopt"},
         "gp_target": "velocity", "gp_drop_inputs": []}, _gp_mpc_check, learner=True,
        description="GP-MPC: NMPC (IPOPT) on a GP's posterior mean in CasADi, learned in a loop from one "
                    "random episode"),
    "mcpilco": ControllerKind("mcpilco", _mcpilco, {"preset": "cartpole-se-p2", "schedule": "fast", "trials": None},
                              _mcpilco_check, learner=True,
                              description="MC-PILCO (GP particles, RBF policy) with one preset's settings"),
}


def register_controller(kind: ControllerKind) -> None:
    """Add a controller kind for this process."""
    CONTROLLERS[kind.name] = kind


def available_controllers() -> list[str]:
    """Sorted names of every controller kind (built in, entry points, registered)."""
    return sorted(set(CONTROLLERS) | {ep.name for ep in entry_points(group=CONTROLLER_GROUP)})


def load_controller(name: str) -> ControllerKind:
    """The controller kind called ``name``."""
    if name in CONTROLLERS:
        return CONTROLLERS[name]
    eps = {ep.name: ep for ep in entry_points(group=CONTROLLER_GROUP)}
    if name not in eps:
        raise unknown_name("controller kind", name, available_controllers())
    kind = eps[name].load()
    if not isinstance(kind, ControllerKind):
        raise ConfigError(f"entry point {name!r} is a {type(kind).__name__}, not a ControllerKind")
    return kind

