"""MC-PILCO's policy optimisation as parts: the particle objective, the success gate, the optimisers.

`MCPilco.optimize_policy` builds a `ParticleObjective` (the initial particles, the model noise
and, with common random numbers, one fixed draw of them; the dropout masks; the compiled step)
and hands it to one runner: `adam_plateau` (Adam under the plateau schedule of `PlateauSchedule`,
optionally gated by a `SuccessGate`), `lbfgs`, or `staged` (a horizon curriculum around the
others). Every runner returns an `OptimLog`.

References:
    Amadio, Dalla Libera, Antonello, Nikovski, Carli, Romeres, "Model-Based Policy Search Using
    Monte Carlo Gradient Estimation With Real Systems Application", IEEE T-RO 38(6), 2022.
"""

from __future__ import annotations

import dataclasses
import logging
import math
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
import torch
from torch.nn.utils import parameters_to_vector, vector_to_parameters

from ...core.errors import ConfigError, NonFiniteError
from ...core.task import Task
from ...core.trajectory import Trajectory
from .config import PolicyOptConfig
from .particles import compiled_particle_step, dropout_free_rollout, particle_rollout
from .schedule import PlateauSchedule

__all__ = ["OptimLog", "ParticleObjective", "SuccessGate", "SuccessRule", "adam_plateau", "lbfgs", "particle_dynamics",
           "staged"]

log = logging.getLogger("controlkit.controllers.mcpilco.trainer")

#: Re-initialisations of the policy at one optimisation step, with no finite cost in between, after
#: which the policy optimisation stops with `NonFiniteError` (a model that is non-finite for every
#: policy would otherwise re-initialise forever; a recovering run needed 8 at one step).
MAX_REINITS = 25


class SuccessRule(Protocol):
    """A plant rollout's success rule (a scenario's `SuccessCriterion` is one)."""

    def __call__(self, traj: Trajectory, reference: Any = None) -> bool:
        """Whether the rollout succeeded."""

    def fraction(self, t: np.ndarray, X: np.ndarray, names: tuple[str, ...], reference: Any = None) -> float:
        """The fraction of particles (X: T+1, P, nx) that meet the rule."""


@dataclass
class OptimLog(Mapping[str, Any]):
    """What a policy optimisation did, step by step (read as attributes or, as saved, by key).

    Attributes:
        cost, cost_std: Mean particle cost and its spread at each step.
        lr, p_dropout: The learning rate and dropout probability of each step (NaN / 0 for L-BFGS).
        events: The schedule's events (step, what changed).
        nan_resamples: Draws redone because the particle cost was non-finite.
        reinitialised_at: Steps at which the policy was re-initialised.
        steps: Steps taken.
        compiled: Whether the steps ran the compiled particle step.
        compile_note: Why they did not, where ``compile`` was asked for.
        model_success: The success fraction of the particles per step (the gated Adam runs).
        gate_checks: (step, dropout-free fraction) of the "dropout-free" success gate.
        horizon_steps, stages: A staged run: each step's horizon, and where each stage began.
    """

    cost: np.ndarray
    cost_std: np.ndarray
    lr: np.ndarray
    p_dropout: np.ndarray
    events: list[dict[str, Any]]
    nan_resamples: int
    reinitialised_at: list[int]
    steps: int
    compiled: bool = False
    compile_note: str = ""
    model_success: np.ndarray | None = None
    gate_checks: np.ndarray | None = None
    horizon_steps: np.ndarray | None = None
    stages: np.ndarray | None = None

    def _present(self) -> list[str]:
        return [f.name for f in dataclasses.fields(self) if getattr(self, f.name) is not None]

    def __getitem__(self, key: str) -> Any:
        if key not in self._present():
            raise KeyError(key)
        return getattr(self, key)

    def __iter__(self) -> Iterator[str]:
        return iter(self._present())

    def __len__(self) -> int:
        return len(self._present())


def particle_dynamics(model: Any, P: int, opt_cfg: PolicyOptConfig, gen: torch.Generator) -> Any:
    """What P particles step through: the model (per-step draws) or P function samples of it (``paths``)."""
    if opt_cfg.paths is not None:
        if not hasattr(model, "draw_paths"):
            raise ConfigError(f"paths draws GP function samples; {type(model).__name__} has none")
        return model.draw_paths(P, gen, n_features=opt_cfg.paths.n_features)
    return model


