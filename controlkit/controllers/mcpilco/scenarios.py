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
from dataclasses import dataclass, field
from typing import Any

from ...core.ccompiler import c_compiler
from ...core.errors import ConfigError, unknown_name
from ...core.plant import DiscretizationSpec
from ...core.registry import make_plant
from ...core.scenario import Scenario as GenericScenario
from ...core.scenario import load_scenario
from ...core.success import SuccessCriterion
from ...models.gp import GPConfig, PhysicsPrior, SODConfig
from ...models.kernels import KernelConfig
from ...policies.rbf import RBFPolicyConfig
from ...scenarios import build as build_scenario
from ...sim.simulator import Simulator
from .config import MCPilcoConfig, PMSConfig, PolicyOptConfig, StallStop
from .trainer import MCPilco

__all__ = ["SCENARIOS", "Scenario", "SuccessCriterion", "build"]


@dataclass(frozen=True, kw_only=True)
class Scenario:
    """One runnable MC-PILCO preset: a registered scenario and MC-PILCO's settings for it.

    Attributes:
        name: Preset name (``controlkit mcpilco NAME``).
        scenario: The registered scenario it runs on (plant, simulation, sensors, task, success rule).
        config: MC-PILCO's configuration.
        prior_changes: Parameter changes of the deliberately wrong nominal plant of ``--prior``.
        fast_changes: `PolicyOptConfig` fields that the `fast` schedule sets otherwise (every trial).
        fast_later_changes: `PolicyOptConfig` fields that the `fast` schedule sets otherwise from the
            second trial on (after ``fast_changes``).
        fast_gp_changes: `GPConfig` fields that the `fast` schedule sets otherwise.
        fast_policy_changes: `RBFPolicyConfig` fields that the `fast` schedule sets otherwise.
        description: One line.
    """

    name: str
    scenario: str
    config: MCPilcoConfig
    prior_changes: dict[str, float] | None = None
    fast_changes: dict[str, Any] = field(default_factory=dict)
    fast_later_changes: dict[str, Any] = field(default_factory=dict)
    fast_gp_changes: dict[str, Any] = field(default_factory=dict)
    fast_policy_changes: dict[str, Any] = field(default_factory=dict)
    description: str = ""

    @property
    def settings(self) -> GenericScenario:
        """The registered scenario (`controlkit.core.Scenario`)."""
        return load_scenario(self.scenario)

    @property
    def success(self) -> SuccessCriterion:
        """The scenario's success rule."""
        return self.settings.success


def _po(steps: int) -> PolicyOptConfig:
    return PolicyOptConfig(max_steps=steps)


_CARTPOLE = MCPilcoConfig(
    n_trials=5, exploration_duration=3.0,
    policy=RBFPolicyConfig(n_basis=200),
    gp=GPConfig(kernel=KernelConfig(kind="se+poly", degree=2)),
    policy_opt=_po(4000), first_policy_opt=_po(2000),
)
#: ``--prior``: a deliberately wrong nominal model (pole 20 % lighter, friction doubled).
_CART_PRIOR = {"pole_mass": 0.4, "friction": 0.2}


#: Qube speeds reach ±25 rad/s: the policy sees them divided by 3, so its ±π centres span ±9.4 rad/s.
_QUBE_SPEED_SCALES = (("theta_dot", 3.0), ("alpha_dot", 3.0))
#: MuJoCo cart-pole speeds in a swing-up: |x_dot| <= 3.8 m/s, |theta_dot| <= 9 rad/s; divided by 1.2 and 3.
_MUJOCO_SPEED_SCALES = (("x_dot", 1.2), ("theta_dot", 3.0))
#: The MuJoCo cart-pole's slider stops at ±5 m. Uniform random exploration pins the cart there in
#: 3 of 10 seeds (10-16 of its 60 transitions), once with the pole thrown over the top by the impact:
#: transitions within 0.1 m of the stops are left out of the GPs' data (`MCPilcoConfig.data_limits`).
_MUJOCO_CARTPOLE = dataclasses.replace(_CARTPOLE, data_limits=(("x", 4.9),))
#: Horizon curriculum of the Qube swing-up (1, 1.5, 2, 2.5 s, then 3 s; BENCHMARKS.md).
_QUBE_STAGES = (1.0, 1.5, 2.0, 2.5)
#: ...300 steps each, then at most 600 at the full horizon, where on the true dynamics the stages had
#: already done the work (`benchmarks/mcpilco_true_model.py`, BENCHMARKS.md).
_QUBE_OPT = PolicyOptConfig(max_steps=600, horizon_stages=_QUBE_STAGES, horizon_stage_steps=300)


