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
* ``gp-mpc``: the same loop with a GP (speed integration) as the model and NMPC (Gauss-Newton
  iterations on HPIPM by default) on its posterior mean written in CasADi
  (`controlkit.models.gp_mean_function`); by default one random episode, then four GP-MPC episodes;
* ``mcpilco``: the MC-PILCO learner with the settings of one of its presets.

More kinds come from the ``controlkit.controllers`` entry point group or `register_controller`.
"""

from __future__ import annotations

import importlib
from collections.abc import Iterator, Mapping

from ..core.entry_points import installed
from ..core.errors import ConfigError, unknown_name
from .kind import ControllerKind, Factory
from .lqr import cost_weights

__all__ = ["CONTROLLERS", "ControllerKind", "Factory", "available_controllers", "cost_weights", "load_controller",
           "register_controller"]

CONTROLLER_GROUP = "controlkit.controllers"

#: Where each built-in kind is declared, beside its controller ("module:attribute"); loaded on first use,
#: so that naming the kinds imports neither torch nor the optional extras.
BUILTIN = {
    "zero": "controlkit.controllers.base:ZERO",
    "lqr": "controlkit.controllers.lqr:KIND",
    "computed-torque": "controlkit.controllers.computed_torque:COMPUTED_TORQUE",
    "pd": "controlkit.controllers.computed_torque:PD",
    "nmpc": "controlkit.controllers.mpc.nmpc:KIND",
    "sampling-mpc": "controlkit.controllers.sampling.mpc:KIND",
    "learned-mpc": "controlkit.controllers.sampling.learned:LEARNED",
    "energy-lqr": "controlkit.controllers.energy:KIND",
    "ppo": "controlkit.controllers.rl.kinds:PPO",
    "trpo": "controlkit.controllers.rl.kinds:TRPO",
    "sac": "controlkit.controllers.rl.kinds:SAC",
    "gp-mpc": "controlkit.controllers.sampling.learned:GP_MPC",
    "mcpilco": "controlkit.controllers.mcpilco.kind:KIND",
}

_REGISTERED: dict[str, ControllerKind] = {}


def _load_builtin(name: str) -> ControllerKind:
    module, attr = BUILTIN[name].split(":")
    kind = getattr(importlib.import_module(module), attr)
    if not isinstance(kind, ControllerKind) or kind.name != name:
        raise ConfigError(f"{BUILTIN[name]} is not the ControllerKind {name!r}")
    return kind


class _Kinds(Mapping[str, ControllerKind]):
    """The built-in and registered kinds by name, each loaded when it is first looked up."""

    def __getitem__(self, name: str) -> ControllerKind:
        if name in _REGISTERED:
            return _REGISTERED[name]
        if name in BUILTIN:
            return _load_builtin(name)
        raise KeyError(name)

    def __iter__(self) -> Iterator[str]:
        return iter(dict.fromkeys([*BUILTIN, *_REGISTERED]))

    def __len__(self) -> int:
        return len(set(BUILTIN) | set(_REGISTERED))


#: Every built-in and registered kind (a read-only mapping; `register_controller` adds one).
CONTROLLERS: Mapping[str, ControllerKind] = _Kinds()


def register_controller(kind: ControllerKind) -> None:
    """Add a controller kind for this process."""
    if not isinstance(kind, ControllerKind):
        raise ConfigError(f"register_controller takes a ControllerKind, got {type(kind).__name__}")
    _REGISTERED[kind.name] = kind


def available_controllers() -> list[str]:
    """Sorted names of every controller kind (built in, entry points, registered)."""
    return sorted(set(CONTROLLERS) | set(installed(CONTROLLER_GROUP)))


def load_controller(name: str) -> ControllerKind:
    """The controller kind called ``name``."""
    if name in CONTROLLERS:
        return CONTROLLERS[name]
    eps = installed(CONTROLLER_GROUP)
    if name not in eps:
        raise unknown_name("controller kind", name, available_controllers())
    kind = eps[name].load()
    if not isinstance(kind, ControllerKind):
        raise ConfigError(f"entry point {name!r} is a {type(kind).__name__}, not a ControllerKind")
    return kind
