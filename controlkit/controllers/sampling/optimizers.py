"""Derivative-free optimisers over action sequences, batched in torch, at a fixed evaluation budget.

Every optimiser minimises ``objective(U) -> J`` where ``U`` is a (S, H, nu) batch of action
sequences inside the box [low, high] and ``J`` (S,) their costs. ``budget`` is the number of
sequences evaluated per call, the same for every method (counted, and tested), so methods compare
at equal work. A NaN or infinite cost is counted (``n_nonfinite``) and ranked worst (+inf); it is
never replaced by a finite number. ``init`` is the warm start (the caller's shifted previous plan).

* `RandomShooting`: ``budget`` sequences uniform in the box (the warm start is one of them).
* `CEM`: the cross-entropy method (Rubinstein; Botev et al.): Gaussian around the mean, refit on
  the elites, ``iterations`` rounds, the box enforced by clipping.
* `MPPI`: model-predictive path integral control (Williams, Aldrich, Theodorou, "Model predictive
  path integral control: from theory to parallel computation", JGCD 2017): Gaussian perturbations
  of the warm start (optionally low-pass filtered in time, as mbrl-lib's ``beta``), exponentially
  weighted by cost at temperature ``temperature`` (relative to the batch's cost spread); the
  applied sequence is the weighted mean (``select="best"``: the best sample instead, a variant).

`OptimResult.U` is the sequence the controller applies: the best sequence evaluated, except for
MPPI, whose weighted mean is evaluated as the last of its budget and applied whatever its cost.
* `ABC`: the artificial bee colony (Karaboga, "An idea based on honey bee swarm for numerical
  optimization", 2005): employed, onlooker and scout bees over ``n_sources`` food sources.
* `Cannon`: the Quanser course report's "cannon" search: per-coordinate bisection, each step
  moving one coordinate towards its better bound, until the moves are smaller than ``tol``;
  ``restarts`` cannons run side by side.
"""

from __future__ import annotations

import abc
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch
from numpy.typing import ArrayLike

from ...core.errors import ConfigError, NonFiniteError, ShapeError, check_int, check_positive

__all__ = ["ABC", "CEM", "MPPI", "OPTIMIZERS", "Cannon", "OptimResult", "RandomShooting", "SequenceOptimizer",
           "make_optimizer"]

Objective = Callable[[torch.Tensor], torch.Tensor]


@dataclass
class OptimResult:
    """What one call found.

    Attributes:
        U: The sequence to apply (H, nu): the best one evaluated, or MPPI's weighted mean.
        cost: Its cost (+inf when it was non-finite, or nothing finite was found).
        n_evals: Sequences evaluated (= the budget).
        n_nonfinite: Evaluations whose cost was NaN or infinite.
        mean: The method's distribution mean or final iterate (H, nu): the next warm start.
    """

    U: torch.Tensor
    cost: float
    n_evals: int
    n_nonfinite: int
    mean: torch.Tensor
    extra: dict[str, Any] = field(default_factory=dict)


