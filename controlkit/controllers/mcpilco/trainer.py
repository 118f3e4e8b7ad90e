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
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from ...core.budget import budget_spent
from ...core.contracts import LearnReport
from ...core.costs import BarrierCost
from ...core.errors import ConfigError
from ...core.progress import progress as progress_bar
from ...core.task import Task
from ...core.trajectory import Trajectory
from ...data.dataset import TransitionDataset
from ...data.features import VelocityTarget
from ...estimators.batched import BatchedDifferentiatingFilter, BatchedKinematicKalman
from ...estimators.kinematic import KinematicKalmanFilter
from ...estimators.lowpass import DifferentiatingFilter
from ...models.gp import GPDynamicsModel, PhysicsPrior
from ...policies.rbf import RBFPolicy
from ...rollout import rollout
from ...sim.simulator import Simulator
from ..policy import PolicyController
from .config import MCPilcoConfig, PolicyOptConfig
from .optimize import (
    OptimLog,
    ParticleObjective,
    SuccessGate,
    SuccessRule,
    adam_plateau,
    lbfgs,
    particle_dynamics,
    staged,
)
from .particles import ParticleEstimator, particle_rollout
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

__all__ = ["MCPilco", "MCPilcoResult", "particle_rollout"]

log = logging.getLogger(__name__)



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


@dataclass
class _Run:
    """The state of one `MCPilco.fit`: what the trials read and extend."""

    seed: int
    out: Path | None
    u_max: np.ndarray
    pms: Any
    policy: RBFPolicy
    model: Any
    identity: dict[str, Any]
    summary: dict[str, Any]
    start: int = 0
    data: TransitionDataset | None = None
    rollouts: list[Trajectory] = field(default_factory=list)
    interaction: float = 0.0