class ParticleObjective:
    """The mean particle cost of a policy under a model: what every optimiser runner minimises.

    With common random numbers (``opt_cfg.common_random_numbers``) the initial particles, the model
    noise (and the PMS measurement noise) and the dynamics (the model, or P function samples of it)
    are drawn once, here, in this order; otherwise `draw` makes a new set at every step.

    Args:
        model: The dynamics model (or anything with ``sample`` and ``n_outputs``).
        policy: The policy being optimised (its parameters are changed in place).
        task: Horizon, initial-state distribution, cost.
        opt_cfg: The optimisation settings.
        rng: Initial particles.
        gen: Model noise, function samples, dropout masks.
        pms: The particles' measurement filter (MC-PILCO4PMS) or None.
    """

    def __init__(self, model: Any, policy: Any, task: Task, opt_cfg: PolicyOptConfig, rng: np.random.Generator,
                 gen: torch.Generator, *, pms: Any = None) -> None:
        self.model, self.policy, self.task, self.cfg = model, policy, task, opt_cfg
        self.rng, self.gen, self.pms = rng, gen, pms
        self.P, self.T = opt_cfg.n_particles, task.n_steps
        self.crn = opt_cfg.common_random_numbers
        self.x0 = self.noise = self.pms_noise = self.dyn = None
        if self.crn:
            self.x0 = torch.as_tensor(task.initial_state.sample(rng, self.P))
            self.noise = torch.randn(self.T, self.P, model.n_outputs, generator=gen, dtype=torch.float64)
            self.pms_noise = (torch.randn(self.T, self.P, len(pms.pos_idx), generator=gen, dtype=torch.float64)
                              if pms is not None else None)
            self.dyn = self.dynamics()

    def dynamics(self) -> Any:
        """What the particles step through: the model (per-step draws) or P function samples of it."""
        return particle_dynamics(self.model, self.P, self.cfg, self.gen)

    def draw(self, p_dropout: float) -> tuple[Any, torch.Tensor, Any, Any, torch.Tensor | None]:
        """(dynamics, x0, noise, PMS noise, dropout masks) of one step: the fixed draw, or a new one."""
        if self.crn:
            x0, noise, pn, dyn = self.x0, self.noise, self.pms_noise, self.dyn
        else:
            x0, noise, pn = torch.as_tensor(self.task.initial_state.sample(self.rng, self.P)), None, None
            dyn = self.dynamics()
        masks = None
        if p_dropout > 0:
            keep = torch.rand(self.T, self.P, self.policy.config.n_basis, generator=self.gen, dtype=torch.float64)
            masks = (keep >= p_dropout).to(torch.float64) / (1 - p_dropout)
        return dyn, x0, noise, pn, masks

    def rollout(self, draw: tuple, step: Any = None) -> tuple[torch.Tensor, torch.Tensor]:
        """(particle states, per-particle costs) of one draw; ``step``: the compiled step (no PMS)."""
        dyn, x0, noise, pn, masks = draw
        if step is not None:
            xs, _, per = particle_rollout(dyn, self.policy, self.task, x0, self.gen, noise=noise, dropout_masks=masks,
                                          step=step)
        else:
            xs, _, per = particle_rollout(dyn, self.policy, self.task, x0, self.gen, noise=noise, pms=self.pms,
                                          pms_noise=pn, dropout_masks=masks)
        return xs, per

    def dropout_free(self) -> tuple[torch.Tensor, torch.Tensor]:
        """(states, per-particle costs) of the fixed draw under the policy without dropout, no gradients."""
        return dropout_free_rollout(self.dyn, self.policy, self.task, self.x0, self.noise, self.pms, self.pms_noise)

    def compiled_step(self) -> tuple[Any, str]:
        """(the compiled particle step or None, why not)."""
        if not self.crn and self.cfg.paths is not None:  # no one model object to refer to
            return None, "function samples are redrawn every step without common random numbers"
        return compiled_particle_step(self.dyn if self.crn else self.model, self.policy, self.task, pms=self.pms)


