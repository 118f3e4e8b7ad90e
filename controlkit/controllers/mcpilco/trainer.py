"""MC-PILCO and MC-PILCO4PMS: policy search through GP particles.

``MCPilco(config).fit(sim, task, seed=...)`` runs: exploration rollout → for each trial: fit the GP
model on all data → optimise the policy on M particles (reparameterised GP samples, pathwise
gradients through the whole horizon, Adam, basis dropout, the plateau schedule) → apply the policy
to the plant → append the data. With ``config.pms`` only positions are measured: the same causal
velocity filter runs on the plant and inside every particle, and the GP trains on zero-phase
filtered data.

Every trial writes its artefacts to ``run_dir/trial_XX/`` and then ``run_dir/summary.json``
(atomically); ``resume=True`` restarts after the last finished trial and reproduces an
uninterrupted run bit for bit (every trial draws from its own seed, ``SeedSequence([seed, trial])``).

References:
    Amadio, Dalla Libera, Antonello, Nikovski, Carli, Romeres, "Model-based policy search using
    Monte Carlo gradient estimation with real systems application", IEEE T-RO 38(6), 2022.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import os
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.nn.utils import parameters_to_vector, vector_to_parameters

from ...core.budget import budget_spent
from ...core.contracts import LearnReport
from ...core.errors import ConfigError, NonFiniteError
from ...core.progress import progress as progress_bar
from ...core.task import Task
from ...core.trajectory import Trajectory
from ...data.dataset import TransitionDataset
from ...data.features import VelocityTarget
from ...estimators.kinematic import KinematicKalmanFilter
from ...estimators.lowpass import DifferentiatingFilter
from ...models.gp import GPDynamicsModel, GPFunctionSamples, PhysicsPrior
from ...policies.rbf import RBFPolicy
from ...rollout import rollout
from ...sim.simulator import Simulator
from ..policy import PolicyController
from .config import MCPilcoConfig, PolicyOptConfig
from .particles import _dropout_free_rollout, _ParticleFilter, _ParticleKalman, compiled_particle_step, particle_rollout
from .plant_data import exploration_policy, online_estimator, transitions
from .rundir import (
    RunDirError,
    check_new_run_dir,
    check_resume,
    intact_trials,
    load_trials,
    read_summary,
    run_lock,
    write_start,
    write_trial,
)
from .schedule import PlateauSchedule

__all__ = ["MCPilco", "MCPilcoResult", "particle_rollout"]

log = logging.getLogger(__name__)

SuccessFn = Callable[[Trajectory], bool]


#: Re-initialisations of the policy at one optimisation step, with no finite cost in between, after
#: which the policy optimisation stops with `NonFiniteError` (a model that is non-finite for every
#: policy would otherwise re-initialise forever; a recovering run needed 8 at one step).
_MAX_REINITS = 25


def _trial_seeds(seed: int, trial: int) -> tuple[np.random.Generator, torch.Generator, int]:
    ss = np.random.SeedSequence([seed, trial + 1])
    state = ss.generate_state(2)
    return np.random.default_rng(ss), torch.Generator().manual_seed(int(state[0])), int(state[1])


@dataclass(kw_only=True)
class MCPilcoResult(LearnReport):
    """The `LearnReport` of `MCPilco.fit`, with the learned policy, the GP and every plant rollout."""

    controller: PolicyController
    policy: RBFPolicy
    model: GPDynamicsModel
    rollouts: list[Trajectory]
    run_dir: Path | None


class MCPilco:
    """MC-PILCO trainer.

    Args:
        config: `MCPilcoConfig`.
        prior: Optional physics prior for the GP.
        success: ``success(trajectory) -> bool`` on the true states of a plant rollout.
        name: Scenario name written into the summary.
        model: Instead of the GP of ``config.gp``: ``model(sim) -> DynamicsModel``, a factory of any
            model with ``fit(X, U, X_next)``, ``sample(x, u, eps)``, ``n_outputs``, ``save(dir)`` and
            a ``load(dir)`` class method (the NN ensemble, `EnsembleDynamicsModel`). Refits continue
            from the previous weights where ``fit`` takes ``warm_start``.
    """

    def __init__(self, config: MCPilcoConfig, *, prior: PhysicsPrior | None = None,
                 success: SuccessFn | None = None, name: str = "mcpilco",
                 model: Callable[[Any], Any] | None = None) -> None:
        self.config, self.prior, self.success, self.name = config, prior, success, name
        self.model_factory = model
        #: the trial directory's model folder: "gp" for the GP, "model" for another model
        self._model_dir = "gp" if model is None else "model"

    # ------------------------------------------------------------------ helpers
    def _check(self, sim: Simulator, task: Task) -> None:
        if task.cost is None:
            raise ConfigError(f"task {task.name!r} has no cost; MC-PILCO minimises task.cost")
        if task.constraints.u_high is None:
            raise ConfigError(f"task {task.name!r} needs input bounds (constraints.u_low/u_high) for the policy")
        if not math.isclose(sim.dt, task.dt, rel_tol=1e-12):
            raise ConfigError(f"sim.dt={sim.dt} differs from task.dt={task.dt}")
        if (self.config.exploration == "pd" or self.config.policy.tracking) and task.reference is None:
            raise ConfigError(f"task {task.name!r} has no reference, which the PD exploration and the tracking "
                              "policy follow")
        if self.config.pms is None and not sim.measurement.is_full_state:
            raise ConfigError("the simulator measures only some states; set config.pms for MC-PILCO4PMS")
        sim.plant.states.indices([n for n, _ in self.config.data_limits])  # an unknown name raises, listing them

    def _estimator(self, sim: Simulator) -> DifferentiatingFilter | KinematicKalmanFilter | None:
        return online_estimator(self.config, sim)

    def _transitions(self, traj: Trajectory, sim: Simulator) -> tuple[TransitionDataset, int]:
        return transitions(self.config, traj, sim)

    def _plant_rollout(self, sim, controller, task, rng) -> Trajectory:
        return rollout(sim, controller, task, rng=rng, estimator=self._estimator(sim))

    def _new_model(self, sim: Simulator) -> GPDynamicsModel:
        if self.model_factory is not None:
            return self.model_factory(sim)
        states = sim.plant.states
        target = VelocityTarget(states, sim.dt, delta=self.config.delta_states)
        return GPDynamicsModel(states, sim.plant.nu, target, self.config.gp,
                               prior=self.prior, drop_inputs=self.config.drop_inputs)

    # ------------------------------------------------------------------ policy optimisation
    def optimize_policy(self, model: GPDynamicsModel, policy: RBFPolicy, task: Task, opt_cfg: PolicyOptConfig,
                        rng: np.random.Generator, gen: torch.Generator, *, pms: _ParticleFilter | None = None,
                        progress: bool = False, desc: str = "policy") -> dict[str, Any]:
        """Adam on the mean particle cost with the plateau schedule. Returns the optimisation log."""
        if opt_cfg.horizon_stages:
            return self._optimize_staged(model, policy, task, opt_cfg, rng, gen, pms=pms, progress=progress, desc=desc)
        P, T = opt_cfg.n_particles, task.n_steps
        sched = PlateauSchedule(opt_cfg)
        gate = opt_cfg.stall is not None and opt_cfg.stall.min_success is not None
        if gate and not hasattr(self.success, "fraction"):
            raise ConfigError("stall.min_success needs a trainer success rule with a fraction(t, X, names) method "
                              "(e.g. a scenario's SuccessCriterion)")
        t_grid, names = np.arange(T + 1) * task.dt, tuple(model.states.names)
        quality: list[float] = []
        gate_log: list[tuple[int, float]] = []  # (step, dropout-free fraction) of the "dropout-free" stall gate
        opt = torch.optim.Adam(policy.parameters(), lr=sched.lr)
        costs, stds, lrs, pds = [], [], [], []
        nan_resamples, reinits = 0, []
        crn = opt_cfg.common_random_numbers
        if crn:
            x0_fixed = torch.as_tensor(task.initial_state.sample(rng, P))
            noise_fixed = torch.randn(T, P, model.n_outputs, generator=gen, dtype=torch.float64)
            pms_noise = (torch.randn(T, P, len(pms.pos_idx), generator=gen, dtype=torch.float64)
                         if pms is not None else None)
            dyn_fixed = self._dynamics(model, P, opt_cfg, gen)
        bar = progress_bar(total=opt_cfg.max_steps, enabled=progress, desc=desc, leave=False)
        policy.train()
        if opt_cfg.optimizer == "lbfgs":
            policy.p_dropout = 0.0
            lbfgs = torch.optim.LBFGS(policy.parameters(), lr=1.0, max_iter=opt_cfg.max_steps,
                                      max_eval=opt_cfg.max_steps, line_search_fn="strong_wolfe",
                                      tolerance_grad=1e-9, tolerance_change=1e-9, history_size=20)

            def closure():
                lbfgs.zero_grad()
                _, _, per = particle_rollout(dyn_fixed, policy, task, x0_fixed, gen, noise=noise_fixed, pms=pms,
                                             pms_noise=pms_noise)
                J = per.mean()
                if not torch.isfinite(J):
                    raise FloatingPointError("non-finite particle cost")
                J.backward()
                costs.append(float(J.detach()))
                stds.append(float(per.detach().std()))
                lrs.append(float("nan"))
                pds.append(0.0)
                bar.update(1)
                return J

            best = parameters_to_vector(policy.parameters()).detach().clone()
            try:
                lbfgs.step(closure)
            except FloatingPointError:
                nan_resamples += 1
                vector_to_parameters(best, policy.parameters())
                log.warning("%s: L-BFGS reached a non-finite cost; kept the last good parameters", desc)
            bar.close()
            policy.eval()
            return {"cost": np.array(costs), "cost_std": np.array(stds), "lr": np.array(lrs),
                    "p_dropout": np.array(pds), "events": [], "nan_resamples": nan_resamples,
                    "reinitialised_at": reinits, "steps": len(costs), "compiled": False,
                    "compile_note": "the L-BFGS path runs eager steps" if opt_cfg.compile else ""}
        step_fn, compile_note = None, ""
        if opt_cfg.compile:
            if not crn and opt_cfg.paths is not None:  # no one model object to refer to
                compile_note = "function samples are redrawn every step without common random numbers"
            else:
                step_fn, compile_note = compiled_particle_step(dyn_fixed if crn else model, policy, task, pms=pms)
            if compile_note:
                log.info("%s: compile=True not applied (eager steps): %s", desc, compile_note)
        # With common random numbers and no dropout the objective is deterministic: keep its best iterate.
        keep_best = crn and opt_cfg.keep_best
        best_cost, best_params = math.inf, None
        while not sched.stop:
            policy.p_dropout = sched.p_dropout
            for g in opt.param_groups:
                g["lr"] = sched.lr
            for attempt in range(opt_cfg.max_nan_resamples + 1):
                if crn:
                    x0, noise, pn, dyn = x0_fixed, noise_fixed, pms_noise, dyn_fixed
                else:
                    x0, noise, pn = torch.as_tensor(task.initial_state.sample(rng, P)), None, None
                    dyn = self._dynamics(model, P, opt_cfg, gen)
                masks = None
                if sched.p_dropout > 0:
                    keep = torch.rand(T, P, policy.config.n_basis, generator=gen, dtype=torch.float64)
                    masks = (keep >= sched.p_dropout).to(torch.float64) / (1 - sched.p_dropout)
                if step_fn is not None:
                    try:
                        xs, _, per = particle_rollout(dyn, policy, task, x0, gen, noise=noise, dropout_masks=masks,
                                                      step=step_fn)
                    except Exception as e:
                        # inductor needs a working C++ toolchain (and compiles again on a new graph):
                        # say so, record it and redo the step eagerly, which raises if the error is ours
                        step_fn = None
                        msg = (str(e).strip().splitlines() or [""])[0][:200]
                        compile_note = (f"the compiled step failed at step {sched.steps} ({type(e).__name__}: {msg}); "
                                        "eager steps from there")
                        log.warning("%s: %s", desc, compile_note)
                if step_fn is None:
                    xs, _, per = particle_rollout(dyn, policy, task, x0, gen, noise=noise, pms=pms, pms_noise=pn,
                                                  dropout_masks=masks)
                if torch.all(torch.isfinite(per)):
                    break
                nan_resamples += 1
                log.warning("%s: non-finite particle cost at step %d, resampling (%d)", desc, sched.steps, attempt + 1)
            else:
                reinits.append(sched.steps)
                if len(reinits) > _MAX_REINITS and reinits[-_MAX_REINITS - 1] == sched.steps:
                    raise NonFiniteError(
                        f"{desc}: the particle cost stayed non-finite at step {sched.steps} through "
                        f"{_MAX_REINITS} policy re-initialisations of {opt_cfg.max_nan_resamples + 1} draws each: "
                        "the model's predictions are non-finite there, whatever the policy")
                log.warning("%s: cost stayed non-finite after %d resamples; re-initialising the policy",
                            desc, opt_cfg.max_nan_resamples)
                policy.reinitialize(gen)
                opt = torch.optim.Adam(policy.parameters(), lr=sched.lr)
                continue
            J = per.mean()
            c, s = float(J.detach()), float(per.detach().std())
            if keep_best and c < best_cost:
                best_cost, best_params = c, parameters_to_vector(policy.parameters()).detach().clone()
            opt.zero_grad()
            J.backward()
            opt.step()
            costs.append(c)
            stds.append(s)
            lrs.append(sched.lr)
            pds.append(sched.p_dropout)
            if gate and opt_cfg.stall is not None and opt_cfg.stall.gate == "dropout-free":
                def q(steps=sched.steps + 1) -> float:  # the deployed policy's fraction, on demand
                    v = self._dropout_free_fraction(dyn_fixed, policy, task, x0_fixed, noise_fixed, pms, pms_noise,
                                                    t_grid, names)
                    gate_log.append((steps, v))
                    return v
            else:
                q = self.success.fraction(t_grid, xs.detach().numpy(), names, task.reference) if gate else None
                if q is not None:
                    quality.append(q)
            sched.update(c, s / math.sqrt(P), q)
            bar.update(1)
            bar.set_postfix(cost=f"{c:.3f}", lr=f"{sched.lr:.4f}", p=f"{sched.p_dropout:.3f}")
        bar.close()
        if best_params is not None:
            # The best cost may have been seen with dropout on: compare it with the last iterate on
            # the same common random numbers, dropout off, and keep the better of the two.
            def dropout_free_cost() -> float:
                per = _dropout_free_rollout(dyn_fixed, policy, task, x0_fixed, noise_fixed, pms, pms_noise)[1]
                return float(per.mean())

            last = parameters_to_vector(policy.parameters()).detach().clone()
            c_last = dropout_free_cost()
            vector_to_parameters(best_params, policy.parameters())
            if dropout_free_cost() > c_last:
                vector_to_parameters(last, policy.parameters())
        policy.eval()
        return {"cost": np.array(costs), "cost_std": np.array(stds), "lr": np.array(lrs), "p_dropout": np.array(pds),
                "model_success": np.array(quality), "gate_checks": np.array(gate_log, dtype=np.float64).reshape(-1, 2),
                "events": sched.events, "nan_resamples": nan_resamples,
                "reinitialised_at": reinits,
                "steps": sched.steps, "compiled": step_fn is not None, "compile_note": compile_note}

    def _optimize_staged(self, model, policy, task, opt_cfg, rng, gen, *, pms, progress, desc) -> dict[str, Any]:
        """`optimize_policy` over ``opt_cfg.horizon_stages``, then the full horizon; one merged log.

        Each stage is a plain run of ``horizon_stage_steps`` steps (no early stop, no success gate:
        the success window need not fit a short horizon), warm-started from the previous one; the
        log's ``horizon_steps`` says which horizon every step used, ``stages`` where each began.
        """
        full = dataclasses.replace(opt_cfg, horizon_stages=())
        for h in opt_cfg.horizon_stages:
            if h >= task.duration:
                raise ConfigError(f"horizon stage {h} s is not shorter than the task's {task.duration} s horizon")
        stage_cfg = dataclasses.replace(full, max_steps=opt_cfg.horizon_stage_steps, stall=None,
                                        min_steps=opt_cfg.horizon_stage_steps)
        runs: list[tuple[int, dict[str, Any]]] = []
        for h in opt_cfg.horizon_stages:
            stage_task = dataclasses.replace(task, duration=h)
            runs.append((stage_task.n_steps, self.optimize_policy(model, policy, stage_task, stage_cfg, rng, gen,
                                                                  pms=pms, progress=progress,
                                                                  desc=f"{desc} ({h:g} s)")))
        runs.append((task.n_steps, self.optimize_policy(model, policy, task, full, rng, gen, pms=pms,
                                                        progress=progress, desc=desc)))
        last = runs[-1][1]
        out = {k: np.concatenate([r[k] for _, r in runs]) for k in ("cost", "cost_std", "lr", "p_dropout")}
        out["horizon_steps"] = np.concatenate([np.full(r["steps"], n) for n, r in runs])
        out["stages"] = np.cumsum([0] + [r["steps"] for _, r in runs[:-1]])
        out["model_success"] = last["model_success"]
        gc = np.array(last["gate_checks"], dtype=np.float64).reshape(-1, 2)
        gc[:, 0] += out["stages"][-1]  # the full-horizon run's first step
        out["gate_checks"] = gc
        events, start = [], 0
        for n, r in runs:
            events.append({"step": start, "horizon_steps": int(n), "stage": True})
            events += [{**e, "step": e["step"] + start} for e in r["events"]]
            start += r["steps"]
        out["compiled"] = all(r.get("compiled", False) for _, r in runs)
        out["compile_note"] = "; ".join(dict.fromkeys(r["compile_note"] for _, r in runs if r.get("compile_note")))
        out.update(events=events, steps=start, nan_resamples=sum(r["nan_resamples"] for _, r in runs),
                   reinitialised_at=[s0 + i for s0, (_, r) in zip(out["stages"], runs) for i in r["reinitialised_at"]])
        return out

    @staticmethod
    def _fit(model: Any, X: np.ndarray, U: np.ndarray, Xn: np.ndarray, gen: torch.Generator, trial: int) -> None:
        if isinstance(model, GPDynamicsModel):
            model.fit(X, U, Xn, generator=gen)
        elif trial > 0:  # fitted at the previous trial (or loaded from it on resume): continue from its weights
            model.fit(X, U, Xn, warm_start=True)
        else:
            model.fit(X, U, Xn)

    @staticmethod
    def _dynamics(model: GPDynamicsModel, P: int, opt_cfg: PolicyOptConfig,
                  gen: torch.Generator) -> GPDynamicsModel | GPFunctionSamples:
        """What the particles step through: the model (per-step draws) or P function samples of it."""
        if opt_cfg.paths is not None:
            if not hasattr(model, "draw_paths"):
                raise ConfigError(f"paths draws GP function samples; {type(model).__name__} has none")
            return model.draw_paths(P, gen, n_features=opt_cfg.paths.n_features)
        return model

    def _dropout_free_fraction(self, model, policy, task, x0, noise, pms, pms_noise, t_grid, names) -> float:
        """Success fraction of the common-random-number particles under the policy without dropout.

        No gradients; the policy is left in train mode.
        """
        xs = _dropout_free_rollout(model, policy, task, x0, noise, pms, pms_noise)[0]
        return self.success.fraction(t_grid, xs.numpy(), names, task.reference)

    # ------------------------------------------------------------------ the loop
    def fit(self, sim: Simulator, task: Task, *, rng: np.random.Generator | None = None, seed: int | None = None,
            run_dir: str | os.PathLike[str] | None = None, resume: bool = False,
            progress: bool = True) -> tuple[PolicyController, MCPilcoResult]:
        """Run MC-PILCO on ``sim`` for ``task`` (the `Learner` contract).

        Args:
            sim: The plant simulator (its measurement model says what is measured, with noise).
            task: Timing, initial-state distribution, cost and input bounds.
            rng: Where the run's seed comes from (one integer drawn), when ``seed`` is not given.
            seed: Seed of every random choice (exploration, particles, policy initialisation);
                trial k draws from ``SeedSequence([seed, k + 1])``, so a resumed run is the same.
                Default: drawn from ``rng``, else 0.
            run_dir: Where artefacts go (None: nothing is written).
            resume: Continue a run in ``run_dir`` after its last finished trial.
            progress: Progress bars on trials and optimisation steps.

        Returns:
            (the deployed policy controller, `MCPilcoResult`: the `LearnReport` with the policy, the
            model, per-trial summaries and rollouts).
        """
        wall0 = time.perf_counter()
        if seed is None:
            seed = int(rng.integers(2**31)) if rng is not None else 0
        self._check(sim, task)
        out = Path(run_dir) if run_dir is not None else None
        if out is None:
            return self._run(sim, task, seed, None, resume, progress, wall0)
        if check_new_run_dir(out) and not resume:
            raise RunDirError(f"{out} already holds an MC-PILCO run; resume it (resume=True, the CLI's --resume) or "
                              "choose another directory")
        with run_lock(out):
            return self._run(sim, task, seed, out, resume, progress, wall0)

    def _run(self, sim: Simulator, task: Task, seed: int, out: Path | None, resume: bool, progress: bool,
             wall0: float) -> tuple[PolicyController, MCPilcoResult]:
        cfg = self.config
        u_max = np.asarray(task.constraints.u_high, dtype=np.float64)
        if out is not None:
            out.mkdir(parents=True, exist_ok=True)
        summary: dict[str, Any] = {"scenario": self.name, "seed": seed, "trials": []}
        rollouts: list[Trajectory] = []
        pms = None
        if cfg.pms is not None:
            st = sim.plant.states
            pos = [p for p, v in st.velocity_pairs() if st.names[p] in sim.measurement.measured]
            vel = [v for p, v in st.velocity_pairs() if st.names[p] in sim.measurement.measured]
            est = self._estimator(sim)
            pms = (_ParticleKalman(est, task.n_steps) if isinstance(est, KinematicKalmanFilter)
                   else _ParticleFilter(est, pos, vel, sim.measurement.noise_std))
        _, gen0, _ = _trial_seeds(seed, -1)
        policy = RBFPolicy(sim.plant.states, u_max, cfg.policy, generator=gen0,
                           reference=task.reference if cfg.policy.tracking else None)
        model = self._new_model(sim)
        start = 0
        identity = {"scenario": self.name, "seed": seed, "config": cfg.to_dict(), "task": task.name}
        if out is not None and resume:
            check_resume(out, identity)
        if resume and out is not None and (out / "summary.json").exists():
            summary = read_summary(out)
            start = intact_trials(out, summary)
            if start < len(summary["trials"]):
                log.warning("%s: trials %d..%d have no directory; they are run again", out, start,
                            len(summary["trials"]) - 1)
                summary["trials"] = summary["trials"][:start]
            if start:
                load_model = ((lambda d: GPDynamicsModel.load(d, prior=self.prior)) if self.model_factory is None
                              else type(model).load)
                data, model, rollouts = load_trials(out, start, policy, load_model, self._model_dir)
                interaction = summary["trials"][-1]["interaction_s"]
                log.info("resuming %s after trial %d", out, start - 1)
        if start == 0:
            rng_e, _, seed_e = _trial_seeds(seed, -1)
            expl = exploration_policy(cfg, task, u_max, seed_e)
            expl_task = dataclasses.replace(task, duration=cfg.exploration_duration, name=task.name + "/exploration")
            expl_traj = self._plant_rollout(sim, expl, expl_task, rng_e)
            data, left_out = self._transitions(expl_traj, sim)
            if not len(data):
                raise ConfigError(f"data_limits {cfg.data_limits} leave out every transition of the exploration; "
                                  "raise the limits")
            if left_out:
                log.info("exploration: %d transitions reach data_limits and are left out", left_out)
                summary["exploration_left_out"] = left_out
            interaction = cfg.exploration_duration
            if out is not None:
                write_start(out, identity, expl_traj, summary, states=sim.plant.states, u_max=u_max,
                            prior=self.prior.describe() if self.prior else None)
        stopped = None
        for trial in progress_bar(range(start, cfg.n_trials), enabled=progress, desc=f"{self.name} seed {seed}",
                                  unit="trial"):
            if trial > 0 and budget_spent():  # the policy of the last finished trial is the deployed one
                stopped = "wall budget"
                log.info("%s: the wall budget is spent; stopping after trial %d", self.name, trial - 1)
                break
            rng, gen, _ = _trial_seeds(seed, trial)
            t0 = time.perf_counter()
            X, U, Xn = data.arrays()
            self._fit(model, X, U, Xn, gen, trial)
            fit_s = time.perf_counter() - t0
            t0 = time.perf_counter()
            opt_log = self.optimize_policy(model, policy, task, cfg.policy_opt_for(trial), rng, gen, pms=pms,
                                           progress=progress, desc=f"trial {trial}")
            policy_s = time.perf_counter() - t0
            with torch.no_grad():
                policy.eval()
                P_eval = cfg.policy_opt_for(trial).n_particles
                x0_eval = torch.as_tensor(task.initial_state.sample(rng, P_eval))
                dyn = self._dynamics(model, P_eval, cfg.policy_opt_for(trial), gen)
                xs, _, per = particle_rollout(dyn, policy, task, x0_eval, gen, pms=pms)
            controller = PolicyController(policy, task.dt)
            traj = self._plant_rollout(sim, controller, task, rng)
            rollouts.append(traj)
            new, left_out = self._transitions(traj, sim)
            data = data.append(new)
            interaction += task.duration
            ok = bool(self.success(traj, task.reference)) if self.success is not None else None
            row = {"trial": trial, "particle_cost": float(per.mean()), "particle_cost_std": float(per.std()),
                   "rollout_cost": traj.total_cost, "success": ok, "interaction_s": interaction, "fit_s": fit_s,
                   "policy_s": policy_s, "policy_steps": opt_log["steps"],
                   "n_kept": model.fit_log.get("n_kept", len(X)), "left_out": left_out,
                   "nan_resamples": opt_log["nan_resamples"], "reinitialised_at": opt_log["reinitialised_at"],
                   "schedule_events": opt_log["events"],
                   "compiled": opt_log.get("compiled", False), "compile_note": opt_log.get("compile_note", ""),
                   "final_lr": float(opt_log["lr"][-1]) if opt_log["steps"] else None}
            summary["trials"].append(row)
            log.info("trial %d: particle cost %.3f, rollout cost %.3f, success %s", trial, row["particle_cost"],
                     row["rollout_cost"], ok)
            if out is not None:
                n_snap = min(cfg.policy_opt_for(trial).n_snapshot_particles, xs.shape[1])
                write_trial(out, trial, summary, data=data, rollout=traj, model=model, model_dir=self._model_dir,
                            policy=policy, opt_log=opt_log, particles=xs[:, :n_snap].numpy(), dt=task.dt)
        policy.eval()
        controller = PolicyController(policy, task.dt)
        trials = summary["trials"]
        interaction_s = float(trials[-1]["interaction_s"]) if trials else float(cfg.exploration_duration)
        report = MCPilcoResult(interaction_s=interaction_s, plant_steps=round(interaction_s / task.dt),
                               wall_s=time.perf_counter() - wall0, trials=trials, controller=controller,
                               policy=policy, model=model, rollouts=rollouts, run_dir=out, stopped=stopped)
        return controller, report
