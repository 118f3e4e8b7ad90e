"""Nonlinear MPC on a CasADi plant: the OCP built once, solved every step from a shifted warm start.

Solvers (all from the casadi wheel, called as built functions, never through ``Opti.solve``):

* ``"ipopt"``: interior point, the robust reference (primal and dual warm start);
* ``"sqp"``: CasADi's SQP (``sqpmethod``) on the ``qrqp`` active-set QP solver, exact Hessian
  convexified by eigenvalue clipping, line search, up to ``max_iter`` iterations;
* ``"rti"``: the real-time iteration: the same SQP stopped after one QP per control step;
* ``"gn-rti"``: the real-time iteration on a generalised Gauss-Newton Hessian (the objective's own,
  made positive definite stage by stage) with the stage-structured QP solved by HPIPM (or qrqp,
  OSQP): `controlkit.controllers.mpc.rti`. No multipliers, a strictly convex QP at every step.

Every call records ``step_info`` (``status``, ``iterations``, ``solve_s``, ``failed``), which
`controlkit.rollout` stores per step. A failed solve never raises inside a closed loop (unless
``raise_on_fail``): the next input of the previous plan is applied and the step is marked failed;
IPOPT's finite but unconverged iterate is kept as the next warm start.
"""

from __future__ import annotations

import dataclasses
import hashlib
import math
import time
from collections import OrderedDict
from dataclasses import dataclass, field
from typing import Any

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from ...core.errors import ConfigError, SolverError, as_vector, check_int
from ...core.plant import SymbolicPlant
from ...core.task import Task
from ..kind import ControllerKind, config_defaults
from .codegen import compiled_nlpsol
from .ocp import OCP, LearnedModel, OCPConfig
from .rti import QP_SOLVERS, StageQP

__all__ = ["KIND", "NMPC", "SOLVERS", "NMPCConfig"]

SOLVERS = ("ipopt", "sqp", "rti", "gn-rti")


@dataclass(frozen=True, kw_only=True)
class NMPCConfig:
    """NMPC settings.

    Attributes:
        ocp: The problem (horizon, prediction model, terminal weight, slack penalties).
        solver: One of `SOLVERS`.
        max_iter: Iteration cap per control step (``rti``: 1).
        tol: Convergence tolerance (IPOPT; the SQP's primal and dual infeasibility).
        raise_on_fail: Raise `SolverError` on a failed solve instead of falling back.
        solver_options: Extra options handed to ``casadi.nlpsol``, merged into controlkit's (a nested
            table such as ``{"ipopt": {"hessian_approximation": "limited-memory"}}`` changes those
            keys and keeps the others).
        convexify_margin: SQP / RTI: the Hessian's eigenvalues are clipped to at least this (default
            CasADi's 1e-7). Near 0 the QP is almost semi-definite, and qrqp then returned non-finite
            steps at 18-29 % of the real-time iterations of the cart-pole swing-up (10/20 seeds);
            1e-3 gave 19/20 there with few failed steps, but 0/10 on the Qube swing-up, whose cost
            is flatter: a setting, not a default (BENCHMARKS.md).
        compile: Evaluate the NLP's functions (``gn-rti``: the QP data) as compiled C
            (`controlkit.controllers.mpc.codegen`): the same iterates, about half the time per step;
            the first build of a problem compiles (seconds), later builds load the cached library.
            Needs a C compiler.
        qp_solver: ``gn-rti``: the QP solver, one of ``QP_SOLVERS`` (HPIPM exploits the stages; "hpipm-direct",
            the default, calls HPIPM's own OCP-QP interface, "hpipm" goes through CasADi's).
        rti_iterations: ``gn-rti``: Gauss-Newton iterations (one structured QP each, relinearised)
            per control step; 1 is the real-time iteration, more converge further (a multiple of its time).
        rti_first_iterations: ``gn-rti``: iterations of the first call after ``reset``, which starts
            from a constant guess (None: ``rti_iterations``).
        hessian_floor: ``gn-rti``: the Gauss-Newton Hessian's smallest eigenvalue (a Gershgorin
            margin on every row). 1e-2 swung the cart-pole up every time; 1e-3 and below let the
            plan diverge there, 1e-1 damped the steps so much that the pole was not caught
            (BENCHMARKS.md).
        on_failure: What the next step starts from after a failed solve, whose input is the previous
            plan's next one either way: ``"shift"`` (the previous plan moved one stage on) or
            ``"resimulate"`` (that plan's inputs, its states simulated by the prediction model from
            the measured state, so the next linearisation satisfies the dynamics). On a learned
            Qube model the shifted plan's states had drifted from the plant, its QPs grew
            ill-conditioned (HPIPM at its iteration cap, OSQP "primal infeasible") and failures
            followed one another: 18-69 failed steps of 150 per episode, 1-4 with ``"resimulate"``.
    """

    ocp: OCPConfig = field(default_factory=OCPConfig)
    solver: str = "gn-rti"
    max_iter: int = 100
    tol: float = 1e-4
    raise_on_fail: bool = False
    solver_options: dict[str, Any] = field(default_factory=dict)
    convexify_margin: float = 1e-7
    compile: bool = False
    qp_solver: str = "hpipm-direct"
    hessian_floor: float = 1e-2
    rti_iterations: int = 1
    rti_first_iterations: int | None = None
    on_failure: str = "shift"

    def __post_init__(self) -> None:
        if self.solver not in SOLVERS:
            raise ConfigError(f"solver must be one of {list(SOLVERS)}, got {self.solver!r}")
        if self.on_failure not in ("shift", "resimulate"):
            raise ConfigError(f"on_failure must be 'shift' or 'resimulate', got {self.on_failure!r}")
        check_int("max_iter", self.max_iter, low=1)
        check_int("rti_iterations", self.rti_iterations, low=1)
        if self.rti_first_iterations is not None:
            check_int("rti_first_iterations", self.rti_first_iterations, low=1)
        if not (isinstance(self.convexify_margin, (int, float)) and self.convexify_margin >= 0):
            raise ConfigError(f"convexify_margin must be a number >= 0, got {self.convexify_margin!r}")
        if not isinstance(self.compile, bool):
            raise ConfigError(f"compile must be true or false, got {self.compile!r}")
        if self.qp_solver not in QP_SOLVERS:
            raise ConfigError(f"qp_solver must be one of {list(QP_SOLVERS)}, got {self.qp_solver!r}")
        if not (isinstance(self.hessian_floor, (int, float)) and math.isfinite(self.hessian_floor)
                and self.hessian_floor > 0):
            raise ConfigError(f"hessian_floor must be a finite number > 0, got {self.hessian_floor!r}")


