"""A neural-network ensemble dynamics model (as in the Quanser course report's learned-model MPC).

E members, each an MLP on standardised features predicting the standardised target (the state
change by default), trained on bootstrap resamples with Adam on the mean squared error. All members
run as one batched network (weights (E, in, out), ``baddbmm``). The prediction is the members'
mean; the spread between members is the (epistemic) variance.

References:
    Chua, Calandra, McAllister, Levine, "Deep reinforcement learning in a handful of trials using
    probabilistic dynamics models" (PETS), NeurIPS 2018 — ensembles for model uncertainty.
    Nagabandi, Kahn, Fearing, Levine, "Neural network dynamics for model-based deep RL with
    model-free fine-tuning", ICRA 2018 — normalised MLP predicting the state change.
"""

from __future__ import annotations

import itertools
import json
import math
import os
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch
from numpy.typing import ArrayLike

from ..core.errors import ConfigError, NonFiniteError, ShapeError, as_array, check_int, check_positive
from ..core.io import atomic_write, atomic_write_text, read_saved_config
from ..core.signals import SignalSpec, signals_from_json, signals_to_json
from ..data.features import AngleFeatures, DeltaTarget, Target, make_target

__all__ = ["EnsembleConfig", "EnsembleDynamicsModel"]

_ACT = {"relu": torch.relu, "tanh": torch.tanh, "silu": torch.nn.functional.silu}


@dataclass(frozen=True, kw_only=True)
class EnsembleConfig:
    """Settings of `EnsembleDynamicsModel`.

    Attributes:
        n_members: Ensemble size E.
        hidden: Hidden layer widths.
        activation: ``"relu"``, ``"tanh"`` or ``"silu"``.
        epochs: Passes over the data.
        batch_size: Minibatch size.
        lr: Adam learning rate.
        weight_decay: L2 penalty.
        bootstrap: Train each member on a bootstrap resample.
        min_var: Floor of the predictive variance (standardised units).
    """

    n_members: int = 5
    hidden: tuple[int, ...] = (128, 128)
    activation: Literal["relu", "tanh", "silu"] = "silu"
    epochs: int = 150
    batch_size: int = 64
    lr: float = 1e-3
    weight_decay: float = 1e-5
    bootstrap: bool = True
    min_var: float = 1e-8

    def __post_init__(self) -> None:
        check_int("n_members", self.n_members, low=1)
        check_int("epochs", self.epochs, low=0)
        check_int("batch_size", self.batch_size, low=1)
        check_positive("lr", self.lr)
        if not self.hidden or any(h < 1 for h in self.hidden):
            raise ConfigError(f"hidden must be a non-empty tuple of positive widths, got {self.hidden}")
        if self.activation not in _ACT:
            raise ConfigError(f"activation must be one of {sorted(_ACT)}, got {self.activation!r}")


class _BatchedMLP(torch.nn.Module):
    def __init__(self, n: int, sizes: list[int], activation: str, generator: torch.Generator) -> None:
        super().__init__()
        self.weights = torch.nn.ParameterList()
        self.biases = torch.nn.ParameterList()
        for a, b in itertools.pairwise(sizes):
            bound = 1 / math.sqrt(a)
            w = (torch.rand(n, a, b, generator=generator, dtype=torch.float64) * 2 - 1) * bound
            self.weights.append(torch.nn.Parameter(w))
            self.biases.append(torch.nn.Parameter(torch.zeros(n, 1, b, dtype=torch.float64)))
        self.act = _ACT[activation]

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        """Z (E, B, in) -> (E, B, out)."""
        h = z
        for i, (w, b) in enumerate(zip(self.weights, self.biases)):
            h = torch.baddbmm(b, h, w)
            if i < len(self.weights) - 1:
                h = self.act(h)
        return h


