"""MC-PILCO settings: frozen, validated, JSON round-trippable."""

from __future__ import annotations

import itertools
import math
from dataclasses import asdict, dataclass, field, fields
from typing import Any, Literal

import numpy as np

from ...core.errors import ConfigError, check_int, check_nonnegative, check_positive, check_state_pairs
from ...models.gp import GPConfig
from ...policies.rbf import RBFPolicyConfig

__all__ = ["MCPilcoConfig", "PMSConfig", "PathSampling", "PolicyOptConfig", "StallStop", "policy_opt_from_dict"]


@dataclass(frozen=True, kw_only=True)
class StallStop:
    """Stop a trial's optimisation once it has converged (not the paper's rule).

    After ``min_steps``, stop when the lowest cost seen has improved by less than ``tol`` (relative)
    over the last ``steps`` steps *and* the median cost of those steps lies within ``spread``
    (relative) of it: converged, rather than on a plateau it may still leave (a long flat stretch well
    above the best, as before a swing-up is found, does not stop it). Meant for the
    common-random-numbers schedule with ``keep_best``.

    Attributes:
        steps: The window W.
        tol: See above.
        spread: See above.
        min_success: The stop also needs at least this fraction of the particles to meet the
            trainer's success rule (in the model, no plant data); None: no such condition. Needs a
            trainer whose ``success`` has a ``fraction`` method (the scenarios' `SuccessCriterion`).
        gate: Which particles ``min_success`` is measured on. ``"step"``: those of the optimisation
            step itself (with its dropout masks). ``"dropout-free"``: the current policy without
            dropout on the common random numbers (the policy that will be deployed; needs
            ``common_random_numbers``), evaluated without gradients only while the other conditions
            hold, at most every ``gate_every`` steps.
        gate_every: See ``gate``.
    """

    steps: int
    tol: float = 0.005
    spread: float = 0.02
    min_success: float | None = None
    gate: Literal["step", "dropout-free"] = "step"
    gate_every: int = 20

    def __post_init__(self) -> None:
        check_int("stall.steps", self.steps, low=1)
        check_nonnegative("stall.tol", self.tol)
        check_nonnegative("stall.spread", self.spread)
        if self.min_success is not None and not 0 <= self.min_success <= 1:
            raise ConfigError(f"stall.min_success must be in [0, 1], got {self.min_success}")
        if self.gate not in ("step", "dropout-free"):
            raise ConfigError(f"stall.gate must be 'step' or 'dropout-free', got {self.gate!r}")
        check_int("stall.gate_every", self.gate_every, low=1)


@dataclass(frozen=True, kw_only=True)
class PathSampling:
    """Particles that each follow one function drawn from the GP posterior for the whole rollout.

    Pathwise conditioning (`GPFunctionSamples`, random Fourier features for the SE prior), so that
    systematic model errors (a bias near the upright, where data are few) appear in the particles as
    consistent drifts; with common random numbers the functions are drawn once per trial. Measured
    on the cart-pole from trial 2 on: 12/16 against 11/16 at the third trial, at a median whole-seed
    wall-clock of 753.8 s against 709.2 s; adopted by no preset.

    Attributes:
        n_features: Random Fourier features of the SE prior.
    """

    n_features: int = 256

    def __post_init__(self) -> None:
        check_int("paths.n_features", self.n_features, low=1)


#: PolicyOptConfig fields of earlier releases that were measured, adopted by no preset and removed,
#: with the only value a saved configuration may still give them (the behaviour that remains)
_REMOVED = {"monitor_units": "sem", "stall_anneal": False}
_FLAT_STALL = {"stall_steps": "steps", "stall_tol": "tol", "stall_spread": "spread",
               "stall_min_success": "min_success", "stall_gate": "gate", "stall_gate_every": "gate_every"}