def _merge(base: dict[str, Any], extra: dict[str, Any]) -> dict[str, Any]:
    """``base`` updated by ``extra``, nested option tables (``{"ipopt": {...}}``) merged key by key."""
    out = dict(base)
    for k, v in extra.items():
        out[k] = _merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def _solver_options(cfg: NMPCConfig) -> tuple[str, dict[str, Any]]:
    quiet = {"print_time": False, "error_on_fail": False, "expand": True, "show_eval_warnings": False}
    if cfg.solver == "ipopt":
        # a small initial barrier with the shifted primal-dual warm start: 4 iterations per step on the
        # cart-pole swing-up instead of 16 with mu_init 1e-3 and tol 1e-6, and 4/4 seeds swung up
        return "ipopt", {**quiet, "ipopt": {"print_level": 0, "max_iter": cfg.max_iter, "tol": cfg.tol,
                                            "acceptable_tol": 10 * cfg.tol, "warm_start_init_point": "yes",
                                            "sb": "yes", "mu_init": 1e-5, "warm_start_bound_push": 1e-6,
                                            "warm_start_mult_bound_push": 1e-6}}
    return "sqpmethod", {**quiet, "qpsol": "qrqp", "print_header": False, "print_iteration": False,
                         "print_status": False, "convexify_strategy": "eigen-clip",
                         "convexify_margin": cfg.convexify_margin,
                         "max_iter": 1 if cfg.solver == "rti" else cfg.max_iter,
                         "tol_pr": cfg.tol, "tol_du": cfg.tol,
                         "qpsol_options": {"print_iter": False, "print_header": False, "print_info": False,
                                           "error_on_fail": False}}