@dataclass
class SuccessGate:
    """The success gate of the plateau schedule: the particles' success fraction, or the deployed policy's.

    ``"model"`` (default): the fraction of this step's particles that meet the rule; ``"dropout-free"``:
    the fraction of the fixed draw under the policy without dropout, evaluated only when the
    schedule asks (it is a second rollout).
    """

    rule: SuccessRule
    objective: ParticleObjective
    mode: str = "model"
    quality: list[float] = field(default_factory=list)
    checks: list[tuple[int, float]] = field(default_factory=list)

    def __post_init__(self) -> None:
        if not hasattr(self.rule, "fraction"):
            raise ConfigError("stall.min_success needs a trainer success rule with a fraction(t, X, names) method "
                              "(e.g. a scenario's SuccessCriterion)")
        task = self.objective.task
        self._t = np.arange(task.n_steps + 1) * task.dt
        self._names = tuple(self.objective.model.states.names)

    def value(self, xs: torch.Tensor, step: int) -> Any:
        """What the schedule's gate reads after ``step``: a fraction, or a function that computes it."""
        ref = self.objective.task.reference
        if self.mode == "dropout-free":
            def q(steps: int = step + 1) -> float:
                v = self.rule.fraction(self._t, self.objective.dropout_free()[0].numpy(), self._names, ref)
                self.checks.append((steps, v))
                return v
            return q
        v = self.rule.fraction(self._t, xs.detach().numpy(), self._names, ref)
        self.quality.append(v)
        return v


def lbfgs(obj: ParticleObjective, bar: Any, desc: str) -> OptimLog:
    """L-BFGS (strong Wolfe) on the fixed draw, without dropout; a non-finite cost keeps the last good iterate."""
    policy, cfg = obj.policy, obj.cfg
    policy.p_dropout = 0.0
    opt = torch.optim.LBFGS(policy.parameters(), lr=1.0, max_iter=cfg.max_steps, max_eval=cfg.max_steps,
                            line_search_fn="strong_wolfe", tolerance_grad=1e-9, tolerance_change=1e-9, history_size=20)
    costs, stds = [], []

    def closure():
        opt.zero_grad()
        _, per = obj.rollout(obj.draw(0.0))
        J = per.mean()
        if not torch.isfinite(J):
            raise FloatingPointError("non-finite particle cost")
        J.backward()
        costs.append(float(J.detach()))
        stds.append(float(per.detach().std()))
        bar.update(1)
        return J

    best = parameters_to_vector(policy.parameters()).detach().clone()
    nan_resamples = 0
    try:
        opt.step(closure)
    except FloatingPointError:
        nan_resamples = 1
        vector_to_parameters(best, policy.parameters())
        log.warning("%s: L-BFGS reached a non-finite cost; kept the last good parameters", desc)
    n = len(costs)
    return OptimLog(cost=np.array(costs), cost_std=np.array(stds), lr=np.full(n, np.nan), p_dropout=np.zeros(n),
                    events=[], nan_resamples=nan_resamples, reinitialised_at=[], steps=n, compiled=False,
                    compile_note="the L-BFGS path runs eager steps" if cfg.compile else "")


def _finite_draw(obj: ParticleObjective, sched: PlateauSchedule, step: Any, desc: str,
                 counts: dict[str, Any]) -> tuple[torch.Tensor, torch.Tensor, Any] | None:
    """One step's (states, costs, compiled step), redrawn while the cost is non-finite; None: all draws failed."""
    for attempt in range(obj.cfg.max_nan_resamples + 1):
        draw = obj.draw(sched.p_dropout)
        xs = per = None
        if step is not None:
            try:
                xs, per = obj.rollout(draw, step)
            except Exception as e:
                # inductor needs a working C++ toolchain (and compiles again on a new graph): say so,
                # record it and redo the step eagerly, which raises if the error is ours
                step = None
                msg = (str(e).strip().splitlines() or [""])[0][:200]
                counts["note"] = (f"the compiled step failed at step {sched.steps} ({type(e).__name__}: {msg}); "
                                  "eager steps from there")
                log.warning("%s: %s", desc, counts["note"])
        if step is None:
            xs, per = obj.rollout(draw)
        if torch.all(torch.isfinite(per)):
            return xs, per, step
        counts["nan"] += 1
        log.warning("%s: non-finite particle cost at step %d, resampling (%d)", desc, sched.steps, attempt + 1)
    counts["step"] = step
    return None


