"""Sampling MPC: a derivative-free optimiser over action sequences on a prediction model.

Every control step the optimiser spends its budget on sequences from the current state (the
task's stage cost summed over the horizon on the predictor, averaged over ensemble members),
warm-started with the previous plan shifted by one step (its last input repeated); the first
input of the optimiser's result is applied (the best sequence found; MPPI's weighted mean).
``step_info`` records that sequence's predicted cost, the
evaluations, how many of them were non-finite and the optimiser's wall time.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray

from ...core.errors import ConfigError, as_vector, check_int
from ...core.task import Task
from ..kind import ControllerKind
from .optimizers import SequenceOptimizer
from .predict import Predictor, sequence_costs

__all__ = ["KIND", "SamplingMPC"]


class SamplingMPC:
    """Receding-horizon control with a `SequenceOptimizer` on a `Predictor`.

    Args:
        predictor: The prediction model (see `controlkit.controllers.sampling.predict`).
        task: Gives the stage cost (``at(k)`` for time-varying ones) and dt.
        optimizer: The sequence optimiser (its input box is the MPC's; its horizon is the number of
            knots the sequence is parametrised by).
        horizon: Prediction horizon H in steps (default: the optimiser's horizon, one knot per
            step). With more steps than knots the input is the linear interpolation between K
            knots spread evenly over the horizon (as MuJoCo MPC's predictive sampling does with
            splines): fewer, smoother decision variables, so a sampler can plan a swing-up's
            long manoeuvres.
        terminal_weight: Weight of the stage cost at the horizon's last state (input 0).
        seed: Seed of the optimiser's random numbers (``reset(seed=)`` replaces it).
        shift: Warm start from the shifted previous plan (False: from the box centre every step).
    """

    def __init__(self, predictor: Predictor, task: Task, optimizer: SequenceOptimizer, *, horizon: int | None = None,
                 terminal_weight: float = 1.0, seed: int = 0, shift: bool = True) -> None:
        if task.cost is None:
            raise ConfigError("sampling MPC minimises the task's cost; the task has none")
        if predictor.nu != optimizer.nu:
            raise ConfigError(f"the predictor has {predictor.nu} inputs, the optimiser's box {optimizer.nu}")
        self.predictor, self.task, self.optimizer = predictor, task, optimizer
        self.terminal_weight, self.shift = float(terminal_weight), bool(shift)
        self.K = optimizer.horizon
        self.H = check_int("horizon", horizon, low=self.K) if horizon is not None else self.K
        # U (H, nu) = W (H, K) @ knots (K, nu); the shifted warm start: the spline one step later
        self._W = _interpolation(self.H, self.K, 0.0)
        self._W_shift = torch.linalg.lstsq(self._W, _interpolation(self.H, self.K, 1.0)).solution if self.K < self.H \
            else None
        self.step_info: dict[str, Any] = {}
        self._seed = int(seed)
        # a CasADi plant and a time-invariant cost: the horizon's cost as one compiled function
        self._fused = None
        if hasattr(predictor, "fused_cost") and not task.cost.time_varying:
            self._fused = predictor.fused_cost(task.cost, self.H, self.terminal_weight)
        self.reset()

    def reset(self, *, seed: int | None = None) -> None:
        """Forget the plan; reseed the optimiser (``seed`` or the one given at construction)."""
        if seed is not None:
            self._seed = int(seed)
        self._g = torch.Generator().manual_seed(self._seed)
        self._plan: torch.Tensor | None = None

    @property
    def plan(self) -> NDArray[np.float64] | None:
        """The last plan's inputs (H, nu), or None before the first call."""
        return None if self._plan is None else (self._W @ self._plan).numpy().copy()

    def _stages(self, k0: int) -> list:
        cost = self.task.cost
        if not cost.time_varying:
            return [cost] * self.H
        last = cost.n_steps - 1
        return [cost.at(min(k0 + k, last)) for k in range(self.H + 1)]

    def __call__(self, t: float, x_hat: NDArray[np.float64]) -> NDArray[np.float64]:
        """The first input of the optimiser's sequence from x_hat (the best found; MPPI's weighted mean)."""
        x_hat = as_vector("x_hat", x_hat, self.predictor.nx)
        k0 = round(t / self.task.dt)
        stages = self._stages(k0)
        terminal = stages[self.H] if len(stages) > self.H else stages[-1]
        x0 = torch.as_tensor(x_hat, dtype=torch.float64)
        init = None
        if self._plan is not None and self.shift:
            init = self._shifted(self._plan)
        W = self._W if self.K < self.H else None

        fused = self._fused

        def objective(U: torch.Tensor) -> torch.Tensor:
            if W is not None:
                U = torch.einsum("hk,skn->shn", W, U)
            if fused is not None:
                return fused(x0, U)
            return sequence_costs(self.predictor, stages[: self.H], terminal, x0, U, self.terminal_weight)

        t0 = time.perf_counter()
        res = self.optimizer.minimize(objective, init, self._g)
        solve_s = time.perf_counter() - t0
        failed = not np.isfinite(res.cost)
        self.step_info = {"cost": res.cost, "evaluations": res.n_evals, "nonfinite": res.n_nonfinite,
                          "solve_s": solve_s, "failed": failed}
        if failed and self._plan is not None:  # nothing finite found: keep to the shifted old plan
            self._plan = self._shifted(self._plan)
        elif failed:
            self._plan = self.optimizer.initial_plan(None)
        else:
            self._plan = res.U
        return self._plan[0].numpy().copy()  # knot 0 is the first step's input

    def _shifted(self, knots: torch.Tensor) -> torch.Tensor:
        if self._W_shift is None:
            return torch.cat([knots[1:], knots[-1:]])
        return self.optimizer.clip(self._W_shift @ knots)