class SequenceOptimizer(abc.ABC):
    """Minimise a batched objective over (H, nu) sequences in a box with ``budget`` evaluations.

    Args:
        horizon: H.
        low: Lower input bound (nu,).
        high: Upper input bound (nu,).
        budget: Sequences evaluated per call.
    """

    name: str = ""

    def __init__(self, horizon: int, low: ArrayLike, high: ArrayLike, *, budget: int = 1000) -> None:
        self.horizon = check_int("horizon", horizon, low=1)
        self.budget = check_int("budget", budget, low=2)
        lo = np.atleast_1d(np.asarray(low, dtype=np.float64))
        hi = np.atleast_1d(np.asarray(high, dtype=np.float64))
        if lo.shape != hi.shape or lo.ndim != 1:
            raise ShapeError(f"low {lo.shape} and high {hi.shape} must be equal-length vectors")
        if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi)) and np.all(lo < hi)):
            raise ConfigError(f"sampling MPC needs a finite input box with low < high, got {lo} .. {hi}")
        self.nu = lo.size
        self.low, self.high = torch.as_tensor(lo), torch.as_tensor(hi)
        self._evals = 0
        self._nonfinite = 0

    # ------------------------------------------------------------------ helpers
    def _eval(self, objective: Objective, U: torch.Tensor) -> torch.Tensor:
        J = objective(U)
        if J.shape != (U.shape[0],):
            raise ShapeError(f"the objective returned {tuple(J.shape)}, expected ({U.shape[0]},)")
        J = J.detach().to(torch.float64)
        bad = ~torch.isfinite(J)
        self._evals += U.shape[0]
        self._nonfinite += int(bad.sum())
        return torch.where(bad, torch.full_like(J, math.inf), J)

    def _uniform(self, n: int, g: torch.Generator) -> torch.Tensor:
        r = torch.rand(n, self.horizon, self.nu, generator=g, dtype=torch.float64)
        return self.low + r * (self.high - self.low)

    def clip(self, U: torch.Tensor) -> torch.Tensor:
        """``U`` clipped to the input bounds."""
        return torch.maximum(torch.minimum(U, self.high), self.low)

    def initial_plan(self, init: torch.Tensor | None) -> torch.Tensor:
        """The checked, clipped warm start, or the middle of the bounds for None."""
        if init is None:
            return ((self.low + self.high) / 2).expand(self.horizon, self.nu).clone()
        init = torch.as_tensor(init, dtype=torch.float64)
        if init.shape != (self.horizon, self.nu):
            raise ShapeError(f"init has shape {tuple(init.shape)}, expected ({self.horizon}, {self.nu})")
        if not bool(torch.isfinite(init).all()):
            raise NonFiniteError("init (the warm-start sequence) holds NaN/inf")
        return self.clip(init)

    def minimize(self, objective: Objective, init: torch.Tensor | None, generator: torch.Generator) -> OptimResult:
        """Spend exactly ``budget`` evaluations; return the best sequence seen."""
        self._evals = self._nonfinite = 0
        self._best_J, self._best_U = math.inf, None
        mean, extra = self._run(objective, self.initial_plan(init), generator)
        U, cost = self._applied(objective, mean)
        if self._evals != self.budget:  # an internal contract: every method spends exactly its budget
            raise AssertionError(f"{self.name} spent {self._evals} evaluations, budget {self.budget}")
        return OptimResult(U=U, cost=cost, n_evals=self._evals, n_nonfinite=self._nonfinite, mean=mean, extra=extra)

    def _applied(self, objective: Objective, mean: torch.Tensor) -> tuple[torch.Tensor, float]:
        """The sequence to apply and its cost: the best one evaluated (the mean if none was)."""
        return (self._best_U if self._best_U is not None else mean), self._best_J

    def _track(self, U: torch.Tensor, J: torch.Tensor) -> None:
        i = int(torch.argmin(J))
        if float(J[i]) < self._best_J or self._best_U is None:
            self._best_J, self._best_U = float(J[i]), U[i].clone()

    @abc.abstractmethod
    def _run(self, objective: Objective, init: torch.Tensor, g: torch.Generator) -> tuple[torch.Tensor, dict]:
        """Search; call ``_eval`` (exactly ``budget`` sequences in all) and ``_track``."""


class RandomShooting(SequenceOptimizer):
    """Best of ``budget`` uniform sequences (the warm start replaces the first)."""

    name = "random"

    def _run(self, objective, init, g):
        U = self._uniform(self.budget, g)
        U[0] = init
        J = self._eval(objective, U)
        self._track(U, J)
        return self._best_U.clone(), {}


def _split(budget: int, iterations: int) -> list[int]:
    """``budget`` evaluations over ``iterations`` rounds, as even as possible."""
    base, extra = divmod(budget, iterations)
    return [base + (1 if i < extra else 0) for i in range(iterations)]