#: MC-PILCO's UR5 tracking (Scenario 6): 2 trials of 4 s, the poorly tuned PD (Kp 1, Kd 0.01) as
#: exploration, six speed-integration GPs with SE + P(1) kernels and an absolute SOD threshold of
#: 0.001, the tracking RBF policy (400 bases, also fed the tracking errors, whose centres start within
#: ±0.1), 200 particles, 5000 Adam steps per trial at lr 0.01, dropout 0.25. The bases keep this
#: project's lengthscale 1 and weights ±u_max/2 rather than MC-PILCO's lengthscales π: on the GP of
#: the PD exploration, 100 steps brought the model cost from 183 to 114 with them, and only to 155-157
#: with lengthscales π (weights ±0.005, lr 0.002 or 0.0005; with weights ±0.5 the first policy throws
#: the arm away and the saturating cost is flat, 199 of 200).
_UR5 = MCPilcoConfig(
    n_trials=2, exploration="pd", exploration_pd=(1.0, 0.01), exploration_duration=4.0,
    policy=RBFPolicyConfig(n_basis=400, tracking=True, error_center_range=0.1),
    gp=GPConfig(kernel=KernelConfig(kind="se+poly", degree=1), sod=SODConfig(threshold=1e-3, mode="absolute")),
    policy_opt=PolicyOptConfig(n_particles=200, max_steps=5000, lr=0.01, lr_min=0.0025),
    first_policy_opt=None,
)


#: The Quanser Ball Balancer at 50 Hz: 4 speed-integration GPs (servo angles, ball position) and 2 Δx
#: GPs (the hidden plate angles, which have no velocity), SE + P(1) kernels (near the centre the ball
#: rolls as a linear system), the reference reward's cost, 2 s of uniform random voltages. The
#: policy sees the ball position and speed and the servo speeds scaled so that their ranges (±0.15 m,
#: ±0.5 m/s, ±4π rad/s) map onto the centres' ±π.
_BALL = MCPilcoConfig(
    n_trials=5, exploration_duration=2.0, delta_states=("plate_a", "plate_b"),
    policy=RBFPolicyConfig(n_basis=200, state_scales=(("x", 0.05), ("y", 0.05), ("x_dot", 0.16), ("y_dot", 0.16),
                                                      ("theta_x_dot", 4.0), ("theta_y_dot", 4.0))),
    gp=GPConfig(kernel=KernelConfig(kind="se+poly", degree=1)),
    policy_opt=_po(4000), first_policy_opt=_po(2000),
)