def adam_plateau(obj: ParticleObjective, bar: Any, desc: str, gate: SuccessGate | None = None) -> OptimLog:
    """Adam on the mean particle cost under the plateau schedule (learning rate, dropout, early stop).

    A draw whose cost is non-finite is redrawn (``max_nan_resamples``), then the policy is
    re-initialised; with common random numbers and ``keep_best`` the best iterate (checked without
    dropout against the last one) is kept.
    """
    policy, cfg = obj.policy, obj.cfg
    sched = PlateauSchedule(cfg)
    opt = torch.optim.Adam(policy.parameters(), lr=sched.lr)
    costs, stds, lrs, pds, reinits = [], [], [], [], []
    counts: dict[str, Any] = {"nan": 0, "note": ""}
    step, note = None, ""
    if cfg.compile:
        step, note = obj.compiled_step()
        if note:
            log.info("%s: compile=True not applied (eager steps): %s", desc, note)
    counts["note"] = note
    keep_best = obj.crn and cfg.keep_best  # with common random numbers and no dropout the objective is deterministic
    best_cost, best_params = math.inf, None
    while not sched.stop:
        policy.p_dropout = sched.p_dropout
        for g in opt.param_groups:
            g["lr"] = sched.lr
        got = _finite_draw(obj, sched, step, desc, counts)
        if got is None:
            step = counts.pop("step")
            reinits.append(sched.steps)
            if len(reinits) > MAX_REINITS and reinits[-MAX_REINITS - 1] == sched.steps:
                raise NonFiniteError(
                    f"{desc}: the particle cost stayed non-finite at step {sched.steps} through {MAX_REINITS} policy "
                    f"re-initialisations of {cfg.max_nan_resamples + 1} draws each: the model's predictions are "
                    "non-finite there, whatever the policy")
            log.warning("%s: cost stayed non-finite after %d resamples; re-initialising the policy", desc,
                        cfg.max_nan_resamples)
            policy.reinitialize(obj.gen)
            opt = torch.optim.Adam(policy.parameters(), lr=sched.lr)
            continue
        xs, per, step = got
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
        sched.update(c, s / math.sqrt(obj.P), gate.value(xs, sched.steps) if gate is not None else None)
        bar.update(1)
        bar.set_postfix(cost=f"{c:.3f}", lr=f"{sched.lr:.4f}", p=f"{sched.p_dropout:.3f}")
    if best_params is not None:
        # the best cost may have been seen with dropout on: compare it with the last iterate on the
        # same common random numbers, dropout off, and keep the better of the two
        last = parameters_to_vector(policy.parameters()).detach().clone()
        c_last = float(obj.dropout_free()[1].mean())
        vector_to_parameters(best_params, policy.parameters())
        if float(obj.dropout_free()[1].mean()) > c_last:
            vector_to_parameters(last, policy.parameters())
    return OptimLog(cost=np.array(costs), cost_std=np.array(stds), lr=np.array(lrs), p_dropout=np.array(pds),
                    events=sched.events, nan_resamples=counts["nan"], reinitialised_at=reinits, steps=sched.steps,
                    compiled=step is not None, compile_note=counts["note"],
                    model_success=np.array(gate.quality if gate is not None else []),
                    gate_checks=np.array(gate.checks if gate is not None else [], dtype=np.float64).reshape(-1, 2))


def staged(runs: list[tuple[int, OptimLog]]) -> OptimLog:
    """One log of a horizon curriculum: ``runs`` are (horizon steps, log) of each stage, the full horizon last."""
    last = runs[-1][1]
    cat = {k: np.concatenate([getattr(r, k) for _, r in runs]) for k in ("cost", "cost_std", "lr", "p_dropout")}
    stages = np.cumsum([0] + [r.steps for _, r in runs[:-1]])
    gc = np.array(last.gate_checks if last.gate_checks is not None else [], dtype=np.float64).reshape(-1, 2)
    gc[:, 0] += stages[-1]  # the full-horizon run's first step
    events, start = [], 0
    for n, r in runs:
        events.append({"step": start, "horizon_steps": int(n), "stage": True})
        events += [{**e, "step": e["step"] + start} for e in r.events]
        start += r.steps
    return OptimLog(**cat, events=events, nan_resamples=sum(r.nan_resamples for _, r in runs),
                    reinitialised_at=[s0 + i for s0, (_, r) in zip(stages, runs) for i in r.reinitialised_at],
                    steps=start, compiled=all(r.compiled for _, r in runs),
                    compile_note="; ".join(dict.fromkeys(r.compile_note for _, r in runs if r.compile_note)),
                    model_success=last.model_success, gate_checks=gc,
                    horizon_steps=np.concatenate([np.full(r.steps, n) for n, r in runs]), stages=stages)