def _interpolation(H: int, K: int, offset: float) -> torch.Tensor:
    """(H, K) weights of linear interpolation between K knots over steps 0 .. H-1, at steps k + offset.

    Steps past the last knot take its value.
    """
    if K == H and offset == 0.0:
        return torch.eye(H, dtype=torch.float64)
    tk = torch.linspace(0, H - 1, K, dtype=torch.float64) if K > 1 else torch.zeros(1, dtype=torch.float64)
    t = (torch.arange(H, dtype=torch.float64) + offset).clamp(max=H - 1)
    if K == 1:
        return torch.ones(H, 1, dtype=torch.float64)
    seg = torch.clamp(torch.searchsorted(tk, t, right=True) - 1, 0, K - 2)
    a = (t - tk[seg]) / (tk[seg + 1] - tk[seg])
    W = torch.zeros(H, K, dtype=torch.float64)
    W[torch.arange(H), seg] = 1 - a
    W[torch.arange(H), seg + 1] = a
    return W


# ---------------------------------------------------------------------------------------- the sampling-mpc kind
def _box(plant, task):
    lo = task.constraints.u_low if task.constraints.u_low is not None else getattr(plant.inputs, "low", None)
    hi = task.constraints.u_high if task.constraints.u_high is not None else getattr(plant.inputs, "high", None)
    return lo, hi


def _sampling_check(plant, sim, task, s) -> str | None:
    from ...core.plant import SymbolicPlant
    from .optimizers import OPTIMIZERS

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
    from ...core.plant import DiscretizationSpec
    from .optimizers import make_optimizer
    from .predict import PlantPredictor

    lo, hi = _box(plant, task)
    pred = PlantPredictor(plant, DiscretizationSpec(dt=task.dt, scheme=predict_scheme, substeps=predict_substeps))
    opt = make_optimizer(optimizer, knots or horizon, lo, hi, budget=budget, **dict(options or {}))
    return SamplingMPC(pred, task, opt, horizon=horizon, terminal_weight=terminal_weight,
                       seed=int(rng.integers(2**31)))


#: The ``sampling-mpc`` kind: a sequence optimiser on the nominal plant's RK4 map.
KIND = ControllerKind(
    "sampling-mpc", _sampling,
    {"optimizer": "mppi", "horizon": 15, "knots": None, "budget": 1000, "options": {}, "predict_scheme": "rk4",
     "predict_substeps": 1, "terminal_weight": 1.0}, _sampling_check,
    description="sampling MPC (random, cem, mppi, abc, cannon) on the nominal CasADi plant")