SCENARIOS: dict[str, Scenario] = {
    "cartpole-se-p2": Scenario(
        name="cartpole-se-p2", scenario="mcpilco-cartpole/swing-up", config=_CARTPOLE, prior_changes=_CART_PRIOR,
        # the cart-pole is mirror-symmetric (tested): with odd GPs 10 seeds succeeded 9/10 at the second
        # trial and 10/10 at the third, against 1/10 and 6/10 with plain GPs (BENCHMARKS.md); the
        # paper's settings keep the plain GPs of Amadio et al.
        fast_gp_changes={"symmetry": "odd"},
        description="MC-PILCO Scenario 1: SE+P(2) kernel, 0.05 s, 3 s, 5 trials"),
    "cartpole-se": Scenario(
        name="cartpole-se", scenario="mcpilco-cartpole/swing-up",
        config=dataclasses.replace(_CARTPOLE, gp=GPConfig(kernel=KernelConfig(kind="se"))),
        prior_changes=_CART_PRIOR, description="Scenario 1 with the SE kernel"),
    "cartpole-bimodal": Scenario(
        name="cartpole-bimodal", scenario="mcpilco-cartpole/swing-up-bimodal", config=_CARTPOLE,
        prior_changes=_CART_PRIOR, description="bimodal initial cart position (p = ±1); success: |p| < 1.1 m"),
    "cartpole-pms": Scenario(
        name="cartpole-pms", scenario="mcpilco-cartpole/swing-up-pms",
        config=dataclasses.replace(_CARTPOLE, pms=PMSConfig()), prior_changes=_CART_PRIOR,
        description="MC-PILCO4PMS: positions only at 1/30 s, noise 3e-3, FD + butter(1, 0.5)"),
    "cartpole-pms-kalman": Scenario(
        name="cartpole-pms-kalman", scenario="mcpilco-cartpole/swing-up-pms",
        config=dataclasses.replace(_CARTPOLE, pms=PMSConfig(online="kalman", kalman_accel_std=(10.0, 30.0))),
        prior_changes=_CART_PRIOR,
        description="MC-PILCO4PMS with a white-acceleration Kalman filter (q = 10 m/s², 30 rad/s²) instead of "
                    "FD + butter"),
    "qube": Scenario(
        name="qube", scenario="qube/swing-up",
        config=dataclasses.replace(_CARTPOLE, gp=GPConfig(kernel=KernelConfig(kind="se+poly", degree=2))),
        prior_changes={"Mp": 0.02, "Dr": 1e-4},
        description="Qube swing-up, Qube-100 reward as cost 1 - r/dt, 0.02 s control, 3 s"),
    "qube-saturating": Scenario(
        name="qube-saturating", scenario="qube/swing-up-saturating",
        config=dataclasses.replace(
            _CARTPOLE, gp=GPConfig(kernel=KernelConfig(kind="se+poly", degree=2)),
            policy=RBFPolicyConfig(n_basis=200, state_scales=_QUBE_SPEED_SCALES),
            policy_opt=_QUBE_OPT, first_policy_opt=_QUBE_OPT),
        prior_changes={"Mp": 0.02, "Dr": 1e-4},
        # lr 0.02 in every trial: with 0.01 (fast's later trials) or 0.005 the stages did not reach a
        # swing-up on the true dynamics; 0.02 did for both seeds tried (BENCHMARKS.md)
        fast_changes={"lr": 0.02, "lr_min": 0.005},
        description="Qube swing-up with MC-PILCO's saturating cost (l_theta = sqrt(10), the reward's arm weight; "
                    "l_alpha = 3 rad) instead of the Qube-100 reward, whose cost is flat (1 - 5e-5) at the hanging "
                    "start; policy speeds scaled by 1/3, horizon curriculum 1-1.5-2-2.5-3 s"),
    "mujoco-cartpole": Scenario(
        name="mujoco-cartpole", scenario="mujoco-cartpole/swing-up", config=_MUJOCO_CARTPOLE,
        # odd GPs as in Scenario 1's fast schedule: mirror-symmetric up to the pole's 0.5 mm COM offset
        # (tested); and the policy's speeds scaled so that those of a swing-up (|x_dot| <= 3.8 m/s,
        # |theta_dot| <= 9 rad/s) map onto the centres' ±π: unscaled, one seed's policy chattered
        # between the input bounds at every sample from its first trial on (BENCHMARKS.md). The
        # paper's settings keep the plain GPs and the unscaled policy.
        fast_gp_changes={"symmetry": "odd"},
        fast_policy_changes={"state_scales": _MUJOCO_SPEED_SCALES},
        # from the second trial on, the Qube's horizon curriculum (200 steps each): it takes the
        # slow-swing-up optimum's seeds to a fast swing-up (BENCHMARKS.md)
        fast_later_changes={"horizon_stages": _QUBE_STAGES, "horizon_stage_steps": 200},
        description="MC-PILCO Scenario 5: the MuJoCo cart-pole stepped by MuJoCo (upright at theta = 0, |u| <= 2.5, "
                    "gear 100), SE+P(2) kernel, 0.05 s, 3 s, 5 trials; transitions at the slider's stops (|x| >= "
                    "4.9 m) left out of the GP data"),
    "ur5": Scenario(
        name="ur5", scenario="ur5/tracking", config=_UR5,
        # a 200-step horizon of six 24-input GPs costs 1.6 s per step with 50 particles and 200 points
        # here (3.7 s with 100), and the tracking policy's step is not compiled: the fast schedule
        # spends at most 400 steps on 50 particles per trial
        fast_changes={"n_particles": 50, "max_steps": 400},
        description="MC-PILCO Scenario 6: the MuJoCo UR5 learning a joint-space controller that tracks a 4 s "
                    "reference (12 states, 6 torques, 0.02 s), 2 trials"),
    "ball-balancer": Scenario(
        name="ball-balancer", scenario="ball-balancer/stabilize-50hz", config=_BALL,
        description="Quanser Ball Balancer: the ball to the plate centre from the reference's ring of start "
                    "positions, 50 Hz control, 4 s, the reference reward as cost; plate angles learnt as Δx"),
    "quanser-cartpole": Scenario(
        name="quanser-cartpole", scenario="quanser-cartpole/swing-up", config=_CARTPOLE,
        prior_changes={"mp": 0.1, "Beq": 4.0},
        description="Quanser linear cart-pole swing-up (short pole), 0.02 s control, 4 s"),
    "quanser-cartpole-saturating": Scenario(
        name="quanser-cartpole-saturating", scenario="quanser-cartpole/swing-up-saturating", config=_CARTPOLE,
        prior_changes={"mp": 0.1, "Beq": 4.0},
        description="Quanser linear cart-pole swing-up with MC-PILCO's saturating cost (l_x = 0.3 m, l_theta = 3 "
                    "rad; the reference reward has no cart term and the cart left the 0.814 m track), 0.02 s, 3 s"),
}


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