def policy_opt_from_dict(d: dict[str, Any]) -> PolicyOptConfig:
    """A `PolicyOptConfig` from its JSON form, including the flat form of earlier releases."""
    d = dict(d)
    for key, kept in _REMOVED.items():
        if key in d and d.pop(key) != kept:
            raise ConfigError(f"this saved configuration sets {key!r}, an option that no longer exists "
                              f"(only {kept!r} remains)")
    if any(k in d for k in _FLAT_STALL):
        flat = {new: d.pop(old) for old, new in _FLAT_STALL.items() if old in d}
        d["stall"] = StallStop(**flat) if flat.get("steps") is not None else None
    if "sampling" in d or "n_path_features" in d:
        mode, n = d.pop("sampling", "per-step"), d.pop("n_path_features", 256)
        d["paths"] = PathSampling(n_features=n) if mode == "paths" else None
    unknown = sorted(set(d) - {f.name for f in fields(PolicyOptConfig)})
    if unknown:
        raise ConfigError(f"unknown policy-optimisation settings {unknown}")
    return PolicyOptConfig(**d)


@dataclass(frozen=True, kw_only=True)
class PolicyOptConfig:
    """Policy optimisation on particles, with the paper's plateau schedule.

    Attributes:
        n_particles: Monte Carlo particles M.
        max_steps: Most Adam steps in one trial.
        lr: Initial learning rate.
        lr_factor: Learning-rate multiplier at each plateau.
        lr_min: Optimisation ends when the learning rate falls below this.
        p_dropout: Initial basis-dropout probability.
        p_dropout_reduction: Dropout decrease at each plateau.
        alpha_s: Smoothing of the monitoring signal s_j.
        sigma_s: Plateau threshold on |s_j|.
        n_s: Consecutive steps with |s_j| < sigma_s that make a plateau.
        min_steps: Steps before the monitor may act.
        common_random_numbers: Reuse the same initial states, GP noise and dropout masks at every
            step, so the objective is deterministic (a variance-reduction choice, not the paper's).
        max_nan_resamples: Redraws of a step whose particle cost is NaN before the policy is
            re-initialised.
        n_snapshot_particles: Particles stored in the trial's snapshot.
        keep_best: With common random numbers, return the parameters of the lowest cost seen, or
            the last iterate if that is better once both are evaluated without dropout on the same
            random numbers (guards against an optimisation that wanders off to a worse plateau).
        stall: An early convergence stop (`StallStop`; None: the paper's schedule alone).
        paths: Draw each particle's dynamics as one GP function for the whole rollout (`PathSampling`)
            instead of a fresh draw of the predictive at every step (None, the paper's). Measured and
            adopted by no preset; kept to reproduce its figure.
        optimizer: ``"adam"`` (the paper's) or ``"lbfgs"`` (quasi-Newton with a strong-Wolfe line
            search; needs ``common_random_numbers`` and no dropout, so the objective is deterministic;
            ``max_steps`` then counts objective evaluations).
        horizon_stages: Shorter horizons [s], increasing, each optimised for ``horizon_stage_steps``
            steps (no early stop) before the task's full horizon gets the schedule above: a horizon
            curriculum, warm-starting each stage from the last. Empty: the paper's (full horizon
            from the first step). Pathwise gradients through a long rollout of a fast unstable
            plant are dominated by the chaotic part of the trajectory after a fall; on the Qube
            (upright growth 15.7 1/s, 3 s horizon) a policy optimised on the true dynamics did not
            even learn to balance when started upright, and did with a 1 s horizon (BENCHMARKS.md).
        horizon_stage_steps: Steps of each horizon stage.
        compile: Run the optimisation steps' particle step (policy, stage cost, GP draw) through
            ``torch.compile`` (inductor, needs a C++ compiler), which fuses the many small
            elementwise passes over the (outputs, particles, training points) tensors that bound a
            step's time. Numerically the same steps up to floating-point rounding (~1e-11), not bit
            for bit the eager ones. Applies to full-state rollouts with a policy that does not track
            a reference; otherwise, or if compilation fails, the eager step runs and the trial's log
            says why (``compiled``, ``compile_note``). No-gradient evaluations stay eager.
    """

    n_particles: int = 400
    max_steps: int = 2000
    lr: float = 0.01
    lr_factor: float = 0.5
    lr_min: float = 0.0025
    p_dropout: float = 0.25
    p_dropout_reduction: float = 0.125
    alpha_s: float = 0.99
    sigma_s: float = 0.08
    n_s: int = 200
    min_steps: int = 200
    common_random_numbers: bool = False
    max_nan_resamples: int = 5
    n_snapshot_particles: int = 50
    keep_best: bool = True
    stall: StallStop | None = None
    paths: PathSampling | None = None
    optimizer: Literal["adam", "lbfgs"] = "adam"
    horizon_stages: tuple[float, ...] = ()
    horizon_stage_steps: int = 300
    compile: bool = False

    def __post_init__(self) -> None:
        check_int("n_particles", self.n_particles, low=1)
        try:  # JSON gives a list
            stages = tuple(float(h) for h in self.horizon_stages)
        except (TypeError, ValueError) as e:
            raise ConfigError(f"horizon_stages must be a sequence of durations [s], got {self.horizon_stages!r}") from e
        if any(not math.isfinite(h) or h <= 0 for h in stages) or any(b <= a for a, b in itertools.pairwise(stages)):
            raise ConfigError(f"horizon_stages must be finite, positive and increasing, got {stages}")
        object.__setattr__(self, "horizon_stages", stages)
        check_int("horizon_stage_steps", self.horizon_stage_steps, low=1)
        if not isinstance(self.compile, bool):
            raise ConfigError(f"compile must be True or False, got {self.compile!r}")
        if stages and self.optimizer != "adam":
            raise ConfigError("horizon_stages needs optimizer='adam'")
        check_int("max_steps", self.max_steps, low=1)
        check_positive("lr", self.lr)
        check_positive("lr_min", self.lr_min)
        if not 0 < self.lr_factor < 1:
            raise ConfigError(f"lr_factor must be in (0, 1), got {self.lr_factor}")
        if not 0 <= self.p_dropout < 1:
            raise ConfigError(f"p_dropout must be in [0, 1), got {self.p_dropout}")
        check_nonnegative("p_dropout_reduction", self.p_dropout_reduction)
        if not 0 <= self.alpha_s < 1:
            raise ConfigError(f"alpha_s must be in [0, 1), got {self.alpha_s}")
        check_positive("sigma_s", self.sigma_s)
        check_int("n_s", self.n_s, low=1)
        check_int("min_steps", self.min_steps, low=0)
        check_int("max_nan_resamples", self.max_nan_resamples, low=0)
        check_int("n_snapshot_particles", self.n_snapshot_particles, low=0)
        if isinstance(self.stall, dict):  # JSON
            object.__setattr__(self, "stall", StallStop(**self.stall))
        if isinstance(self.paths, dict):
            object.__setattr__(self, "paths", PathSampling(**self.paths))
        if self.stall is not None and not isinstance(self.stall, StallStop):
            raise ConfigError(f"stall must be a StallStop or None, got {self.stall!r}")
        if self.paths is not None and not isinstance(self.paths, PathSampling):
            raise ConfigError(f"paths must be a PathSampling or None, got {self.paths!r}")
        if self.stall is not None and self.stall.gate == "dropout-free" and not self.common_random_numbers:
            raise ConfigError("stall gate 'dropout-free' evaluates the policy on the common random numbers: "
                              "it needs common_random_numbers=True")
        if self.optimizer not in ("adam", "lbfgs"):
            raise ConfigError(f"optimizer must be 'adam' or 'lbfgs', got {self.optimizer!r}")
        if self.optimizer == "lbfgs" and (not self.common_random_numbers or self.p_dropout > 0):
            raise ConfigError("optimizer='lbfgs' needs a deterministic objective: common_random_numbers=True "
                              "and p_dropout=0")