class NMPC:
    """Receding-horizon control of ``task`` on ``plant``: solve the OCP from x̂, apply u_0.

    Args:
        plant: The prediction model (a CasADi plant; nominal parameters).
        task: The task (cost, input bounds, state box as soft constraints, dt).
        config: `NMPCConfig`.
        model: Predict with this discrete map instead of the plant's (GP-MPC: a GP's mean), a CasADi
            function or a `LearnedModel` (``gn-rti`` then linearises it in NumPy).
    """

    def __init__(self, plant: SymbolicPlant, task: Task, config: NMPCConfig | None = None, *,
                 model: ca.Function | LearnedModel | None = None) -> None:
        self.config = cfg = config or NMPCConfig()
        self.ocp = ocp = OCP(plant, task, cfg.ocp, model=model)
        #: the compiled library's path (``config.compile``), or None
        self.library: str | None = None
        #: ``gn-rti``: the structured QP of the real-time iteration
        self.rti: StageQP | None = None
        self.solver: ca.Function | None = None
        self.step_info: dict[str, Any] = {}
        self.reset()
        # the solver of an identical problem built before in this process is reused: its
        # derivatives and the solver's set-up are ~90 % of a build (0.35 of 0.39 s on the Ball
        # Balancer, N = 50), and a comparison builds the same problem for every seed
        key = None if model is not None else _problem_key(ocp, cfg)
        if key in _BUILT:
            _BUILT.move_to_end(key)
            self.rti, self.solver, self.library = _BUILT[key]
            return
        if cfg.solver == "gn-rti":
            self.rti = StageQP(ocp, qp_solver=cfg.qp_solver, floor=cfg.hessian_floor, compile=cfg.compile,
                               qp_options=cfg.solver_options)
            self.library = self.rti.library
        else:
            plugin, opts = _solver_options(cfg)
            opts = _merge(opts, cfg.solver_options)
            nlp = {"x": ocp.w, "p": ocp.p, "f": ocp.J, "g": ocp.g}
            if cfg.compile:
                self.solver, self.library = compiled_nlpsol("nmpc", plugin, nlp, opts)
            else:
                self.solver = ca.nlpsol("nmpc", plugin, nlp, opts)
        if key is not None:
            _BUILT[key] = (self.rti, self.solver, self.library)
            while len(_BUILT) > _BUILT_MAX:
                _BUILT.popitem(last=False)

    def reset(self, *, seed: int | None = None) -> None:
        """Forget the warm start (the next call starts from a constant guess)."""
        self._w: NDArray[np.float64] | None = None
        self._lam_x: NDArray[np.float64] | None = None
        self._lam_g: NDArray[np.float64] | None = None
        self._k_plan = 0

    @property
    def plan(self) -> tuple[NDArray[np.float64], NDArray[np.float64]] | None:
        """The last plan (X (N+1, nx), U (N, nu)), or None before the first call."""
        if self._w is None:
            return None
        return self._w[self.ocp.ix], self._w[self.ocp.iu]

    def __call__(self, t: float, x_hat: NDArray[np.float64]) -> NDArray[np.float64]:
        """u_0 of the OCP solved from x_hat (nx,)."""
        ocp = self.ocp
        x_hat = as_vector("x_hat", x_hat, ocp.nx, what=f"the states {list(ocp.plant.state_names)}")
        if self._w is None:
            w0, lam_x, lam_g = ocp.initial_guess(x_hat), np.zeros(ocp.nw), np.zeros(ocp.ng)
        else:
            w0, lam_x, lam_g = ocp.shift(self._w), self._lam_x, self._lam_g
            w0[ocp.ix[0]] = x_hat
        t0 = time.perf_counter()
        if self.rti is not None:
            return self._gn_rti(t, t0, w0, x_hat)
        assert self.solver is not None
        try:
            sol = self.solver(x0=w0, p=x_hat, lbx=ocp.lbw, ubx=ocp.ubw, lbg=ocp.lbg, ubg=ocp.ubg,
                              lam_x0=lam_x, lam_g0=lam_g)
            w = np.asarray(sol["x"]).ravel()
        except RuntimeError as exc:  # an exception inside the solver (a QP solver's assertion): a failed step
            sol, w = None, np.full(ocp.nw, np.nan)
            st: dict[str, Any] = {"success": False, "return_status": f"exception: {str(exc).splitlines()[-1][:80]}",
                                  "iter_count": 0}
        solve_s = time.perf_counter() - t0
        if sol is not None:
            try:
                st = self.solver.stats()
            except RuntimeError:  # the solver stopped before it recorded anything
                st = {"success": False, "return_status": "no_stats", "iter_count": 0}
        ok = bool(st.get("success", False)) or (self.config.solver == "rti" and np.all(np.isfinite(w)))
        ok = ok and bool(np.all(np.isfinite(w)))
        self.step_info = {"status": str(st.get("return_status", "")), "iterations": int(st.get("iter_count", -1)),
                          "solve_s": solve_s, "failed": not ok}
        if ok:
            self._w = w
            self._lam_x = np.asarray(sol["lam_x"]).ravel()
            self._lam_g = np.asarray(sol["lam_g"]).ravel()
            return w[ocp.iu[0]].copy()
        if self.config.raise_on_fail:
            raise SolverError(f"NMPC ({self.config.solver}) failed at t={t:g} s: {self.step_info['status']}")
        u = self._shift_plan(x_hat)
        if self.config.solver == "ipopt" and sol is not None and np.all(np.isfinite(w)):
            # an unconverged but finite interior-point iterate (an iteration cap from a cold start) is
            # where the next solve resumes: a cold IPOPT start on a swing-up needs ~170 iterations,
            # spread over steps (an unconverged SQP iterate is no such start: 171 failed steps
            # instead of 69 on the cart-pole swing-up)
            self._w = w
            self._lam_x = np.asarray(sol["lam_x"]).ravel()
            self._lam_g = np.asarray(sol["lam_g"]).ravel()
        return u

    def _shift_plan(self, x_hat: NDArray[np.float64]) -> NDArray[np.float64]:
        """After a failed solve: the next input of the previous plan, moved one stage on (or the box centre).

        With ``on_failure="resimulate"`` the moved plan's states are then the prediction model's
        from ``x_hat`` under its inputs (kept as moved where that simulation is not finite).
        """
        ocp = self.ocp
        if self._w is None:
            return np.clip(np.zeros(ocp.nu), ocp.u_low, ocp.u_high)
        self._w = ocp.shift(self._w)
        if self.config.on_failure == "resimulate":
            w = self._w.copy()
            x = np.asarray(x_hat, dtype=np.float64)
            w[ocp.ix[0]] = x
            for k in range(ocp.N):
                x = np.asarray(ocp.F(x, w[ocp.iu[k]]), dtype=np.float64).ravel()
                w[ocp.ix[k + 1]] = x
            if np.all(np.isfinite(w)):
                self._w = w
        return self._w[ocp.iu[0]].copy()

    def _gn_rti(self, t: float, t0: float, w0: NDArray[np.float64], x_hat: NDArray[np.float64]) -> NDArray[np.float64]:
        assert self.rti is not None
        cfg = self.config
        first = self._w is None
        n = cfg.rti_first_iterations if first and cfg.rti_first_iterations is not None else cfg.rti_iterations
        w, iters = w0, 0
        for _ in range(n):  # Gauss-Newton iterations, each QP relinearised at the last iterate
            w, st = self.rti.step(w, x_hat)
            iters += st["iter_count"]
            if not st["success"]:
                break
        self.step_info = {"status": st["return_status"], "iterations": iters,
                          "solve_s": time.perf_counter() - t0, "failed": not st["success"]}
        if st["success"]:
            self._w = w  # (no multipliers: the Gauss-Newton QP needs none)
            return w[self.ocp.iu[0]].copy()
        if self.config.raise_on_fail:
            raise SolverError(f"NMPC (gn-rti) failed at t={t:g} s: {self.step_info['status']}")
        return self._shift_plan(x_hat)