class CEM(SequenceOptimizer):
    """Cross-entropy method: Gaussian, refit to the ``elite_frac`` best, ``iterations`` rounds.

    Args:
        iterations: Rounds per call.
        elite_frac: Fraction of each round kept.
        init_std: Initial standard deviation as a fraction of the box width.
        alpha: Smoothing of the refit (0: replace, towards 1: keep the old distribution).
    """

    name = "cem"

    def __init__(self, horizon, low, high, *, budget=1000, iterations: int = 5, elite_frac: float = 0.1,
                 init_std: float = 0.2, alpha: float = 0.0) -> None:
        super().__init__(horizon, low, high, budget=budget)
        self.iterations = check_int("iterations", iterations, low=1)
        if not 0 < elite_frac <= 1:
            raise ConfigError(f"elite_frac must be in (0, 1], got {elite_frac}")
        if self.budget // self.iterations < 2:
            raise ConfigError(f"budget {self.budget} is too small for {self.iterations} CEM iterations")
        self.elite_frac, self.init_std, self.alpha = float(elite_frac), check_positive("init_std", init_std), alpha

    def _run(self, objective, init, g):
        mean = init
        std = (self.init_std * (self.high - self.low)).expand(self.horizon, self.nu).clone()
        for n in _split(self.budget, self.iterations):
            eps = torch.randn(n, self.horizon, self.nu, generator=g, dtype=torch.float64)
            U = self.clip(mean + std * eps)
            U[0] = self.clip(mean)
            J = self._eval(objective, U)
            self._track(U, J)
            k = max(1, round(self.elite_frac * n))
            elite = U[torch.argsort(J)[:k]]
            mean = self.alpha * mean + (1 - self.alpha) * elite.mean(0)
            std = self.alpha * std + (1 - self.alpha) * elite.std(0, unbiased=False)
        return mean, {"final_std": float(std.mean())}


