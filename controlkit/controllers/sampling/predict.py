"""Prediction models for sampling MPC: batched torch steps of a plant, an ensemble or any dynamics model.

A predictor propagates M parallel copies of every candidate sequence (M = 1 for a deterministic
model, the ensemble size for trajectory sampling over members) and `sequence_costs` sums the
task's stage cost (its torch form) over the horizon, averaged over the copies.

* `PlantPredictor`: the true (or nominal) CasADi plant's own discrete map, through
  `controlkit.models.CasadiTorch` (compiled C when a C compiler exists): the optimiser can be judged
  apart from any learned model.
* `EnsemblePredictor`: `EnsembleDynamicsModel` members, each propagating its own trajectory.
* `MeanPredictor`: the predictive mean of any `DynamicsModel` (a GP).
"""

from __future__ import annotations

from typing import Any, Protocol

import casadi as ca
import numpy as np
import torch

from ...core.ccompiler import c_compiler
from ...core.costs import StageFunction
from ...core.plant import DiscretizationSpec, SymbolicPlant
from ...models.base import DynamicsModel
from ...models.casadi_torch import CasadiTorch, compiled
from ...models.ensemble import EnsembleDynamicsModel

__all__ = ["EnsemblePredictor", "FusedSequenceCost", "MeanPredictor", "PlantPredictor", "Predictor", "make_predictor",
           "sequence_costs"]


