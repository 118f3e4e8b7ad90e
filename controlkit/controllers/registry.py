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
  then two GP-MPC episodes;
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

__all__ = ["CONTROLLERS", "ControllerKind", "available_controllers", "load_controller", "register_controller"]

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


# ---------------------------------------------------------------------------------------- zero
def _zero(plant, sim, task, rng):
    from .base import ZeroInput

    return ZeroInput(sim.nu)


# ---------------------------------------------------------------------------------------- LQR
def _equilibrium(plant: Any, task: Any) -> tuple[str, np.ndarray, np.ndarray] | None:
    eqs = getattr(plant, "equilibria", lambda: {})() or {}
    if task.target is None or not eqs:
        return None
    angles = set(plant.states.angles)

    def dist(x: np.ndarray) -> float:
        e = np.asarray(x, float) - task.target
        for i in angles:
            e[i] = np.arctan2(np.sin(e[i]), np.cos(e[i]))
        return float(np.linalg.norm(e))

    name, (x, u) = min(eqs.items(), key=lambda kv: dist(kv[1][0]))
    if dist(x) > 1e-6:
        return None
    return name, np.asarray(x, float), np.asarray(u, float)


def _lqr_check(plant, sim, task, s) -> str | None:
    from ..core.plant import SymbolicPlant

    if not isinstance(plant, SymbolicPlant):
        return f"lqr needs a CasADi plant to linearise; {type(plant).__name__} is not one"
    if _equilibrium(plant, task) is None:
        return (f"lqr needs an equilibrium of {plant.name} at the task's target {task.target}; "
                f"the plant has {sorted(getattr(plant, 'equilibria', dict)() or {})}")
    if task.cost is None and (s["q"] is None or s["r"] is None):
        return "lqr takes its weights from the task's cost; the task has none (give q and r)"
    return None