class MPPI(SequenceOptimizer):
    """MPPI: perturb the warm start, weight by exp(-(J - J_min) / (temperature · spread)), apply the mean.

    Each round draws Gaussian perturbations ε of the current mean (the mean itself is sample 0),
    optionally filtered in time (``beta`` < 1: ε_t ← β ε_t + (1 - β) ε_{t-1}, smoother sequences,
    as mbrl-lib's MPPI), scores them and moves the mean to their cost-weighted average. With
    ``select="mean"`` (MPPI as Williams et al. define it) the final mean is what is applied: it
    takes the last evaluation of the budget, so its cost is known and a non-finite one is
    reported. ``select="best"`` applies the best sample evaluated instead (a variant: with one
    round it is random shooting around the warm start, and the weighting only moves the warm start).

    The defaults (noise 0.3 of the box width, temperature 0.02) were chosen on tuning seeds 0-4 of
    the MC-PILCO cart-pole swing-up (5 s), its balance and its wide balance, horizon 15, 1000
    sequences, among noise 0.1-0.3 and temperature 0.01-0.1 (docs/mpc.md): the earlier 0.1 and
    0.05 had been chosen for the best-sample rule and, with the mean applied, failed to balance.

    Args:
        iterations: Rounds per call (1 is the classic controller).
        noise_std: Perturbation standard deviation as a fraction of the box width.
        temperature: λ relative to the batch's cost spread (robust to the cost's scale).
        beta: Time filter of the perturbations, in (0, 1] (1: white noise).
        select: ``"mean"`` (apply the weighted mean) or ``"best"`` (apply the best sample).
    """

    name = "mppi"
    SELECT = ("mean", "best")

    def __init__(self, horizon, low, high, *, budget=1000, iterations: int = 1, noise_std: float = 0.3,
                 temperature: float = 0.02, beta: float = 1.0, select: str = "mean") -> None:
        super().__init__(horizon, low, high, budget=budget)
        self.iterations = check_int("iterations", iterations, low=1)
        if select not in self.SELECT:
            raise ConfigError(f"MPPI select must be one of {list(self.SELECT)}, got {select!r}")
        self.select = select
        if (self.budget - (select == "mean")) // self.iterations < 2:
            raise ConfigError(f"budget {self.budget} is too small for {self.iterations} MPPI iterations")
        self.noise_std = check_positive("noise_std", noise_std)
        self.temperature = check_positive("temperature", temperature)
        if not (isinstance(beta, (int, float)) and 0 < beta <= 1):
            raise ConfigError(f"MPPI beta must be in (0, 1], got {beta!r}")
        self.beta = float(beta)
        # the filter as one matrix over time, ε_f = L ε with ε_f,0 = ε_0: L[t, k] = β (1 - β)^(t - k) for
        # 1 <= k <= t and L[t, 0] = (1 - β)^t
        t = torch.arange(self.horizon, dtype=torch.float64)
        L = self.beta * (1 - self.beta) ** (t[:, None] - t[None, :]).clamp_min(0) * (t[:, None] >= t[None, :])
        L[:, 0] = (1 - self.beta) ** t
        self._filter = None if self.beta == 1.0 else L

    def _run(self, objective, init, g):
        mean = init
        std = self.noise_std * (self.high - self.low)
        for n in _split(self.budget - (self.select == "mean"), self.iterations):
            eps = torch.randn(n, self.horizon, self.nu, generator=g, dtype=torch.float64)
            if self._filter is not None:
                eps = torch.einsum("tk,skn->stn", self._filter, eps)
            U = self.clip(mean + std * eps)
            U[0] = mean
            J = self._eval(objective, U)
            self._track(U, J)
            if bool(torch.isfinite(J).any()):  # else nothing finite: keep the mean
                mean = self.clip((self.weights(J) @ U.reshape(n, -1)).reshape(self.horizon, self.nu))
        return mean, {}

    def weights(self, J: torch.Tensor) -> torch.Tensor:
        """Normalised weights exp(-(J - J_min) / (temperature · spread)) of costs J (S,); non-finite ones get 0."""
        finite = torch.isfinite(J)
        Jf = torch.where(finite, J, J[finite].max())
        spread = (Jf.max() - Jf.min()).clamp_min(1e-12)
        w = torch.exp(-(Jf - Jf.min()) / (self.temperature * spread)) * finite
        return w / w.sum()

    def _applied(self, objective, mean):
        if self.select == "best":
            return super()._applied(objective, mean)
        J = self._eval(objective, mean.unsqueeze(0))
        return mean, float(J[0])