def build(name: str, *, smoke_run: bool = False, fast_run: bool = False, n_trials: int | None = None,
          prior: bool = False, exploration: str | None = None,
          compile: bool | None = None, drop_inputs: tuple[str, ...] | None = None,
          symmetry: str | None = None, state_scales: tuple[tuple[str, float], ...] | None = None,
          data_limits: tuple[tuple[str, float], ...] | None = None,
          duration: float | None = None) -> tuple[Simulator, Any, MCPilco]:
    """(simulator, task, trainer) of scenario ``name``.

    Args:
        name: One of `SCENARIOS`.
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
        duration: Episode length [s] instead of the scenario's.
    """
    if name not in SCENARIOS:
        raise unknown_name("MC-PILCO scenario", name, list(SCENARIOS))
    sc = SCENARIOS[name]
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
        cfg = fast(cfg)
        if sc.fast_changes:
            cfg = dataclasses.replace(cfg, policy_opt=dataclasses.replace(cfg.policy_opt, **sc.fast_changes),
                                      first_policy_opt=dataclasses.replace(cfg.first_policy_opt, **sc.fast_changes))
        if sc.fast_later_changes:
            cfg = dataclasses.replace(cfg, policy_opt=dataclasses.replace(cfg.policy_opt, **sc.fast_later_changes))
        if sc.fast_gp_changes:
            cfg = dataclasses.replace(cfg, gp=dataclasses.replace(cfg.gp, **sc.fast_gp_changes))
        if sc.fast_policy_changes:
            cfg = dataclasses.replace(cfg, policy=dataclasses.replace(cfg.policy, **sc.fast_policy_changes))
        if prior:
            # with a physics prior the first trial can already succeed (BENCHMARKS.md): read its
            # success gate on the deployed, dropout-free policy too, as later trials do
            first = cfg.first_policy_opt
            cfg = dataclasses.replace(cfg, first_policy_opt=dataclasses.replace(first,
                                                                                stall=_dropout_free(first.stall)))
    if smoke_run:
        cfg = smoke(cfg)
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
    if compile is not None:
        first = cfg.first_policy_opt
        cfg = dataclasses.replace(cfg, policy_opt=dataclasses.replace(cfg.policy_opt, compile=bool(compile)),
                                  first_policy_opt=dataclasses.replace(first, compile=bool(compile)) if first else None)
    pr = None
    if prior:
        if sc.prior_changes is None:
            raise ConfigError(f"scenario {name!r} defines no nominal (wrong) model for --prior")
        changes = sc.prior_changes
        nominal = make_plant(gsc.plant, gsc.variant, **changes)
        # RK4 for the prior: it is evaluated (and differentiated) for every particle at every step,
        # where adaptive CVODES with sensitivities would cost more than the GP itself. One RK4 step
        # per sample: 60 forward + backward calls on 100 particles take 27 ms against 48 ms with four
        # substeps, and the two differ by at most 0.013 on state increments of up to 3 (random states,
        # |u| up to 15 N): far below the prior's deliberate error (pole 20 % light), which the GP learns.
        # Compiled C when a compiler is there (the same function; recorded in the saved config).
        spec = sim.spec
        pr = PhysicsPrior(nominal, DiscretizationSpec(dt=spec.dt, scheme="rk4", substeps=1,
                                                      input_map=spec.input_map, input_map_name=spec.input_map_name),
                          compile=c_compiler() is not None)
    success = task.success
    if smoke_run:
        success = dataclasses.replace(success, window=0.5)
        task = dataclasses.replace(task, success=success)
    return sim, task, MCPilco(cfg, prior=pr, success=success, name=name)