@dataclass(frozen=True, kw_only=True)
class PMSConfig:
    """MC-PILCO4PMS: only positions measured.

    Attributes:
        online: The online velocity estimator run on the plant and inside every particle:
            ``"lowpass"`` (finite difference, then a Butterworth: MC-PILCO's) or ``"kalman"``
            (`KinematicKalmanFilter`, a white-acceleration Kalman filter per measured position).
        online_cutoff: Cut-off of the causal first-order Butterworth after the finite difference,
            as a fraction of the Nyquist frequency (MC-PILCO's: ``butter(1, 0.5)``).
        online_order: Butterworth order (1 or 2).
        kalman_accel_std: ``"kalman"``: white-acceleration std q [units/s²], one value or one per
            measured position with an unmeasured velocity (in state order).
        kalman_v0_std: ``"kalman"``: prior velocity std at the start of a rollout.
        offline_cutoff_hz: Cut-off of the zero-phase filter used on the GP's training data.
    """

    online: Literal["lowpass", "kalman"] = "lowpass"
    online_cutoff: float = 0.5
    online_order: int = 1
    kalman_accel_std: float | tuple[float, ...] = 10.0
    kalman_v0_std: float = 0.1
    offline_cutoff_hz: float = 5.0

    def __post_init__(self) -> None:
        if not 0 < self.online_cutoff < 1:
            raise ConfigError(f"online_cutoff is a fraction of Nyquist in (0, 1), got {self.online_cutoff}")
        if self.online not in ("lowpass", "kalman"):
            raise ConfigError(f"online must be 'lowpass' or 'kalman', got {self.online!r}")
        if isinstance(self.kalman_accel_std, list):
            object.__setattr__(self, "kalman_accel_std", tuple(self.kalman_accel_std))
        for q in np.atleast_1d(self.kalman_accel_std):
            check_positive("kalman_accel_std", float(q))
        check_positive("kalman_v0_std", self.kalman_v0_std)
        if self.online_order not in (1, 2):
            raise ConfigError(f"online_order must be 1 or 2, got {self.online_order}")
        check_positive("offline_cutoff_hz", self.offline_cutoff_hz)