class ABC(SequenceOptimizer):
    """Artificial bee colony over the flattened sequence (dimension H · nu).

    Each cycle costs 2 · ``n_sources`` evaluations: the employed bees try one neighbour per source,
    the onlookers one per source chosen with probability ∝ its fitness, and sources not improved for
    ``limit`` trials are abandoned to scouts (random restarts, evaluated in the onlooker batch).
    The warm start is one of the initial sources.

    Args:
        n_sources: Food sources (SN).
        limit: Trials before a source is abandoned (default SN · dimension / 2, Karaboga's rule,
            capped at 20).
    """

    name = "abc"

    def __init__(self, horizon, low, high, *, budget=1000, n_sources: int = 100, limit: int | None = None) -> None:
        super().__init__(horizon, low, high, budget=budget)
        self.n_sources = check_int("n_sources", n_sources, low=2)
        if self.budget < self.n_sources:
            raise ConfigError(f"budget {self.budget} is smaller than n_sources {self.n_sources}")
        D = self.horizon * self.nu
        self.limit = check_int("limit", limit, low=1) if limit is not None else min(20, max(1, self.n_sources * D // 2))

    def _neighbours(self, X: torch.Tensor, idx: torch.Tensor, g: torch.Generator) -> torch.Tensor:
        """V = x_i + φ (x_i - x_k) in one random coordinate, k ≠ i (flattened (n, D))."""
        n, (SN, D) = idx.numel(), X.shape
        k = torch.randint(0, SN - 1, (n,), generator=g)
        k = k + (k >= idx)  # a partner other than i
        j = torch.randint(0, D, (n,), generator=g)
        phi = torch.rand(n, generator=g, dtype=torch.float64) * 2 - 1
        V = X[idx].clone()
        rows = torch.arange(n)
        V[rows, j] = V[rows, j] + phi * (V[rows, j] - X[k, j])
        return V

    def _run(self, objective, init, g):
        SN, H, nu = self.n_sources, self.horizon, self.nu
        shape = (H, nu)

        def ev(Xf: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
            U = self.clip(Xf.reshape(-1, *shape))
            J = self._eval(objective, U)
            self._track(U, J)
            return U.reshape(Xf.shape[0], -1), J

        X0 = self._uniform(SN, g)
        X0[0] = init
        X, J = ev(X0.reshape(SN, -1))
        trials = torch.zeros(SN, dtype=torch.long)
        left = self.budget - SN
        cycles = 0
        while left > 0:
            # employed bees: one neighbour per source (truncated when the budget ends)
            n_emp = min(SN, left)
            idx = torch.arange(n_emp)
            V, JV = ev(self._neighbours(X, idx, g))
            better = JV < J[idx]
            X[idx[better]], J[idx[better]] = V[better], JV[better]
            trials[idx] = torch.where(better, 0, trials[idx] + 1)
            left -= n_emp
            if left <= 0:
                break
            # scouts replace abandoned sources; onlookers fill the rest of the batch
            n_onl = min(SN, left)
            scouts = torch.nonzero(trials > self.limit).ravel()[:n_onl]
            n_look = n_onl - scouts.numel()
            finite = torch.isfinite(J)
            Jn = torch.where(finite, J, J[finite].max() if bool(finite.any()) else torch.zeros_like(J))
            fit = torch.where(Jn >= 0, 1 / (1 + Jn), 1 + Jn.abs()) * finite + 1e-12
            src = torch.multinomial(fit / fit.sum(), n_look, replacement=True, generator=g) if n_look else \
                torch.zeros(0, dtype=torch.long)
            cand = torch.cat([self._uniform(scouts.numel(), g).reshape(scouts.numel(), H * nu),
                              self._neighbours(X, src, g)])
            C, JC = ev(cand)
            if scouts.numel():
                X[scouts], J[scouts], trials[scouts] = C[: scouts.numel()], JC[: scouts.numel()], 0
            Cl, JCl = C[scouts.numel():], JC[scouts.numel():]
            if n_look:  # several onlookers on one source: the best of them competes with it
                best = torch.full((SN,), math.inf, dtype=torch.float64).scatter_reduce(0, src, JCl, "amin")
                hit = JCl == best[src]
                pick = torch.full((SN,), -1, dtype=torch.long).scatter(0, src[hit], torch.nonzero(hit).ravel())
                visited = torch.zeros(SN, dtype=torch.bool)
                visited[src] = True
                won = visited & (best < J)
                X[won], J[won] = Cl[pick[won]], best[won]
                trials = torch.where(won, 0, torch.where(visited, trials + 1, trials))
            left -= n_onl
            cycles += 1
        best = int(torch.argmin(J))
        return X[best].reshape(shape).clone(), {"cycles": cycles}


class Cannon(SequenceOptimizer):
    """The course report's bisection ("cannon") search, ``restarts`` cannons in parallel.

    Each cannon keeps a current sequence (the warm start for the first cannon, uniform for the
    others) and, per coordinate, a lower and an upper bound (initially the box). Step j (cycling
    over the coordinates) evaluates the current sequence with coordinate j at its lower bound and
    at its upper bound, and moves the coordinate half way towards the better one, that bound
    taking the old value: a bisection towards the better side. The warm start is evaluated
    first. A pass over all coordinates whose
    moves sum below ``tol`` (in box widths) ends a cannon, which starts again from a uniform
    sequence while budget is left; the last evaluations (fewer than two per cannon) go to
    current iterates.

    The report's code compares the whole lower and upper sequences at every step (they differ
    from the current one in every coordinate already visited); here the two candidates differ
    from the current sequence in coordinate j only, which is the bisection its text describes
    and finds the minimiser of a separable quadratic (the report's comparison does not).

    Args:
        restarts: Cannons per call.
        tol: Convergence threshold of one pass, in box widths.
    """

    name = "cannon"

    def __init__(self, horizon, low, high, *, budget=1000, restarts: int = 10, tol: float = 0.1) -> None:
        super().__init__(horizon, low, high, budget=budget)
        self.restarts = check_int("restarts", restarts, low=1)
        if self.budget < 2 * self.restarts + 1:
            raise ConfigError(f"budget {self.budget} is too small for {self.restarts} cannons (2 per step)")
        self.tol = check_positive("tol", tol)

    def _run(self, objective, init, g):
        R, H, nu = self.restarts, self.horizon, self.nu
        D = H * nu
        lo_box = self.low.expand(H, nu).reshape(-1).expand(R, D).clone()
        hi_box = self.high.expand(H, nu).reshape(-1).expand(R, D).clone()
        lo, hi = lo_box.clone(), hi_box.clone()
        width = (self.high - self.low).expand(H, nu).reshape(-1)
        cur = self._uniform(R, g).reshape(R, D)
        cur[0] = init.reshape(-1)
        self._track(init.unsqueeze(0), self._eval(objective, init.unsqueeze(0)))  # the warm start itself
        left, step, passes, restarts = self.budget - 1, 0, 0, 0
        moved = torch.zeros(R, dtype=torch.float64)
        while left >= 2 * R:
            j = step % D
            a, b = cur.clone(), cur.clone()
            a[:, j], b[:, j] = lo[:, j], hi[:, j]
            C = torch.cat([a, b]).reshape(2 * R, H, nu)
            J = self._eval(objective, C)
            self._track(C, J)
            left -= 2 * R
            up = J[:R] > J[R:]  # the upper side is better: move up
            c = cur[:, j].clone()
            moved += torch.where(up, (hi[:, j] - c).abs(), (c - lo[:, j]).abs()) / 2 / width[j]
            lo[:, j] = torch.where(up, c, lo[:, j])
            hi[:, j] = torch.where(up, hi[:, j], c)
            cur[:, j] = torch.where(up, (hi[:, j] + c) / 2, (lo[:, j] + c) / 2)
            step += 1
            if step % D == 0:  # a pass over every coordinate: converged cannons start again
                passes += 1
                done = moved < self.tol
                n_done = int(done.sum())
                if n_done:
                    lo[done], hi[done] = lo_box[:n_done], hi_box[:n_done]
                    cur[done] = self._uniform(n_done, g).reshape(n_done, D)
                    restarts += n_done
                moved.zero_()
        if left > 0:  # the leftover budget evaluates current iterates
            U = cur[torch.arange(left) % R].reshape(left, H, nu)
            J = self._eval(objective, U)
            self._track(U, J)
        return self._best_U.clone(), {"passes": passes, "restarts": restarts}


OPTIMIZERS: dict[str, type[SequenceOptimizer]] = {c.name: c for c in (RandomShooting, CEM, MPPI, ABC, Cannon)}


def make_optimizer(name: str, horizon: int, low: ArrayLike, high: ArrayLike, *, budget: int = 1000,
                   **options: Any) -> SequenceOptimizer:
    """Build the optimiser called ``name`` (one of `OPTIMIZERS`) with its options."""
    if name not in OPTIMIZERS:
        raise ConfigError(f"unknown sampling optimiser {name!r}; expected one of {sorted(OPTIMIZERS)}")
    try:
        return OPTIMIZERS[name](horizon, low, high, budget=budget, **options)
    except TypeError as e:
        raise ConfigError(f"optimiser {name!r}: {e}") from None