class EnsembleDynamicsModel:
    """Ensemble of MLPs behind the `DynamicsModel` interface.

    Args:
        states: The plant's state signals.
        nu: Number of inputs.
        config: `EnsembleConfig`.
        target: What is learned (default `DeltaTarget`: the state change).
        seed: Seed of the weight initialisation and of the minibatch order.
    """

    def __init__(self, states: SignalSpec, nu: int, config: EnsembleConfig | None = None, *,
                 target: Target | None = None, seed: int = 0) -> None:
        self.states, self.nu, self.nx = states, int(nu), len(states)
        self.config = config or EnsembleConfig()
        self.target = target or DeltaTarget(states)
        self.features = AngleFeatures(states, nu)
        self.seed = int(seed)
        self.net: _BatchedMLP | None = None
        self.stats: dict[str, torch.Tensor] = {}
        self.fit_log: dict[str, Any] = {}

    @property
    def n_outputs(self) -> int:
        """Number of predicted outputs."""
        return self.target.n_outputs

    def _build(self) -> None:
        g = torch.Generator().manual_seed(self.seed)
        sizes = [self.features.dim, *self.config.hidden, self.n_outputs]
        self.net = _BatchedMLP(self.config.n_members, sizes, self.config.activation, g)

    def fit(self, X: ArrayLike, U: ArrayLike, X_next: ArrayLike, *, generator: Any = None,
            warm_start: bool = False) -> EnsembleDynamicsModel:
        """Train all members on X (N, nx), U (N, nu) -> X_next (N, nx).

        ``warm_start`` continues from the current weights (a fitted model; the normalisation is
        recomputed on the new data), as the course report's loop does when data is added.
        ``generator`` is accepted for the `DynamicsModel` contract: the members draw from the
        model's own seed.
        """
        t0 = time.perf_counter()
        X = as_array("X", X, (None, self.nx), finite=False)
        U = as_array("U", U, (X.shape[0], self.nu), finite=False)
        Xn = as_array("X_next", X_next, (X.shape[0], self.nx), finite=False)
        for n, a in (("X", X), ("U", U), ("X_next", Xn)):
            if not np.all(np.isfinite(a)):
                raise NonFiniteError(f"training data {n} holds NaN/inf; remove or repair those rows")
        if X.shape[0] < 2:
            raise ValueError(f"too few training points: {X.shape[0]}")
        Xt, Ut, Xnt = (torch.as_tensor(a) for a in (X, U, Xn))
        Z = self.features(Xt, Ut)
        Y = self.target.targets(Xt, Xnt)
        self.stats = {"z_mu": Z.mean(0), "z_sd": Z.std(0).clamp_min(1e-8),
                      "y_mu": Y.mean(0), "y_sd": Y.std(0).clamp_min(1e-8)}
        Zs = (Z - self.stats["z_mu"]) / self.stats["z_sd"]
        Ys = (Y - self.stats["y_mu"]) / self.stats["y_sd"]
        if not (warm_start and self.net is not None):
            self._build()
        for p in self.net.parameters():
            p.requires_grad_(True)
        cfg = self.config
        g = torch.Generator().manual_seed(self.seed + 1)
        N, E = Z.shape[0], cfg.n_members
        idx = (torch.randint(0, N, (E, N), generator=g) if cfg.bootstrap else torch.arange(N).expand(E, N))
        opt = torch.optim.Adam(self.net.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
        losses = []
        for _ in range(cfg.epochs):
            perm = idx[:, torch.randperm(N, generator=g)]
            total = 0.0
            for s in range(0, N, cfg.batch_size):
                b = perm[:, s : s + cfg.batch_size]
                loss = ((self.net(Zs[b]) - Ys[b]) ** 2).mean()
                opt.zero_grad()
                loss.backward()
                opt.step()
                total += float(loss.detach()) * b.shape[1]
            losses.append(total / N)
        for p in self.net.parameters():
            p.requires_grad_(False)
        self.fit_log = {"n_points": N, "losses": losses, "seconds": time.perf_counter() - t0}
        return self

    def _members(self, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        if self.net is None:
            raise RuntimeError("the model is not fitted; call fit(X, U, X_next) first")
        if x.ndim != 2 or x.shape[1] != self.nx or u.shape != (x.shape[0], self.nu):
            raise ShapeError(f"x {tuple(x.shape)}, u {tuple(u.shape)}: expected (P, {self.nx}) and (P, {self.nu})")
        z = (self.features(x, u) - self.stats["z_mu"]) / self.stats["z_sd"]
        out = self.net(z.unsqueeze(0).expand(self.config.n_members, *z.shape))
        return out * self.stats["y_sd"] + self.stats["y_mu"]  # (E, P, m)

    def predict_members(self, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        """Each member's next-state mean for its own particles: x (E, B, nx), u (E, B, nu) -> (E, B, nx).

        Trajectory sampling over members (PETS' TS-∞ with the members' means): member e propagates
        the states in ``x[e]`` only, so E trajectories of one action sequence stay apart.
        """
        if self.net is None:
            raise RuntimeError("the model is not fitted; call fit(X, U, X_next) first")
        E = self.config.n_members
        if x.ndim != 3 or x.shape[0] != E or x.shape[2] != self.nx or u.shape != (*x.shape[:2], self.nu):
            raise ShapeError(f"x {tuple(x.shape)}, u {tuple(u.shape)}: expected ({E}, B, {self.nx}) and "
                             f"({E}, B, {self.nu})")
        B = x.shape[1]
        xf, uf = x.reshape(E * B, self.nx), u.reshape(E * B, self.nu)
        z = (self.features(xf, uf) - self.stats["z_mu"]) / self.stats["z_sd"]
        out = self.net(z.reshape(E, B, -1)) * self.stats["y_sd"] + self.stats["y_mu"]
        return self.target.assemble(xf, out.reshape(E * B, -1)).reshape(E, B, self.nx)

    def predict_outputs(self, x: torch.Tensor, u: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Members' mean and variance of the outputs (P, m)."""
        out = self._members(x, u)
        var = out.var(0, unbiased=False) if self.config.n_members > 1 else torch.zeros_like(out[0])
        return out.mean(0), var + self.config.min_var * self.stats["y_sd"] ** 2

    def predict(self, x: torch.Tensor, u: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Next-state mean and variance (P, nx)."""
        mean, var = self.predict_outputs(x, u)
        return self.target.assemble(x, mean), self.target.assemble_var(var)

    def sample(self, x: torch.Tensor, u: torch.Tensor, eps: torch.Tensor) -> torch.Tensor:
        """Gaussian reparameterised sample from the members' mean and spread."""
        mean, var = self.predict_outputs(x, u)
        return self.target.assemble(x, mean + var.sqrt() * eps)

    def save(self, directory: str | os.PathLike[str]) -> Path:
        """``config.json`` + ``state.pt`` (tensors only)."""
        if self.net is None:
            raise RuntimeError("nothing to save: the model is not fitted")
        d = Path(directory)
        d.mkdir(parents=True, exist_ok=True)
        cfg = {"format": "controlkit.EnsembleDynamicsModel/1", "config": asdict(self.config),
               "states": signals_to_json(self.states), "nu": self.nu, "target": self.target.to_config(),
               "seed": self.seed}
        state = {**{f"net.{k}": v for k, v in self.net.state_dict().items()}, **self.stats}
        atomic_write(d / "state.pt", lambda p: torch.save(state, p))
        atomic_write_text(d / "config.json", json.dumps(cfg, indent=2))
        return d

    @classmethod
    def load(cls, directory: str | os.PathLike[str]) -> EnsembleDynamicsModel:
        """Rebuild a saved ensemble."""
        d = Path(directory)
        cfg = read_saved_config(d, "controlkit.EnsembleDynamicsModel/1", "EnsembleDynamicsModel")
        states = signals_from_json(cfg["states"])
        c = dict(cfg["config"])
        c["hidden"] = tuple(c["hidden"])
        m = cls(states, cfg["nu"], EnsembleConfig(**c), target=make_target(cfg["target"], states), seed=cfg["seed"])
        m._build()
        state = torch.load(d / "state.pt", weights_only=True)
        m.net.load_state_dict({k[4:]: v for k, v in state.items() if k.startswith("net.")})
        for p in m.net.parameters():
            p.requires_grad_(False)
        m.stats = {k: state[k] for k in ("z_mu", "z_sd", "y_mu", "y_sd")}
        return m