@dataclass(frozen=True, kw_only=True)
class MCPilcoConfig:
    """The whole MC-PILCO run.

    Attributes:
        n_trials: Policy trials after the exploration.
        exploration_duration: Seconds of exploration data before trial 0.
        exploration: ``"uniform"`` (u ~ U(-u_max, u_max) each step, MC-PILCO's), ``"sinusoids"``, or
            ``"pd"``: a PD controller on the task's reference with gains ``exploration_pd`` (MC-PILCO's
            poorly tuned exploration of its UR5 tracking scenario).
        exploration_pd: (kp, kd) of the ``"pd"`` exploration.
        policy: RBF policy settings.
        gp: GP model settings.
        drop_inputs: States left out of the GP inputs.
        delta_states: States without a velocity (the Ball Balancer's hidden plate angles) that the
            speed-integration GPs learn as Δx = x⁺ - x (`VelocityTarget`).
        data_limits: ``((name, limit), ...)``: a transition in which that state reaches ±limit (at
            either end) is left out of the model's data. For a plant's end stops: a cart pinned at the
            end of its slider, or thrown back by it, follows a non-smooth constraint force that a smooth
            GP cannot fit and spreads to the free motion nearby (on the MuJoCo cart-pole, such data
            taught the model a swing-up off the stop; BENCHMARKS.md). Empty: every transition is kept.
        cost_barriers: ``((name, bound), ...)``: the policy is optimised on the task's cost plus a
            logistic barrier on each named state's magnitude, half its weight at ±bound
            (`controlkit.core.costs.BarrierCost`, weight 1, steepness ``barrier_steepness``). For
            walls the plant has and a smooth model lacks: the Qube's arm limiter takes over beyond
            ±1.5 rad, while the GP's particles, which know no wall, swung the pendulum up with the arm
            at up to 35 rad. The plant rollouts' costs, and everything reported, stay the task's.
        barrier_steepness: k of every barrier [1/unit of the state].
        keep_previous: From the second trial on, deploy the previous trial's policy instead of the
            newly optimised one when its particle cost on the newly fitted model is lower: both
            without dropout, on one draw of initial particles and model noise made after the
            optimisation (not the one it ran on, which favours the new policy). Not the paper's
            rule: a guard against an optimisation that ends worse than where it started, in the
            model it optimised on. The trial's summary row says whether it applied
            (``kept_previous``) and both policies' costs on that draw (``previous_particle_cost``,
            ``new_particle_cost``; ``particle_cost`` is the deployed one's).
        policy_opt: Policy optimisation settings for every trial...
        first_policy_opt: ...except trial 0, when given.
        pms: Partially-measured-system settings (None: all states measured).
    """

    n_trials: int = 5
    exploration_duration: float = 3.0
    exploration: Literal["uniform", "sinusoids", "pd"] = "uniform"
    exploration_pd: tuple[float, float] = (1.0, 0.01)
    policy: RBFPolicyConfig = field(default_factory=RBFPolicyConfig)
    gp: GPConfig = field(default_factory=GPConfig)
    drop_inputs: tuple[str, ...] = ()
    delta_states: tuple[str, ...] = ()
    data_limits: tuple[tuple[str, float], ...] = ()
    cost_barriers: tuple[tuple[str, float], ...] = ()
    barrier_steepness: float = 10.0
    keep_previous: bool = False
    policy_opt: PolicyOptConfig = field(default_factory=lambda: PolicyOptConfig(max_steps=4000))
    first_policy_opt: PolicyOptConfig | None = field(default_factory=lambda: PolicyOptConfig(max_steps=2000))
    pms: PMSConfig | None = None

    def __post_init__(self) -> None:
        check_int("n_trials", self.n_trials, low=1)
        check_positive("exploration_duration", self.exploration_duration)
        if self.exploration not in ("uniform", "sinusoids", "pd"):
            raise ConfigError(f"exploration must be 'uniform', 'sinusoids' or 'pd', got {self.exploration!r}")
        pd = tuple(self.exploration_pd)
        if len(pd) != 2 or not all(isinstance(v, (int, float)) and math.isfinite(v) and v >= 0 for v in pd):
            raise ConfigError(f"exploration_pd must be (kp, kd), two finite numbers >= 0, got {self.exploration_pd!r}")
        limits = check_state_pairs("data_limits", self.data_limits, "limit")
        object.__setattr__(self, "data_limits", limits)
        object.__setattr__(self, "cost_barriers", check_state_pairs("cost_barriers", self.cost_barriers, "bound"))
        check_positive("barrier_steepness", self.barrier_steepness)
        if not isinstance(self.keep_previous, bool):
            raise ConfigError(f"keep_previous must be True or False, got {self.keep_previous!r}")

    def policy_opt_for(self, trial: int) -> PolicyOptConfig:
        """Settings of trial ``trial`` (0-based)."""
        return self.first_policy_opt if trial == 0 and self.first_policy_opt is not None else self.policy_opt

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form."""
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> MCPilcoConfig:
        """Inverse of `to_dict`."""
        d = dict(d)
        d["policy"] = RBFPolicyConfig(**d["policy"])
        d["gp"] = GPConfig.from_dict(d["gp"])
        d["policy_opt"] = policy_opt_from_dict(d["policy_opt"])
        d["first_policy_opt"] = policy_opt_from_dict(d["first_policy_opt"]) if d.get("first_policy_opt") else None
        d["pms"] = PMSConfig(**d["pms"]) if d.get("pms") else None
        d["drop_inputs"] = tuple(d.get("drop_inputs", ()))
        d["delta_states"] = tuple(d.get("delta_states", ()))
        if "exploration_pd" in d:
            d["exploration_pd"] = tuple(d["exploration_pd"])
        return cls(**d)