#: Solvers built in this process, by problem (`_problem_key`), the most recently used last.
_BUILT: OrderedDict[str, tuple[StageQP | None, ca.Function | None, str | None]] = OrderedDict()
_BUILT_MAX = 16


def _problem_key(ocp: OCP, cfg: NMPCConfig) -> str:
    """A digest of everything a built solver depends on (3 ms on the Ball Balancer, N = 50).

    The OCP's objective and constraints as serialised CasADi functions (the plant's dynamics and
    parameters, the weights, the soft bounds), the variable and constraint bounds, and every solver
    setting.
    """
    fn = ca.Function("problem", [ocp.w, ocp.p], [ocp.J, ocp.g])
    h = hashlib.sha256(fn.serialize().encode())
    for a in (ocp.lbw, ocp.ubw, ocp.lbg, ocp.ubg):
        h.update(np.ascontiguousarray(a, dtype=np.float64).tobytes())
    h.update(repr(cfg).encode())
    return h.hexdigest()


# ---------------------------------------------------------------------------------------- the nmpc kind
def _nmpc_check(plant, sim, task, s) -> str | None:
    if not isinstance(plant, SymbolicPlant):
        return f"nmpc needs a CasADi plant as its prediction model; {type(plant).__name__} is not one"
    if task.cost is None:
        return "nmpc minimises the task's cost; the task has none"
    if getattr(task.cost, "time_varying", False):
        return "nmpc here takes regulation tasks (a time-invariant cost)"
    return None


_OCP_FIELDS = tuple(f.name for f in dataclasses.fields(OCPConfig))


def _nmpc(plant, sim, task, rng, **s):
    ocp = OCPConfig(**{k: s.pop(k) for k in _OCP_FIELDS})
    return NMPC(plant, task, NMPCConfig(ocp=ocp, **s))


#: The ``nmpc`` kind: its settings are `NMPCConfig`'s and `OCPConfig`'s fields, with their defaults;
#: ``on_failure`` came later (at its default, "shift", the behaviour from before it: stored cells stay valid).
KIND = ControllerKind("nmpc", _nmpc, config_defaults(NMPCConfig, flatten=("ocp",)),
                      _nmpc_check,
                      description="nonlinear MPC on the nominal plant (multiple shooting; gn-rti, ipopt, sqp or rti)",
                      later=("on_failure",))
