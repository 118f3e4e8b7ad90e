"""Sampling MPC on a learned model, learned in a loop: the Quanser course report's experiment.

The loop (Nagabandi et al., "Neural network dynamics for model-based deep reinforcement learning
with model-free fine-tuning", ICRA 2018, as the course report runs it):

1. ``random_steps`` plant steps of uniformly random inputs (episodes of the task's length);
2. fit the model (an `EnsembleDynamicsModel` on standardised state changes, or a GP) on all data;
3. run one MPC episode on the plant with the sampling optimiser on the model; add its data;
4. refit (the ensemble warm-started from its previous weights) and repeat from 3 ``iterations`` times.

Every iteration's randomness comes from (seed, iteration), so a run resumed from its run directory
(`controlkit.controllers.sampling.rundir`) continues bit for bit as the uninterrupted one.
The returned controller is the MPC on the last model; the report holds the plant steps used and
the return of every episode against them.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

from ...core.budget import budget_spent
from ...core.contracts import LearnReport
from ...core.errors import ConfigError, check_int
from ...models.ensemble import EnsembleConfig, EnsembleDynamicsModel
from ...policies.exploration import UniformRandom
from ...rollout import rollout
from ..kind import ControllerKind, config_defaults
from .mpc import SamplingMPC
from .optimizers import OPTIMIZERS, make_optimizer
from .predict import EnsemblePredictor, MeanPredictor
from .rundir import learned_run, load_state, save_state, start_run

__all__ = ["GP_MPC", "LEARNED", "LearnedMPC", "LearnedMPCConfig"]


@dataclass(frozen=True, kw_only=True)
class LearnedMPCConfig:
    """Settings of the learned-model MPC loop.

    Attributes:
        model: ``"ensemble"`` (default) or ``"gp"`` (`GPDynamicsModel` on state changes).
        ensemble: The ensemble's settings.
        random_steps: Plant steps of random inputs before the first model (None: one episode).
        iterations: MPC episodes (each followed by a refit).
        episode_steps: Steps of each MPC episode (default: the task's episode).
        optimizer: Sampling optimiser (see `OPTIMIZERS`).
        budget: Sequences evaluated per control step.
        horizon: Prediction horizon [steps].
        knots: Knots of the input sequence (None: one per step).
        optimizer_options: Options of the optimiser.
        warm_start: Refit the ensemble from its previous weights.
        controller: ``"sampling"`` (the optimiser above on the model) or ``"nmpc"`` (gradient-based
            NMPC on the GP's posterior mean written in CasADi: GP-MPC; needs ``model="gp"``).
        nmpc: `NMPCConfig` settings of GP-MPC (``solver``, ``max_iter``, ``tol``); its horizon is
            ``horizon``.
        gp_target: What the GP learns: ``"velocity"`` (MC-PILCO's speed integration) or ``"delta"``.
        gp_drop_inputs: States left out of the GP's inputs (e.g. a cart position the dynamics do not
            depend on).
        gp_linearize: How GP-MPC's real-time iteration (``gn-rti``) gets the GP mean's values and
            Jacobians at the plan: ``"numpy"`` (`controlkit.models.GPLinearization`, all stages at once)
            or ``"casadi"`` (CasADi expands the mean's graph over the training set: slower, kept as the
            second implementation the first is measured against).
    """

    model: Literal["ensemble", "gp"] = "ensemble"
    ensemble: EnsembleConfig = field(default_factory=lambda: EnsembleConfig(hidden=(64, 64), epochs=60,
                                                                           batch_size=256))
    random_steps: int | None = 500
    iterations: int = 10
    episode_steps: int | None = None
    optimizer: str = "mppi"
    budget: int = 300
    horizon: int = 15
    knots: int | None = None
    optimizer_options: dict[str, Any] = field(default_factory=dict)
    warm_start: bool = True
    controller: Literal["sampling", "nmpc"] = "sampling"
    nmpc: dict[str, Any] = field(default_factory=dict)
    gp_target: Literal["velocity", "delta"] = "delta"
    gp_drop_inputs: tuple[str, ...] = ()
    gp_linearize: Literal["numpy", "casadi"] = "numpy"

    def __post_init__(self) -> None:
        if self.controller not in ("sampling", "nmpc"):
            raise ConfigError(f"controller must be 'sampling' or 'nmpc', got {self.controller!r}")
        if self.controller == "nmpc" and self.model != "gp":
            raise ConfigError("controller='nmpc' (GP-MPC) needs model='gp': the ensemble has no CasADi form")
        if self.gp_target not in ("velocity", "delta"):
            raise ConfigError(f"gp_target must be 'velocity' or 'delta', got {self.gp_target!r}")
        if self.gp_linearize not in ("numpy", "casadi"):
            raise ConfigError(f"gp_linearize must be 'numpy' or 'casadi', got {self.gp_linearize!r}")
        if self.model not in ("ensemble", "gp"):
            raise ConfigError(f"model must be 'ensemble' or 'gp', got {self.model!r}")
        if self.random_steps is not None:
            check_int("random_steps", self.random_steps, low=2)
        check_int("iterations", self.iterations, low=0)
        check_int("budget", self.budget, low=2)
        check_int("horizon", self.horizon, low=1)
        if self.episode_steps is not None:
            check_int("episode_steps", self.episode_steps, low=1)
        if self.optimizer not in OPTIMIZERS:
            raise ConfigError(f"unknown sampling optimiser {self.optimizer!r}; expected one of {sorted(OPTIMIZERS)}")
        # the optimiser's options are checked now, not after the random data has been collected
        make_optimizer(self.optimizer, self.knots or self.horizon, [-1.0], [1.0], budget=self.budget,
                       **dict(self.optimizer_options))

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready settings."""
        return json_ready(dataclasses.asdict(self))


def json_ready(v: Any) -> Any:
    """Tuples as lists, recursively (so a stored config compares equal to a fresh one)."""
    if isinstance(v, dict):
        return {k: json_ready(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [json_ready(x) for x in v]
    return v


def _transitions(traj) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    X = traj.x_hat if traj.x_hat is not None else traj.x
    return X[:-1], traj.u, X[1:]


def _episode_record(traj, task, *, iteration: int, steps: int, extra: dict[str, Any]) -> dict[str, Any]:
    from ...metrics import evaluate

    names = ["total_cost", "success"] + (["task_reward"] if task.reward is not None else [])
    m = evaluate(traj, task, names)
    return {"iteration": iteration, "plant_steps": steps, "interaction_s": steps * task.dt,
            "return": m.get("task_reward"),
            "total_cost": m["total_cost"], "success": m["success"], **extra}


class LearnedMPC:
    """The learned-model MPC loop as a `Learner`.

    Args:
        config: `LearnedMPCConfig`.
        seed: Seed used when ``fit`` gets neither ``rng`` nor ``seed``.
    """

    def __init__(self, config: LearnedMPCConfig | None = None, *, seed: int = 0) -> None:
        self.config = config or LearnedMPCConfig()
        self.seed = int(seed)

    @staticmethod
    def _box(task) -> tuple[np.ndarray, np.ndarray]:
        box = task.constraints.finite_input_box()
        if box is None:
            raise ConfigError("the learned-model MPC samples inside the input box; the task gives no finite bounds")
        return box

    def _new_model(self, sim, seed: int):
        if self.config.model == "ensemble":
            return EnsembleDynamicsModel(sim.states, sim.nu, self.config.ensemble, seed=seed)
        from ...data.features import DeltaTarget, VelocityTarget
        from ...models.gp import GPDynamicsModel

        if self.config.gp_target == "velocity":  # states with no velocity (hidden plate angles): their change
            st = sim.states
            covered = {i for pv in st.velocity_pairs() for i in pv}
            target = VelocityTarget(st, sim.dt, delta=tuple(n for i, n in enumerate(st.names) if i not in covered))
        else:
            target = DeltaTarget(sim.states)
        return GPDynamicsModel(sim.states, sim.nu, target, drop_inputs=tuple(self.config.gp_drop_inputs))

    def _fit_model(self, model, data: dict[str, np.ndarray], warm: bool) -> float:
        t0 = time.perf_counter()
        model.fit(data["X"], data["U"], data["X_next"], warm_start=warm and self.config.warm_start)
        return time.perf_counter() - t0

    def controller(self, model, task, seed: int, plant: Any = None):
        """The MPC on ``model`` with this configuration (GP-MPC needs the ``plant`` for its sizes and bounds)."""
        cfg = self.config
        lo, hi = self._box(task)
        if cfg.controller == "nmpc":
            from ...models.gp_casadi import gp_mean_function
            from ...models.gp_linearize import GPLinearization
            from ..mpc import NMPC, LearnedModel, NMPCConfig, OCPConfig

            # the real-time iteration takes the GP's values and Jacobians from NumPy (milliseconds per
            # step); IPOPT and the SQP differentiate the CasADi function
            mean = gp_mean_function(model)
            # GP-MPC's QPs go through CasADi's HPIPM interface unless its nmpc table says otherwise: the
            # comparison's stored GP-MPC results were computed that way (HPIPM's own interface boxes
            # only the bounded variables, so on the nearly infeasible QPs of a drifted plan it may
            # fail on other steps)
            nmpc = {"qp_solver": "hpipm", **dict(cfg.nmpc)}
            return NMPC(plant, task, NMPCConfig(ocp=OCPConfig(horizon=cfg.horizon), **nmpc),
                        model=LearnedModel(mean, GPLinearization(model)) if cfg.gp_linearize == "numpy" else mean)
        pred = EnsemblePredictor(model) if isinstance(model, EnsembleDynamicsModel) else MeanPredictor(model)
        opt = make_optimizer(cfg.optimizer, cfg.knots or cfg.horizon, lo, hi, budget=cfg.budget,
                             **dict(cfg.optimizer_options))
        return SamplingMPC(pred, task, opt, horizon=cfg.horizon, seed=seed)

    def fit(self, sim, task, *, rng: np.random.Generator | None = None, seed: int | None = None,
            run_dir: str | Path | None = None, progress: bool = False) -> tuple[SamplingMPC, LearnReport]:
        """Run the loop on ``sim`` for ``task``; return the MPC on the final model and the report.

        With ``run_dir`` the run is kept there (one writer at a time: a second process is refused) and
        a finished or interrupted run with the same settings continues from its last iteration.
        """
        if run_dir is None:
            return self._fit(sim, task, rng=rng, seed=seed, run_dir=None, progress=progress)
        with learned_run(Path(run_dir)).lock():
            return self._fit(sim, task, rng=rng, seed=seed, run_dir=run_dir, progress=progress)

    def _random_start(self, sim, ep_task, base: int, lo, hi) -> tuple[dict[str, np.ndarray], Any, list[dict]]:
        """Iteration 0: random-input episodes of the task's length (the last one cut), the first fit."""
        cfg = self.config
        data = {"X": np.zeros((0, sim.nx)), "U": np.zeros((0, sim.nu)), "X_next": np.zeros((0, sim.nx))}
        model = self._new_model(sim, base)
        steps, k = 0, 0
        n_random = cfg.random_steps if cfg.random_steps is not None else ep_task.n_steps
        while steps < n_random:
            g = np.random.default_rng([base, 0, k])
            n = min(ep_task.n_steps, n_random - steps)
            tr = rollout(sim, UniformRandom(hi, u_min=lo, seed=int(g.integers(2**31))),
                         dataclasses.replace(ep_task, duration=n * ep_task.dt), rng=g)
            for key, v in zip(("X", "U", "X_next"), _transitions(tr)):
                data[key] = np.concatenate([data[key], v])
            steps, k = steps + n, k + 1
        fit_s = self._fit_model(model, data, warm=False)
        return data, model, [{"iteration": 0, "plant_steps": steps, "interaction_s": steps * ep_task.dt,
                              "return": None, "total_cost": None, "success": None, "fit_s": fit_s,
                              "episode_s": 0.0, "random_episodes": k}]

    def _fit(self, sim, task, *, rng: np.random.Generator | None, seed: int | None, run_dir: str | Path | None,
             progress: bool) -> tuple[SamplingMPC, LearnReport]:
        cfg = self.config
        t_start = time.perf_counter()
        base = int(rng.integers(2**62)) if rng is not None else (self.seed if seed is None else int(seed))
        lo, hi = self._box(task)
        if sim.measurement.ny != sim.nx:
            raise ConfigError("the learned-model MPC learns on measured states; this simulator measures "
                              f"{sim.measurement.ny} of {sim.nx} ({', '.join(sim.measurement.measured)})")
        ep_task = task if cfg.episode_steps is None else dataclasses.replace(task, duration=cfg.episode_steps * task.dt)
        identity = {"task": task.name, "seed": base, "config": cfg.to_dict()}
        run = Path(run_dir) if run_dir is not None else None
        state = None
        if run is not None:
            start_run(run, identity)
            state = load_state(run)
        if state is not None:
            data, model, log = state
        else:
            data, model, log = self._random_start(sim, ep_task, base, lo, hi)
            if run is not None:
                save_state(run, data, model, log)
        bar = _progress(progress, cfg.iterations, len(log) - 1)
        stopped = None
        for it in range(len(log), cfg.iterations + 1):
            if it > 1 and budget_spent():  # the MPC on the model fitted so far is the deployed one
                stopped = "wall budget"
                break
            g = np.random.default_rng([base, it])
            mpc = self.controller(model, task, seed=int(g.integers(2**31)), plant=sim.plant)
            t0 = time.perf_counter()
            tr = rollout(sim, mpc, ep_task, rng=g)
            ep_s = time.perf_counter() - t0
            for key, v in zip(("X", "U", "X_next"), _transitions(tr)):
                data[key] = np.concatenate([data[key], v])
            fit_s = self._fit_model(model, data, warm=True)
            log.append(_episode_record(tr, task, iteration=it, steps=int(data["X"].shape[0]),
                                       extra={"fit_s": fit_s, "episode_s": ep_s,
                                              "compute_median_s": float(np.median(tr.compute_s)),
                                              "failed_steps": int(np.sum(tr.info.get("failed", 0)))}))
            if run is not None:
                save_state(run, data, model, log)
            if bar is not None:
                bar.update(1)
                bar.set_postfix(cost=f"{log[-1]['total_cost']:.3g}", success=log[-1]["success"])
        if bar is not None:
            bar.close()
        steps = int(data["X"].shape[0])
        report = LearnReport(interaction_s=steps * task.dt, plant_steps=steps, wall_s=time.perf_counter() - t_start,
                             trials=log, extra={"model": model, "run_dir": str(run) if run else None},
                             stopped=stopped)
        return self.controller(model, task, seed=int(np.random.default_rng([base, 2**31]).integers(2**31)),
                               plant=sim.plant), report


def _progress(on: bool, total: int, done: int):
    if not on:
        return None
    from ...core.progress import progress

    return progress(total=total, initial=done, desc="learned MPC", unit="episode")


# ---------------------------------------------------------------------------------------- the kinds
def _learned_check(plant, sim, task, s) -> str | None:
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
    from ...core.plant import SymbolicPlant

    if not hasattr(sim, "plant") or not isinstance(sim.plant, SymbolicPlant):
        return "gp-mpc takes its sizes and input bounds from a CasADi plant; the simulator has none"
    unknown = [n for n in s.get("gp_drop_inputs") or () if n not in sim.states.names]
    if unknown:
        return f"gp_drop_inputs names states the plant does not have: {unknown}; states: {list(sim.states.names)}"
    return _learned_check(plant, sim, task, {"optimizer": "mppi"})


_ENSEMBLE = {"hidden": (64, 64), "epochs": 60, "batch_size": 256}


#: settings of the learned-model loop that are not fixed by the kind (the model and the controller are)
_LEARNED_SETTINGS = config_defaults(LearnedMPCConfig, exclude=("model", "controller", "nmpc", "gp_target",
                                                                "gp_drop_inputs", "gp_linearize", "ensemble"))

#: The ``learned-mpc`` kind: sampling MPC on an NN ensemble learned in a loop; `LearnedMPCConfig`'s defaults.
LEARNED = ControllerKind("learned-mpc", _learned, {**_LEARNED_SETTINGS, "ensemble": {}}, _learned_check,
                         learner=True,
                         description="sampling MPC on an NN ensemble learned in a loop (random data, MPC episodes, "
                                     "refits)")

#: The ``gp-mpc`` kind: NMPC on a GP's posterior mean, one random episode then four GP-MPC episodes. The
#: NMPC is the Gauss-Newton iteration on HPIPM, two QPs per control step and 30 on an episode's first
#: (``nmpc = {solver = "ipopt"}`` for IPOPT; both measured side by side in benchmarks/gp_mpc.py).
GP_MPC = ControllerKind(
    "gp-mpc", _gp_mpc,
    {"horizon": 30, "random_steps": None, "iterations": 4, "episode_steps": None,
     "nmpc": {"solver": "gn-rti", "rti_iterations": 2, "rti_first_iterations": 30},
     "gp_target": "velocity", "gp_drop_inputs": [], "gp_linearize": "numpy"}, _gp_mpc_check, learner=True,
    description="GP-MPC: NMPC (Gauss-Newton iterations on HPIPM) on a GP's posterior mean in CasADi, learned in a "
                "loop from one random episode")
