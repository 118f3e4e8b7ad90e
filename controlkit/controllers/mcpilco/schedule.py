"""The plateau schedule of MC-PILCO's policy optimisation, as a small object.

Monitoring signal (after Amadio et al. 2022): with Ĵ_j the mean particle cost at step j and σ_j the
Monte Carlo standard error of that mean (particle std / √M), s_j = α_s s_{j-1} + (1 - α_s)
(Ĵ_j - Ĵ_{j-1}) / σ_j: the smoothed change of the cost in units of its own sampling noise. After
``min_steps``, n_s consecutive steps with |s_j| < σ_s are a plateau: the learning rate is
multiplied by ``lr_factor`` and the dropout probability reduced by ``p_dropout_reduction``; the
optimisation stops when the learning rate falls below ``lr_min`` or at ``max_steps``.

Optional convergence stop (``stall``, a `StallStop` with window W = ``stall.steps``, not the
paper's): after ``min_steps``, stop when the lowest cost seen improved by less than
``stall.tol``·|best| over the last W steps and the median of those W costs is within
``stall.spread``·|best| of the best (and, with ``stall.min_success``, the ``quality`` passed with
the step, the fraction of particles that meet the success rule in the model, is at least that).
``quality`` may be a zero-argument callable: it is then called only when the other stall
conditions hold, and at most every ``stall.gate_every`` steps (an evaluation that costs a rollout
is not paid at every step).
"""

from __future__ import annotations

import math
import statistics
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

from .config import PolicyOptConfig, StallStop

__all__ = ["PlateauSchedule"]


@dataclass
class PlateauSchedule:
    """Feed it the cost after every step; read ``lr``, ``p_dropout`` and ``stop``."""

    config: PolicyOptConfig
    lr: float = field(init=False)
    p_dropout: float = field(init=False)
    signal: float = field(init=False, default=0.0)
    stop: bool = field(init=False, default=False)
    events: list[dict[str, float]] = field(init=False, default_factory=list)
    _prev: float | None = field(init=False, default=None)
    _count: int = field(init=False, default=0)
    _step: int = field(init=False, default=0)
    _best: float = field(init=False, default=math.inf)
    _window: deque = field(init=False, default_factory=deque)  # (cost, best after it) of the last W + 1 steps
    _last_gate: int | None = field(init=False, default=None)  # step of the last lazy quality evaluation
    gate_evaluations: int = field(init=False, default=0)

    def __post_init__(self) -> None:
        self.lr = self.config.lr
        self.p_dropout = self.config.p_dropout

    def update(self, cost: float, cost_sem: float, quality: float | Callable[[], float] | None = None) -> None:
        """Register the step just taken: mean cost, its standard error, success fraction.

        ``quality`` (for ``stall.min_success``) is the fraction of the particles that meet the
        success rule in the model, or a callable that returns it (called lazily, see the module).
        """
        c = self.config
        if self._prev is not None and math.isfinite(cost):
            delta = (cost - self._prev) / max(cost_sem, 1e-12)
            self.signal = c.alpha_s * self.signal + (1 - c.alpha_s) * delta
        if math.isfinite(cost):
            self._prev = cost
        self._step += 1
        if c.stall is not None:
            self._stall_check(c.stall, cost, quality)
        if self._step > c.min_steps and not self.stop:
            self._count = self._count + 1 if abs(self.signal) < c.sigma_s else 0
            if self._count >= c.n_s:
                self._count = 0
                self._plateau()
        if self._step >= c.max_steps:
            self.stop = True

    def _stall_check(self, c: StallStop, cost: float, quality: float | Callable[[], float] | None) -> None:
        if math.isfinite(cost):
            self._best = min(self._best, cost)
        self._window.append((cost, self._best))
        if len(self._window) > c.steps + 1:
            self._window.popleft()
        if self._step <= self.config.min_steps or len(self._window) <= c.steps or not math.isfinite(self._best):
            return
        best, scale = self._best, abs(self._best)
        gain = self._window[0][1] - best  # improvement of the best over the last W steps
        recent = [v for v, _ in list(self._window)[1:] if math.isfinite(v)]
        converged = bool(recent) and statistics.median(recent) <= best + c.spread * scale
        if not (gain < c.tol * scale and converged):
            return
        if c.min_success is not None and callable(quality):
            if self._last_gate is not None and self._step - self._last_gate < c.gate_every:
                return
            self._last_gate = self._step
            self.gate_evaluations += 1
            quality = quality()
        gate = c.min_success is None or (quality is not None and quality >= c.min_success)
        if gate:
            self.stop = True
            self.events.append({"step": self._step, "lr": self.lr, "p_dropout": self.p_dropout, "stall": True})

    def _plateau(self) -> None:
        c = self.config
        self.lr *= c.lr_factor
        self.p_dropout = max(0.0, self.p_dropout - c.p_dropout_reduction)
        self.events.append({"step": self._step, "lr": self.lr, "p_dropout": self.p_dropout})
        if self.lr < c.lr_min:
            self.stop = True

    @property
    def steps(self) -> int:
        """Steps registered so far."""
        return self._step

