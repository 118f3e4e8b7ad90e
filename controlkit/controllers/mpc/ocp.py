"""The optimal control problem of the NMPC, built once with CasADi: direct multiple shooting.

Decision variables are laid out stage by stage, w = [x_0, u_0, s_0, x_1, u_1, s_1, ..., x_N, s_N]
(s_k: slacks of the soft state bounds, present only where the task has a finite state box), so
that structure-exploiting solvers see the banded structure. The current state x̂ is a parameter.

    min  Σ_k l(x_k, u_k) + w_T · l(x_N, 0) + Σ_k (ρ₁ 1ᵀ s_k + ρ₂ s_kᵀ s_k)
    s.t. x_0 = x̂,  x_{k+1} = F(x_k, u_k),  u_low ≤ u_k ≤ u_high,
         x_low - s_k ≤ x_k ≤ x_high + s_k,  s_k ≥ 0

l is the task's stage cost in its CasADi form, F the plant's discretisation (RK4 with sub-steps by
default, any scheme the plant offers).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from ...core.errors import ConfigError, check_int, check_nonnegative, check_positive
from ...core.plant import DiscretizationSpec, SymbolicPlant
from ...core.task import Task

__all__ = ["OCP", "LearnedModel", "OCPConfig"]

#: ``(X (P, nx), U (P, nu)) -> (F (P, nx), ∂F/∂x (P, nx, nx), ∂F/∂u (P, nx, nu))``
Linearize = Callable[[NDArray[np.float64], NDArray[np.float64]],
                     tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]]


@dataclass(frozen=True)
class LearnedModel:
    """A learned one-step model for the OCP, in two forms of the same map.

    Attributes:
        function: ``F(x, u) -> x_next`` as a CasADi function (what IPOPT and the SQP differentiate).
        linearize: The same map and its Jacobians at many points at once, in NumPy: the real-time
            iteration takes the dynamics' values and Jacobians at the plan's stages from it instead of
            expanding ``function`` (for a GP, `controlkit.models.GPLinearization`).
    """

    function: ca.Function
    linearize: Linearize

    def __post_init__(self) -> None:
        if not isinstance(self.function, ca.Function):
            raise ConfigError(f"LearnedModel.function must be a casadi.Function, got {type(self.function).__name__}")
        if not callable(self.linearize):
            raise ConfigError(f"LearnedModel.linearize must be callable, got {type(self.linearize).__name__}")



@dataclass(frozen=True, kw_only=True)
class OCPConfig:
    """Settings of the NMPC problem.

    Attributes:
        horizon: Steps N of the prediction horizon.
        scheme: Integration scheme of the prediction model.
        substeps: Integration sub-steps per control step.
        terminal_weight: w_T: the stage cost at x_N (input 0) times this.
        slack_l1: ρ₁, the exact-penalty weight on the state-bound slacks.
        slack_l2: ρ₂, the quadratic weight on the slacks.
    """

    horizon: int = 50
    scheme: str = "rk4"
    substeps: int = 1
    terminal_weight: float = 1.0
    slack_l1: float = 100.0
    slack_l2: float = 100.0

    def __post_init__(self) -> None:
        check_int("horizon", self.horizon, low=1)
        check_int("substeps", self.substeps, low=1)
        check_nonnegative("terminal_weight", self.terminal_weight)
        check_positive("slack_l1", self.slack_l1)
        check_positive("slack_l2", self.slack_l2)


class OCP:
    """The NMPC problem of ``task`` on ``plant`` (CasADi functions, built once).

    ``model``: a discrete map ``F(x, u) -> x_next`` to predict with instead of the plant's own
    (the posterior mean of a learned GP, `controlkit.models.gp_mean_function`), or a `LearnedModel`
    that also gives the map's values and Jacobians in NumPy (``linearize``).

    Attributes:
        N, nx, nu, ns: Horizon, state, input and slack (per stage) sizes.
        nw: Number of decision variables.
        w: The symbolic decision vector; ``p``: the parameter (current state).
        J, g: Objective and constraints (equalities: the dynamics and x_0 = x̂).
        g_of: ``g`` as a function of ``(w, p, Fn)``, Fn (nx, N) the predicted next states of stages
            0..N-1 (``g = g_of(w, p, [F(x_k, u_k)]_k)``).
        linearize: The learned model's NumPy linearisation (`LearnedModel`), or None.
        lbw, ubw: Variable bounds (inputs, slacks ≥ 0).
        ix, iu, is_: Index arrays (N+1, nx), (N, nu), (N+1, ns) of x_k, u_k, s_k in w.
    """

    def __init__(self, plant: SymbolicPlant, task: Task, config: OCPConfig | None = None, *,
                 model: ca.Function | LearnedModel | None = None) -> None:
        cfg = config or OCPConfig()
        if task.cost is None:
            raise ConfigError(f"task {task.name!r} has no cost; the NMPC minimises task.cost")
        if getattr(task.cost, "time_varying", False):
            raise ConfigError(f"task {task.name!r} has a time-varying cost; this NMPC takes regulation tasks")
        self.config, self.plant, self.task = cfg, plant, task
        self.N, self.nx, self.nu = cfg.horizon, plant.nx, plant.nu
        self.spec = DiscretizationSpec(dt=task.dt, scheme=cfg.scheme, substeps=cfg.substeps)
        self.linearize: Linearize | None = None
        if isinstance(model, LearnedModel):
            model, self.linearize = model.function, model.linearize
        if model is not None:  # a learned one-step model (e.g. a GP's mean): the plant gives sizes and bounds
            if model.n_in() != 2 or model.n_out() != 1 or (model.size1_in(0), model.size1_in(1),
                                                             model.size1_out(0)) != (plant.nx, plant.nu, plant.nx):
                raise ConfigError(f"model {model.name()} must map (x ({plant.nx}), u ({plant.nu})) to x_next "
                                  f"({plant.nx})")
            self.F = model
        else:
            self.F = plant.discretize(self.spec)
        c = task.constraints
        lo = c.u_low if c.u_low is not None else plant.inputs.low
        hi = c.u_high if c.u_high is not None else plant.inputs.high
        self.u_low, self.u_high = np.asarray(lo, float), np.asarray(hi, float)
        if c.x_low is not None:
            self.soft = np.flatnonzero(np.isfinite(c.x_low) | np.isfinite(c.x_high))
            self.x_low, self.x_high = c.x_low[self.soft], c.x_high[self.soft]
        else:
            self.soft = np.zeros(0, dtype=int)
            self.x_low = self.x_high = np.zeros(0)
        self.ns = self.soft.size
        self._build()

    def _build(self) -> None:
        N, nx, nu, ns = self.N, self.nx, self.nu, self.ns
        xs, us = ca.SX.sym("x", nx), ca.SX.sym("u", nu)
        cost = self.task.cost
        self.stage = ca.Function("stage", [xs, us], [cost.casadi(xs, us)])
        self.terminal = ca.Function("terminal", [xs], [self.config.terminal_weight * cost.casadi(xs, ca.DM.zeros(nu))])
        w, lbw, ubw, ix, iu, is_ = [], [], [], [], [], []
        n = 0

        def add(sym, lb, ub, store):
            nonlocal n
            w.append(sym)
            lbw.append(lb)
            ubw.append(ub)
            store.append(np.arange(n, n + sym.numel()))
            n += sym.numel()

        X = [ca.MX.sym(f"x{k}", nx) for k in range(N + 1)]
        U = [ca.MX.sym(f"u{k}", nu) for k in range(N)]
        S = [ca.MX.sym(f"s{k}", ns) for k in range(N + 1)]
        for k in range(N + 1):
            add(X[k], np.full(nx, -np.inf), np.full(nx, np.inf), ix)
            if k < N:
                add(U[k], self.u_low, self.u_high, iu)
            if ns:
                add(S[k], np.zeros(ns), np.full(ns, np.inf), is_)
        self.w = ca.vertcat(*w)
        self.nw = n
        self.lbw, self.ubw = np.concatenate(lbw), np.concatenate(ubw)
        self.ix, self.iu = np.array(ix), np.array(iu)
        self.is_ = np.array(is_) if ns else np.zeros((N + 1, 0), dtype=int)
        self.p = ca.MX.sym("x_hat", nx)
        # the objective and constraints, stage-wise (mapped functions keep the graph small)
        Xm = ca.horzcat(*X[:-1])
        Um = ca.horzcat(*U)
        J = ca.sum2(self.stage.map(N)(Xm, Um)) + self.terminal(X[N])
        g, lbg, ubg = [X[0] - self.p], [np.zeros(nx)], [np.zeros(nx)]
        Xn = ca.MX.sym("Fn", nx, N)
        for k in range(N):
            g.append(Xn[:, k] - X[k + 1])
            lbg.append(np.zeros(nx))
            ubg.append(np.zeros(nx))
            if ns:
                xk = X[k][self.soft.tolist()]
                g.append(ca.vertcat(xk + S[k], xk - S[k]))
                lbg.append(np.concatenate([self.x_low, np.full(ns, -np.inf)]))
                ubg.append(np.concatenate([np.full(ns, np.inf), self.x_high]))
        if ns:
            xN = X[N][self.soft.tolist()]
            g.append(ca.vertcat(xN + S[N], xN - S[N]))
            lbg.append(np.concatenate([self.x_low, np.full(ns, -np.inf)]))
            ubg.append(np.concatenate([np.full(ns, np.inf), self.x_high]))
            Sall = ca.vertcat(*S)
            J = J + self.config.slack_l1 * ca.sum1(Sall) + self.config.slack_l2 * ca.sumsqr(Sall)
        self.g_of = ca.Function("g_of", [self.w, self.p, Xn], [ca.vertcat(*g)], ["w", "p", "Fn"], ["g"])
        self.J, self.g = J, self.g_of(self.w, self.p, self.F.map(N)(Xm, Um))
        self.lbg, self.ubg = np.concatenate(lbg), np.concatenate(ubg)
        self.ng = self.g.numel()

    # ------------------------------------------------------------------ warm starts
    def initial_guess(self, x0: NDArray[np.float64]) -> NDArray[np.float64]:
        """W with every state x0 and zero inputs and slacks."""
        w = np.zeros(self.nw)
        w[self.ix] = x0
        return w

    def shift(self, w: NDArray[np.float64]) -> NDArray[np.float64]:
        """The plan moved one stage ahead; the last input repeated, the last state propagated."""
        out = w.copy()  # the last input stays as it is: repeated
        out[self.ix[:-1].ravel()] = w[self.ix[1:].ravel()]
        out[self.iu[:-1].ravel()] = w[self.iu[1:].ravel()]
        out[self.ix[-1]] = np.asarray(self.F(w[self.ix[-1]], w[self.iu[-1]])).ravel()
        if self.ns:
            out[self.is_[:-1].ravel()] = w[self.is_[1:].ravel()]
        return out