def cost_weights(task: Any, x: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Hessians (Q (nx, nx), R (nu, nu)) of the task's stage cost at (x, u), projected onto PSD matrices."""
    import casadi as ca

    cost = task.cost.at(0)
    xs, us = ca.SX.sym("x", x.size), ca.SX.sym("u", u.size)
    lsym = cost.casadi(xs, us)
    H = ca.Function("h", [xs, us], [ca.hessian(lsym, xs)[0], ca.hessian(lsym, us)[0]])
    Q, R = (np.asarray(m, dtype=np.float64) for m in H(x, u))

    def psd(M: np.ndarray) -> np.ndarray:
        w, V = np.linalg.eigh((M + M.T) / 2)
        return (V * np.clip(w, 0.0, None)) @ V.T

    return psd(Q), psd(R)


def _lqr(plant, sim, task, rng, *, q, r, q_floor, design_scheme, design_substeps):
    from ..core.plant import DiscretizationSpec
    from .lqr import LQR

    _, x_eq, u_eq = _equilibrium(plant, task)
    Q, R = cost_weights(task, x_eq, u_eq) if task.cost is not None else (None, None)
    if q is not None:
        Q = np.diag(np.broadcast_to(np.asarray(q, float), (plant.nx,)))
    if r is not None:
        R = np.diag(np.broadcast_to(np.asarray(r, float), (plant.nu,)))
    elif np.linalg.eigvalsh(R).min() <= 1e-12 * max(1.0, np.abs(Q).max()):
        R = 0.1 * np.eye(plant.nu) * max(np.abs(np.diag(Q)).max(), 1e-12)  # the cost has no input term
    # a cost Hessian is only semi-definite (the Quanser reward has no cart term): a floor on Q keeps
    # every marginal mode (the cart position) detectable, so the Riccati equation has a solution
    Q = Q + q_floor * max(float(np.abs(np.diag(Q)).max()), 1e-12) * np.eye(plant.nx)
    spec = DiscretizationSpec(dt=task.dt, scheme=design_scheme, substeps=design_substeps)
    return LQR.from_plant(plant, x_eq, u_eq, Q, R, spec)


# ---------------------------------------------------------------------------------------- tracking
_RIGID = ("mass_matrix", "bias", "passive", "actuator_moment")


def _tracking_check(needs_model: bool):
    def check(plant, sim, task, s) -> str | None:
        if task.reference is None:
            return "needs a tracking task (Task.reference)"
        if task.reference.shape[1] % 2 or task.reference.shape[1] // 2 != sim.nu:
            return f"needs one actuator per joint: reference has {task.reference.shape[1]} states, {sim.nu} inputs"
        if needs_model and not all(hasattr(plant, a) for a in _RIGID):
            return f"needs a rigid-body model ({', '.join(_RIGID)}); {type(plant).__name__} has none"
        return None
    return check


def _computed_torque(plant, sim, task, rng, *, kp, kd):
    from .computed_torque import ComputedTorque

    lo, hi = task.constraints.u_low, task.constraints.u_high
    return ComputedTorque(plant, task.reference, task.dt, kp, kd,
                          u_low=lo if lo is not None else plant.inputs.low,
                          u_high=hi if hi is not None else plant.inputs.high)


def _pd(plant, sim, task, rng, *, kp, kd):
    from .computed_torque import JointPD

    lo = task.constraints.u_low if task.constraints.u_low is not None else plant.inputs.low
    hi = task.constraints.u_high if task.constraints.u_high is not None else plant.inputs.high
    return JointPD(task.reference, task.dt, kp, kd, u_low=lo, u_high=hi)


# ---------------------------------------------------------------------------------------- NMPC
def _nmpc_check(plant, sim, task, s) -> str | None:
    from ..core.plant import SymbolicPlant

    if not isinstance(plant, SymbolicPlant):
        return f"nmpc needs a CasADi plant as its prediction model; {type(plant).__name__} is not one"
    if task.cost is None:
        return "nmpc minimises the task's cost; the task has none"
    if getattr(task.cost, "time_varying", False):
        return "nmpc here takes regulation tasks (a time-invariant cost)"
    return None


def _nmpc(plant, sim, task, rng, *, solver, horizon, substeps, terminal_weight, max_iter):
    from .mpc import NMPC, NMPCConfig, OCPConfig

    return NMPC(plant, task, NMPCConfig(solver=solver, max_iter=max_iter,
                                        ocp=OCPConfig(horizon=horizon, substeps=substeps,
                                                      terminal_weight=terminal_weight)))


# ---------------------------------------------------------------------------------------- sampling MPC
def _box(plant, task):
    lo = task.constraints.u_low if task.constraints.u_low is not None else getattr(plant.inputs, "low", None)
    hi = task.constraints.u_high if task.constraints.u_high is not None else getattr(plant.inputs, "high", None)
    return lo, hi


def _sampling_check(plant, sim, task, s) -> str | None:
    from ..core.plant import SymbolicPlant
    from .sampling import OPTIMIZERS

    if not isinstance(plant, SymbolicPlant):
        return f"sampling-mpc predicts with a CasADi plant; {type(plant).__name__} is not one"
    if task.cost is None:
        return "sampling-mpc minimises the task's cost; the task has none"
    lo, hi = _box(plant, task)
    if lo is None or hi is None or not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
        return "sampling-mpc samples inside the input box; the task and the plant give no finite bounds"
    if s["optimizer"] not in OPTIMIZERS:
        return f"unknown optimizer {s['optimizer']!r}; expected one of {sorted(OPTIMIZERS)}"
    return None


def _sampling(plant, sim, task, rng, *, optimizer, horizon, knots, budget, options, predict_scheme,
              predict_substeps, terminal_weight):
    from ..core.plant import DiscretizationSpec
    from .sampling import PlantPredictor, SamplingMPC, make_optimizer

    lo, hi = _box(plant, task)
    pred = PlantPredictor(plant, DiscretizationSpec(dt=task.dt, scheme=predict_scheme, substeps=predict_substeps))
    opt = make_optimizer(optimizer, knots or horizon, lo, hi, budget=budget, **dict(options or {}))
    return SamplingMPC(pred, task, opt, horizon=horizon, terminal_weight=terminal_weight,
                       seed=int(rng.integers(2**31)))


def _learned_check(plant, sim, task, s) -> str | None:
    from .sampling import OPTIMIZERS

    if task.cost is None:
        return "learned-mpc minimises the task's cost; the task has none"
    lo, hi = task.constraints.u_low, task.constraints.u_high
    if lo is None or hi is None or not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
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


# ---------------------------------------------------------------------------------------- energy + LQR
def _pendulum_indices(plant) -> tuple[int, int, int] | str:
    """(base, base velocity, pendulum angle) from the equilibria and the velocity pairs, or why not."""
    eqs = getattr(plant, "equilibria", lambda: {})() or {}
    if not {"down", "up"} <= set(eqs):
        return f"needs 'down' and 'up' equilibria; {plant.name} has {sorted(eqs)}"
    differ = np.flatnonzero(~np.isclose(np.asarray(eqs["up"][0], float), np.asarray(eqs["down"][0], float)))
    pairs = dict(plant.states.velocity_pairs())
    if differ.size != 1 or int(differ[0]) not in pairs or len(pairs) != 2:
        return "needs one pendulum angle (the only state where 'up' and 'down' differ) and one actuated base"
    angle = int(differ[0])
    base = next(i for i in pairs if i != angle)
    return base, pairs[base], angle


def _energy_check(plant, sim, task, s) -> str | None:
    from ..core.plant import SymbolicPlant

    if not isinstance(plant, SymbolicPlant) or not hasattr(plant, "energy_expr"):
        return f"energy-lqr needs a CasADi plant with its mechanical energy; {type(plant).__name__} is not one"
    if plant.nu != 1:
        return f"energy-lqr takes one input; {plant.name} has {plant.nu}"
    idx = _pendulum_indices(plant)
    if isinstance(idx, str):
        return "energy-lqr " + idx
    if task.constraints.u_high is None or not np.all(np.isfinite(task.constraints.u_high)):
        return "energy-lqr pumps at the input bound; the task gives none"
    up = dict(plant.equilibria())["up"][0]
    return _lqr_check(plant, sim, _upright_task(task, up), {"q": 1.0, "r": 1.0})


def _upright_task(task, up):
    import dataclasses

    return dataclasses.replace(task, target=np.asarray(up, float))


def _energy(plant, sim, task, rng, *, k_energy, k_base, k_base_velocity, catch_angle, release_angle, kick, q, r):
    from .energy import EnergySwingUp

    base, base_velocity, angle = _pendulum_indices(plant)
    up = dict(plant.equilibria())["up"][0]
    u_max = float(np.min(np.abs(task.constraints.u_high)))
    if q is None:  # Bryson's rule: 0.3 (m or rad) on positions and angles, 1 per second on velocities
        vel = {v for _, v in plant.states.velocity_pairs()}
        q = [1.0 if i in vel else 1 / 0.3**2 for i in range(plant.nx)]
    if r is None:  # ... and half the input bound
        r = 1 / (0.5 * u_max) ** 2
    lqr = _lqr(plant, sim, _upright_task(task, up), rng, q=q, r=r, q_floor=1e-6, design_scheme="rk4",
               design_substeps=4)
    return EnergySwingUp(plant, lqr, base=base, base_velocity=base_velocity, angle=angle,
                         u_max=u_max, k_energy=k_energy, k_base=k_base,
                         k_base_velocity=k_base_velocity, catch_angle=catch_angle, release_angle=release_angle,
                         kick=kick)


# ---------------------------------------------------------------------------------------- PPO / TRPO
def _rl_check(plant, sim, task, s) -> str | None:
    from .rl import rl_available

    why = rl_available()
    if why is not None:
        return why
    lo, hi = task.constraints.u_low, task.constraints.u_high
    if lo is None or hi is None or not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
        return "a model-free learner acts inside the task's input box; the task gives no finite bounds"
    if (task.cost if s["reward"] == "cost" else task.reward) is None:
        return f"reward={s['reward']!r}: the task has no {'cost' if s['reward'] == 'cost' else 'reward'}"
    return None


def _rl(algorithm: str):
    def make(plant, sim, task, rng, **s):
        from .rl import SB3Learner

        return SB3Learner(algorithm, **s)
    return make


_RL_DEFAULTS = {"total_steps": 200_000, "n_envs": 4, "reward": "cost", "policy_kwargs": {}, "algo_kwargs": {}}


# ---------------------------------------------------------------------------------------- MC-PILCO
def _mcpilco_check(plant, sim, task, s) -> str | None:
    if task.cost is None or task.constraints.u_high is None:
        return "mcpilco needs a task cost and input bounds"
    if getattr(task.cost, "time_varying", False):
        return "mcpilco's presets here are for regulation tasks (time-varying costs need the tracking policy)"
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
    "nmpc": ControllerKind("nmpc", _nmpc, {"solver": "rti", "horizon": 50, "substeps": 1, "terminal_weight": 1.0,
                                           "max_iter": 100}, _nmpc_check,
                           description="nonlinear MPC on the nominal plant (multiple shooting; ipopt, sqp or rti)"),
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
    "gp-mpc": ControllerKind(
        "gp-mpc", _gp_mpc,
        {"horizon": 30, "random_steps": None, "iterations": 2, "episode_steps": None, "nmpc": {"solver": "ipopt"},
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