class Predictor(Protocol):
    """x (M, B, nx), u (M, B, nu) -> x⁺ (M, B, nx); ``copies`` = M."""

    nx: int
    nu: int
    copies: int

    def step(self, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        """Next states of every copy."""
        ...


class PlantPredictor:
    """A CasADi plant's discrete map as a batched torch step.

    Args:
        plant: The model to predict with.
        spec: Its discretisation (scheme, sub-steps, dt).
        compile: Compiled C (default: when a C compiler is found) or CasADi's virtual machine.
    """

    copies = 1

    def __init__(self, plant: SymbolicPlant, spec: DiscretizationSpec, *, compile: bool | None = None) -> None:
        if spec.scheme == "cvodes":
            raise ValueError("sampling MPC steps the model thousands of times per control step: use a fixed-step "
                             "scheme (rk4 with sub-steps), not cvodes")
        self.plant, self.spec = plant, spec
        self.nx, self.nu = plant.nx, plant.nu
        self.compiled = c_compiler() is not None if compile is None else bool(compile)
        self._F = plant.discretize(spec)
        self._f: CasadiTorch | None = None  # built on the first step (a fused cost never needs it)
        self._fused: dict[tuple, FusedSequenceCost] = {}  # keyed by (stage, horizon, terminal weight)

    def step(self, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        """x⁺ (M, B, nx) of x (M, B, nx), u (M, B, nu)."""
        M, B = x.shape[:2]
        if self._f is None:
            self._f = CasadiTorch(self._F, compile=self.compiled)
        return self._f(x.reshape(M * B, self.nx), u.reshape(M * B, self.nu)).reshape(M, B, self.nx)

    def fused_cost(self, stage: StageFunction, horizon: int, terminal_weight: float) -> FusedSequenceCost:
        """The whole horizon's cost as one function of (x0, U) (built once per setting, cached)."""
        key = (stage, int(horizon), float(terminal_weight))  # the stage itself: an id could be reused
        if key not in self._fused:
            self._fused[key] = FusedSequenceCost(self._F, stage, horizon, terminal_weight, compile=self.compiled)
        return self._fused[key]


class FusedSequenceCost:
    """J(x0, U) = Σ_k l(x_k, u_k) + w · l(x_H, 0) along a discrete map, as one CasADi function.

    The map is unrolled over the horizon symbolically and, with ``compile``, generated as C that
    loops over the candidate sequences: one call per batch instead of one per horizon step (a
    batch of 500 sequences over 30 steps: one C call instead of 60 torch-CasADi round trips).

    Args:
        F: Discrete map ``F(x, u) -> x_next`` (SX-evaluable: a fixed-step scheme).
        stage: Time-invariant stage cost.
        horizon: H.
        terminal_weight: w.
        compile: Compiled C or CasADi's virtual machine (mapped).
    """

    def __init__(self, F: ca.Function, stage: StageFunction, horizon: int, terminal_weight: float, *,
                 compile: bool) -> None:
        nx, nu = F.size1_in(0), F.size1_in(1)
        self.nx, self.nu, self.H = nx, nu, int(horizon)
        x0, Uf = ca.SX.sym("x0", nx), ca.SX.sym("U", self.H * nu)
        x, J = x0, 0
        for k in range(self.H):
            u = Uf[k * nu:(k + 1) * nu]
            J = J + stage.casadi(x, u)
            x = F(x, u)
        if terminal_weight:
            J = J + terminal_weight * stage.casadi(x, ca.SX.zeros(nu))
        self.fn = ca.Function(f"ck_seqcost_{F.name()}_{self.H}", [x0, Uf], [J], ["x0", "U"], ["J"])
        self._c = compiled([self.fn], self.fn.name()) if compile else None
        self._maps: dict[int, ca.Function] = {}

    def __call__(self, x0: torch.Tensor, U: torch.Tensor) -> torch.Tensor:
        """Costs (S,) of U (S, H, nu) from x0 (nx,)."""
        S = U.shape[0]
        X0 = x0.to(torch.float64).reshape(1, self.nx).expand(S, self.nx).contiguous()
        Uf = U.to(torch.float64).reshape(S, self.H * self.nu).contiguous()
        if self._c is not None:
            (J,) = self._c(self.fn.name(), [X0, Uf])
            return J.reshape(S)
        if S not in self._maps:
            self._maps[S] = self.fn.map(S)
        return torch.as_tensor(np.asarray(self._maps[S](X0.numpy().T, Uf.numpy().T)).reshape(S))


class EnsemblePredictor:
    """Trajectory sampling over the members of a fitted `EnsembleDynamicsModel` (their means)."""

    def __init__(self, model: EnsembleDynamicsModel) -> None:
        self.model = model
        self.nx, self.nu = model.nx, model.nu
        self.copies = model.config.n_members

    def step(self, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        """Member e steps the states x[e] (E, B, nx)."""
        return self.model.predict_members(x, u)


class MeanPredictor:
    """The predictive mean of a `DynamicsModel` (one copy)."""

    copies = 1

    def __init__(self, model: DynamicsModel) -> None:
        self.model = model
        self.nx, self.nu = model.nx, model.nu

    def step(self, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        """x⁺ (M, B, nx) of x (M, B, nx), u (M, B, nu)."""
        M, B = x.shape[:2]
        mean, _ = self.model.predict(x.reshape(M * B, self.nx), u.reshape(M * B, self.nu))
        return mean.reshape(M, B, self.nx)


def make_predictor(model: Any, spec: DiscretizationSpec | None = None) -> Predictor:
    """The predictor for a CasADi plant (needs ``spec``), an ensemble or another dynamics model."""
    if isinstance(model, SymbolicPlant):
        if spec is None:
            raise ValueError("a CasADi plant needs its DiscretizationSpec to predict")
        return PlantPredictor(model, spec)
    if isinstance(model, EnsembleDynamicsModel):
        return EnsemblePredictor(model)
    if hasattr(model, "predict") and hasattr(model, "nx"):
        return MeanPredictor(model)
    if hasattr(model, "step") and hasattr(model, "copies"):
        return model
    raise TypeError(f"cannot predict with a {type(model).__name__}: expected a SymbolicPlant, an "
                    "EnsembleDynamicsModel, a DynamicsModel or a Predictor")


@torch.no_grad()
def sequence_costs(predictor: Predictor, stage: list[StageFunction], terminal: StageFunction | None,
                   x0: torch.Tensor, U: torch.Tensor, terminal_weight: float = 1.0) -> torch.Tensor:
    """Costs (S,) of the sequences U (S, H, nu) from x0 (nx,), averaged over the predictor's copies.

    ``stage[k]`` is the stage cost at horizon step k (H of them); the terminal state is charged
    ``terminal_weight · terminal(x_H, 0)``. A trajectory leaving the finite numbers gives NaN/inf
    (the optimiser ranks it worst).
    """
    S, H, nu = U.shape
    M = predictor.copies
    x = x0.to(torch.float64).reshape(1, 1, -1).expand(M, S, -1)
    J = torch.zeros(M, S, dtype=torch.float64)
    Ub = U.unsqueeze(0).expand(M, S, H, nu)
    for k in range(H):
        u = Ub[:, :, k]
        J = J + stage[k].torch(x.reshape(M * S, -1), u.reshape(M * S, nu)).reshape(M, S)
        x = predictor.step(x, u)
    if terminal is not None and terminal_weight:
        J = J + terminal_weight * terminal.torch(x.reshape(M * S, -1),
                                                 torch.zeros(M * S, nu, dtype=torch.float64)).reshape(M, S)
    return J.mean(0)
