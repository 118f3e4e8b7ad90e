"""MC-PILCO's experiment presets: MC-PILCO settings applied to registered scenarios.

Each preset names a `controlkit.core.Scenario` (plant, simulator settings, sensors, task and
success rule, registered through the ``controlkit.scenarios`` entry points) and adds only what is
MC-PILCO's: its configuration, the deliberately wrong nominal model of ``--prior`` and the
changes of the cheaper ``fast`` schedule. This module does not import ``plants``.

Success rule (fixed before any measurement, carried by the scenarios): over the last second of
the plant rollout, the pole stays within 10° of upright at every sample and, where the scenario
has a cart, |cart position| < 0.1 m at every sample.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

from ...core.ccompiler import c_compiler
from ...core.errors import ConfigError, unknown_name
from ...core.plant import DiscretizationSpec
from ...core.registry import make_plant
from ...core.success import SuccessCriterion
from ...models.gp import PhysicsPrior
from ...scenarios import build as build_scenario
from ...sim.simulator import Simulator
from .config import MCPilcoConfig, PolicyOptConfig, StallStop
from .presets import MCPilcoPreset, apply_schedule_changes, load_presets
from .trainer import MCPilco

__all__ = ["PRESETS", "MCPilcoPreset", "SuccessCriterion", "build"]

#: Every preset by name (``presets.toml``, in the file's order).
PRESETS: dict[str, MCPilcoPreset] = load_presets()


def smoke(config: MCPilcoConfig) -> MCPilcoConfig:
    """Every count shrunk so a run takes seconds (for tests and CI)."""
    po = PolicyOptConfig(n_particles=8, max_steps=4, min_steps=1, n_s=2, n_snapshot_particles=4)
    return dataclasses.replace(config, n_trials=min(config.n_trials, 2), exploration_duration=1.0,
                               policy=dataclasses.replace(config.policy, n_basis=8),
                               gp=dataclasses.replace(config.gp, max_iters=5), policy_opt=po, first_policy_opt=po)


def _dropout_free(stall: StallStop | None) -> StallStop | None:
    return None if stall is None else dataclasses.replace(stall, gate="dropout-free")


def fast(config: MCPilcoConfig) -> MCPilcoConfig:
    """A cheaper schedule than the paper's.

    Common random numbers (a deterministic objective), 100 particles, lr 0.02 on the first trial and
    0.01 after, at most 1500 steps (or the scenario's own cap, if lower), the best iterate kept.
    With a deterministic objective the Monte Carlo standard error is no longer the noise of the
    cost, so the plateau threshold is tightened (σ_s = 0.02 over 100 steps).
    A trial also ends once it has converged (``StallStop(steps=200)``: the best cost improved < 0.5 %
    in 200 steps and their median is within 2 % of it) *and* at least 90 % of the particles meet the
    scenario's success rule in the model (``min_success``): without that gate a run stopped
    in slow-swing-up local optima (BENCHMARKS.md). From trial 1 on, that fraction is
    measured on the policy without dropout, the one deployed (``gate="dropout-free"``; the
    step's dropout-perturbed particles under-read it, BENCHMARKS.md).
    The optimisation's particle step runs through ``torch.compile`` (`PolicyOptConfig.compile`).
    """
    first = dataclasses.replace(config.policy_opt, n_particles=100, max_steps=min(1500, config.policy_opt.max_steps),
                                min_steps=200, n_s=100,
                                sigma_s=0.02, lr=0.02, lr_min=0.005, common_random_numbers=True,
                                stall=StallStop(steps=200, tol=0.005, spread=0.02, min_success=0.9))
    # later trials start from a working policy: the paper's lr 0.01 keeps Adam from wandering off
    # ...and from trial 1 on, the success gate is measured on the policy that will be deployed (no
    # dropout), not on the step's dropout-perturbed particles, which under-read it
    later = dataclasses.replace(first, lr=0.01, lr_min=0.0025, stall=_dropout_free(first.stall))
    # the particle step fused by torch.compile: the same steps up to rounding, 1.3-1.7x faster per
    # step, 1.46x per seed (BENCHMARKS.md); eager where it does not apply or cannot compile
    first, later = (dataclasses.replace(c, compile=True) for c in (first, later))
    return dataclasses.replace(config, policy_opt=later, first_policy_opt=first)


def _overrides(cfg: MCPilcoConfig, plant: Any, *, n_trials, exploration, drop_inputs, symmetry, state_scales,
               data_limits, cost_barriers, compile, keep_previous=None) -> MCPilcoConfig:
    """`build`'s overrides of a preset's settings, each name checked against the plant before any run."""
    if n_trials is not None:
        cfg = dataclasses.replace(cfg, n_trials=n_trials)
    if exploration is not None:
        cfg = dataclasses.replace(cfg, exploration=exploration)
    if drop_inputs is not None:
        names = tuple(drop_inputs)
        plant.states.indices(names)  # an unknown name raises here, listing the states, before any run
        cfg = dataclasses.replace(cfg, drop_inputs=names)
    if symmetry is not None:
        cfg = dataclasses.replace(cfg, gp=dataclasses.replace(cfg.gp, symmetry=symmetry))  # checked there
    if state_scales is not None:
        policy = dataclasses.replace(cfg.policy, state_scales=tuple(state_scales))  # pairs checked there
        plant.states.indices([n for n, _ in policy.state_scales])  # an unknown name raises here, before any run
        cfg = dataclasses.replace(cfg, policy=policy)
    if data_limits is not None:
        cfg = dataclasses.replace(cfg, data_limits=tuple(data_limits))  # pairs checked there, names by the trainer
    if cost_barriers is not None:
        cfg = dataclasses.replace(cfg, cost_barriers=tuple(cost_barriers))
        plant.states.indices([n for n, _ in cfg.cost_barriers])  # an unknown name raises here, before any run
    if keep_previous is not None:
        cfg = dataclasses.replace(cfg, keep_previous=keep_previous)  # checked there
    if compile is not None:
        first = cfg.first_policy_opt
        cfg = dataclasses.replace(cfg, policy_opt=dataclasses.replace(cfg.policy_opt, compile=bool(compile)),
                                  first_policy_opt=dataclasses.replace(first, compile=bool(compile)) if first else None)
    return cfg


def _prior(sc: MCPilcoPreset, gsc: Any, sim: Simulator) -> PhysicsPrior:
    """The GP's physics prior of ``--prior``: the preset's deliberately wrong nominal plant."""
    if sc.prior_changes is None:
        raise ConfigError(f"preset {sc.name!r} defines no nominal (wrong) model for --prior")
    changes = sc.prior_changes
    nominal = make_plant(gsc.plant, gsc.variant, **changes)
    # RK4 for the prior: it is evaluated (and differentiated) for every particle at every step,
    # where adaptive CVODES with sensitivities would cost more than the GP itself. One RK4 step
    # per sample: 60 forward + backward calls on 100 particles take 27 ms against 48 ms with four
    # substeps, and the two differ by at most 0.013 on state increments of up to 3 (random states,
    # |u| up to 15 N): far below the prior's deliberate error (pole 20 % light), which the GP learns.
    # Compiled C when a compiler is there (the same function; recorded in the saved config).
    spec = sim.spec
    return PhysicsPrior(nominal, DiscretizationSpec(dt=spec.dt, scheme="rk4", substeps=1, input_map=spec.input_map,
                                                    input_map_name=spec.input_map_name),
                        compile=c_compiler() is not None)


def build(name: str, *, smoke_run: bool = False, fast_run: bool = False, n_trials: int | None = None,
          prior: bool = False, exploration: str | None = None,
          compile: bool | None = None, drop_inputs: tuple[str, ...] | None = None,
          symmetry: str | None = None, state_scales: tuple[tuple[str, float], ...] | None = None,
          data_limits: tuple[tuple[str, float], ...] | None = None,
          cost_barriers: tuple[tuple[str, float], ...] | None = None,
          keep_previous: bool | None = None, duration: float | None = None) -> tuple[Simulator, Any, MCPilco]:
    """(simulator, task, trainer) of scenario ``name``.

    Args:
        name: One of `PRESETS`.
        smoke_run: Shrink every count (tests, CI); the episode lasts 1 s.
        fast_run: The `fast` schedule.
        n_trials: Override the number of trials.
        prior: GP with the scenario's deliberately wrong nominal plant as physics prior mean (with
            ``fast_run``, the first trial's success gate is then also read dropout-free).
        exploration: Override the exploration policy (``"uniform"`` or ``"sinusoids"``).
        compile: Fuse the optimisation's particle step with ``torch.compile`` in every trial
            (`PolicyOptConfig.compile`): True or False; None keeps the schedule's choice (the `fast`
            schedule compiles, the paper's and the smoke settings do not).
        drop_inputs: States left out of the GP inputs (`MCPilcoConfig.drop_inputs`), e.g. ``("p",)``:
            the cart-pole's dynamics do not depend on the cart position. None keeps the scenario's (all
            states in, as MC-PILCO's).
        symmetry: The GPs' symmetry (`GPConfig.symmetry`): ``"odd"`` for a mirror-symmetric plant
            (f(-x, -u) = -f(x, u): every CasADi plant here exactly, the MuJoCo cart-pole to within
            its pole's 0.5 mm COM offset; tested), ``"none"``; None keeps the
            scenario's (none, as MC-PILCO's; ``"odd"`` in the `fast` schedule of ``cartpole-se-p2``).
        state_scales: The policy's input scales (`RBFPolicyConfig.state_scales`): pairs (state, s),
            the policy then seeing that state divided by s; ``()`` for none; None keeps the scenario's.
        data_limits: `MCPilcoConfig.data_limits`: pairs (state, limit); ``()`` for none; None keeps
            the scenario's.
        cost_barriers: `MCPilcoConfig.cost_barriers`: pairs (state, bound); ``()`` for none; None
            keeps the scenario's.
        keep_previous: `MCPilcoConfig.keep_previous`; None keeps the scenario's.
        duration: Episode length [s] instead of the scenario's.
    """
    if name not in PRESETS:
        raise unknown_name("MC-PILCO preset", name, list(PRESETS))
    sc = PRESETS[name]
    gsc = sc.settings
    if smoke_run or duration is not None:
        gsc = gsc.replace(task_kwargs={**gsc.task_kwargs, "duration": 1.0 if smoke_run else duration})
    built = build_scenario(gsc)
    plant, sim, task = built.plant, built.sim, built.task
    cfg = sc.config
    if cfg.gp.noise_floor is None and gsc.measured is None and float(gsc.noise_std) > 0:
        # Δv targets difference two noisy velocity samples: noise std √2·σ. Half of that is the floor
        # below which a GP is interpolating measurement noise.
        cfg = dataclasses.replace(cfg, gp=dataclasses.replace(cfg.gp, noise_floor=0.5 * math.sqrt(2) * gsc.noise_std))
    if fast_run:
        cfg = apply_schedule_changes(fast(cfg), sc.fast)
        if prior:
            # with a physics prior the first trial can already succeed (BENCHMARKS.md): read its
            # success gate on the deployed, dropout-free policy too, as later trials do
            first = cfg.first_policy_opt
            cfg = dataclasses.replace(cfg, first_policy_opt=dataclasses.replace(first,
                                                                                stall=_dropout_free(first.stall)))
    if smoke_run:
        cfg = smoke(cfg)
    cfg = _overrides(cfg, plant, n_trials=n_trials, exploration=exploration, drop_inputs=drop_inputs,
                     symmetry=symmetry, state_scales=state_scales, data_limits=data_limits,
                     cost_barriers=cost_barriers, compile=compile, keep_previous=keep_previous)
    pr = _prior(sc, gsc, sim) if prior else None
    success = task.success
    if smoke_run:
        success = dataclasses.replace(success, window=0.5)
        task = dataclasses.replace(task, success=success)
    return sim, task, MCPilco(cfg, prior=pr, success=success, name=name)