class MCPilco:
    """MC-PILCO trainer.

    Args:
        config: `MCPilcoConfig`.
        prior: Optional physics prior for the GP.
        success: The plant rollout's success rule (`SuccessRule`: ``success(trajectory, reference) -> bool``,
            and ``fraction`` on particles for the success gate).
        name: Scenario name written into the summary.
        model: Instead of the GP of ``config.gp``: ``model(sim) -> DynamicsModel``, a factory of any
            model with ``fit(X, U, X_next)``, ``sample(x, u, eps)``, ``n_outputs``, ``save(dir)`` and
            a ``load(dir)`` class method (the NN ensemble, `EnsembleDynamicsModel`). Refits continue
            from the previous weights where ``fit`` takes ``warm_start``.
    """

    def __init__(self, config: MCPilcoConfig, *, prior: PhysicsPrior | None = None,
                 success: SuccessRule | None = None, name: str = "mcpilco",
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
        self.learning_task(sim, task)  # an unknown state, or barriers on a time-varying cost, raise before any run

    def learning_task(self, sim: Simulator, task: Task) -> Task:
        """The task the policy is optimised on: ``task`` with `MCPilcoConfig.cost_barriers` added to its cost."""
        if not self.config.cost_barriers:
            return task
        idx = sim.plant.states.indices([n for n, _ in self.config.cost_barriers])
        cost = BarrierCost(task.cost, {i: b for i, (_, b) in zip(idx, self.config.cost_barriers)},
                           steepness=self.config.barrier_steepness)
        return dataclasses.replace(task, cost=cost)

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
                        rng: np.random.Generator, gen: torch.Generator, *, pms: ParticleEstimator | None = None,
                        progress: bool = False, desc: str = "policy") -> OptimLog:
        """Minimise the mean particle cost of ``policy`` (`controlkit.controllers.mcpilco.optimize`).

        Adam under the plateau schedule (L-BFGS with ``optimizer="lbfgs"``), over the horizon
        curriculum of ``horizon_stages`` first where there is one. Returns the `OptimLog`.
        """
        if opt_cfg.horizon_stages:
            return self._optimize_staged(model, policy, task, opt_cfg, rng, gen, pms=pms, progress=progress, desc=desc)
        gated = opt_cfg.stall is not None and opt_cfg.stall.min_success is not None
        if gated and not hasattr(self.success, "fraction"):
            raise ConfigError("stall.min_success needs a trainer success rule with a fraction(t, X, names) method "
                              "(e.g. a scenario's SuccessCriterion)")
        obj = ParticleObjective(model, policy, task, opt_cfg, rng, gen, pms=pms)
        bar = progress_bar(total=opt_cfg.max_steps, enabled=progress, desc=desc, leave=False)
        policy.train()
        try:
            if opt_cfg.optimizer == "lbfgs":
                return lbfgs(obj, bar, desc)
            gate = SuccessGate(self.success, obj, mode=opt_cfg.stall.gate) if gated else None
            return adam_plateau(obj, bar, desc, gate)
        finally:
            bar.close()
            policy.eval()

    def _optimize_staged(self, model, policy, task, opt_cfg, rng, gen, *, pms, progress, desc) -> OptimLog:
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
        runs: list[tuple[int, OptimLog]] = []
        for h in opt_cfg.horizon_stages:
            stage_task = dataclasses.replace(task, duration=h)
            runs.append((stage_task.n_steps, self.optimize_policy(model, policy, stage_task, stage_cfg, rng, gen,
                                                                  pms=pms, progress=progress,
                                                                  desc=f"{desc} ({h:g} s)")))
        runs.append((task.n_steps, self.optimize_policy(model, policy, task, full, rng, gen, pms=pms,
                                                        progress=progress, desc=desc)))
        return staged(runs)

    @staticmethod
    def _fit(model: Any, X: np.ndarray, U: np.ndarray, Xn: np.ndarray, gen: torch.Generator, trial: int) -> None:
        # from trial 1 on the model was fitted at the previous trial (or loaded from it on resume)
        model.fit(X, U, Xn, generator=gen, warm_start=trial > 0)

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

    def _particle_filter(self, sim: Simulator, task: Task) -> ParticleEstimator | None:
        """MC-PILCO4PMS: the particles' copy of the online estimator (None when every state is measured)."""
        if self.config.pms is None:
            return None
        st = sim.plant.states
        pos = [p for p, v in st.velocity_pairs() if st.names[p] in sim.measurement.measured]
        vel = [v for p, v in st.velocity_pairs() if st.names[p] in sim.measurement.measured]
        est = self._estimator(sim)
        return (BatchedKinematicKalman(est, task.n_steps) if isinstance(est, KinematicKalmanFilter)
                else BatchedDifferentiatingFilter(est, pos, vel, sim.measurement.noise_std))

    def _start(self, run: _Run, sim: Simulator, task: Task, resume: bool) -> None:
        """Resume ``run`` after its last intact trial, or explore the plant and write the run's start."""
        cfg, out = self.config, run.out
        if out is not None and resume:
            check_resume(out, run.identity)
        if resume and out is not None and (out / "summary.json").exists():
            run.summary = read_summary(out)
            run.start = intact_trials(out, run.summary)
            if run.start < len(run.summary["trials"]):
                log.warning("%s: trials %d..%d have no directory; they are run again", out, run.start,
                            len(run.summary["trials"]) - 1)
                run.summary["trials"] = run.summary["trials"][:run.start]
            if run.start:
                load_model = ((lambda d: GPDynamicsModel.load(d, prior=self.prior)) if self.model_factory is None
                              else type(run.model).load)
                run.data, run.model, run.rollouts = load_trials(out, run.start, run.policy, load_model,
                                                                self._model_dir)
                run.interaction = run.summary["trials"][-1]["interaction_s"]
                log.info("resuming %s after trial %d", out, run.start - 1)
                return
        rng_e, _, seed_e = _trial_seeds(run.seed, -1)
        expl = exploration_policy(cfg, task, run.u_max, seed_e)
        expl_task = dataclasses.replace(task, duration=cfg.exploration_duration, name=task.name + "/exploration")
        expl_traj = self._plant_rollout(sim, expl, expl_task, rng_e)
        run.data, left_out = self._transitions(expl_traj, sim)
        if not len(run.data):
            raise ConfigError(f"data_limits {cfg.data_limits} leave out every transition of the exploration; "
                              "raise the limits")
        if left_out:
            log.info("exploration: %d transitions reach data_limits and are left out", left_out)
            run.summary["exploration_left_out"] = left_out
        run.interaction = cfg.exploration_duration
        if out is not None:
            write_start(out, run.identity, expl_traj, run.summary, states=sim.plant.states, u_max=run.u_max,
                        prior=self.prior.describe() if self.prior else None)

    def _trial(self, run: _Run, trial: int, sim: Simulator, task: Task, progress: bool) -> None:
        """One trial: fit the model on the data so far, optimise the policy, roll it out on the plant, record."""
        cfg, model, policy = self.config, run.model, run.policy
        opt_cfg = cfg.policy_opt_for(trial)
        rng, gen, _ = _trial_seeds(run.seed, trial)
        previous = ({k: v.detach().clone() for k, v in policy.state_dict().items()}
                    if cfg.keep_previous and trial > 0 else None)
        t0 = time.perf_counter()
        X, U, Xn = run.data.arrays()
        self._fit(model, X, U, Xn, gen, trial)
        fit_s = time.perf_counter() - t0
        t0 = time.perf_counter()
        learn = self.learning_task(sim, task)
        opt_log = self.optimize_policy(model, policy, learn, opt_cfg, rng, gen, pms=run.pms, progress=progress,
                                       desc=f"trial {trial}")
        policy_s = time.perf_counter() - t0
        with torch.no_grad():
            policy.eval()
            x0_eval = torch.as_tensor(task.initial_state.sample(rng, opt_cfg.n_particles))
            dyn = particle_dynamics(model, opt_cfg.n_particles, opt_cfg, gen)
            draw = gen.get_state()
            xs, _, per = particle_rollout(dyn, policy, learn, x0_eval, gen, pms=run.pms)
            kept = previous_cost = None
            new_cost = float(per.mean())
            if previous is not None:
                xs, per, previous_cost, kept = self._keep_previous(policy, previous, dyn, learn, x0_eval, gen, draw,
                                                                   run.pms, xs, per, new_cost)
        traj = self._plant_rollout(sim, PolicyController(policy, task.dt), task, rng)
        run.rollouts.append(traj)
        new, left_out = self._transitions(traj, sim)
        run.data = run.data.append(new)
        run.interaction += task.duration
        ok = bool(self.success(traj, task.reference)) if self.success is not None else None
        row = {"trial": trial, "particle_cost": float(per.mean()), "particle_cost_std": float(per.std()),
               "rollout_cost": traj.total_cost, "success": ok, "interaction_s": run.interaction, "fit_s": fit_s,
               "policy_s": policy_s, "policy_steps": opt_log.steps,
               "n_kept": model.fit_log.get("n_kept", len(X)), "left_out": left_out,
               "nan_resamples": opt_log.nan_resamples, "reinitialised_at": opt_log.reinitialised_at,
               "schedule_events": opt_log.events, "compiled": opt_log.compiled, "compile_note": opt_log.compile_note,
               "final_lr": float(opt_log.lr[-1]) if opt_log.steps else None}
        if previous is not None:
            row.update(previous_particle_cost=previous_cost, new_particle_cost=new_cost, kept_previous=kept)
        run.summary["trials"].append(row)
        log.info("trial %d: particle cost %.3f, rollout cost %.3f, success %s", trial, row["particle_cost"],
                 row["rollout_cost"], ok)
        if run.out is not None:
            n_snap = min(opt_cfg.n_snapshot_particles, xs.shape[1])
            write_trial(run.out, trial, run.summary, data=run.data, rollout=traj, model=model,
                        model_dir=self._model_dir, policy=policy, opt_log=opt_log,
                        particles=xs[:, :n_snap].numpy(), dt=task.dt)

    @staticmethod
    def _keep_previous(policy, previous, dyn, task, x0, gen, draw, pms, xs, per, new_cost):
        """`MCPilcoConfig.keep_previous`: the previous policy on the same draw as the new one's.

        ``xs``, ``per`` and ``new_cost`` are the new policy's states, per-particle costs and mean cost.

        Returns (states, per-particle costs) of the policy now in ``policy``, the previous policy's
        mean cost, and whether the previous policy was put back (a strictly lower mean cost).
        """
        new = {k: v.detach().clone() for k, v in policy.state_dict().items()}
        policy.load_state_dict(previous)
        gen.set_state(draw)  # the same model noise (and PMS noise) as the new policy's rollout
        xs_p, _, per_p = particle_rollout(dyn, policy, task, x0, gen, pms=pms)
        cost = float(per_p.mean())
        if cost < new_cost:
            log.info("the previous policy's particle cost %.3f is below the new one's %.3f: it is kept", cost, new_cost)
            return xs_p, per_p, cost, True
        policy.load_state_dict(new)
        return xs, per, cost, False

    def _run(self, sim: Simulator, task: Task, seed: int, out: Path | None, resume: bool, progress: bool,
             wall0: float) -> tuple[PolicyController, MCPilcoResult]:
        cfg = self.config
        u_max = np.asarray(task.constraints.u_high, dtype=np.float64)
        if out is not None:
            out.mkdir(parents=True, exist_ok=True)
        pms = self._particle_filter(sim, task)
        _, gen0, _ = _trial_seeds(seed, -1)
        policy = RBFPolicy(sim.plant.states, u_max, cfg.policy, generator=gen0,
                           reference=task.reference if cfg.policy.tracking else None)
        run = _Run(seed=seed, out=out, u_max=u_max, pms=pms, policy=policy, model=self._new_model(sim),
                   identity={"scenario": self.name, "seed": seed, "config": cfg.to_dict(), "task": task.name},
                   summary={"scenario": self.name, "seed": seed, "trials": []})
        self._start(run, sim, task, resume)
        stopped = None
        for trial in progress_bar(range(run.start, cfg.n_trials), enabled=progress,
                                  desc=f"{self.name} seed {seed}", unit="trial"):
            if trial > 0 and budget_spent():  # the policy of the last finished trial is the deployed one
                stopped = "wall budget"
                log.info("%s: the wall budget is spent; stopping after trial %d", self.name, trial - 1)
                break
            self._trial(run, trial, sim, task, progress)
        policy.eval()
        controller = PolicyController(policy, task.dt)
        trials = run.summary["trials"]
        interaction_s = float(trials[-1]["interaction_s"]) if trials else float(cfg.exploration_duration)
        report = MCPilcoResult(interaction_s=interaction_s, plant_steps=round(interaction_s / task.dt),
                               wall_s=time.perf_counter() - wall0, trials=trials, controller=controller,
                               policy=policy, model=run.model, rollouts=run.rollouts, run_dir=out, stopped=stopped)
        return controller, report
