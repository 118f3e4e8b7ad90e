"""Gauss-Newton real-time iteration on the stage-structured QP (HPIPM, qrqp or OSQP).

One control step linearises the OCP at the shifted plan ``w`` and solves one QP in the step
``Δw``, then applies ``w + Δw`` (Diehl, Bock, Schlöder et al., "Real-time optimization and
nonlinear model predictive control of processes governed by differential-algebraic equations",
J. Process Control 12(4), 2002):

    min  ½ Δwᵀ H Δw + ∇J(w)ᵀ Δw
    s.t. lbg - g(w) ≤ ∇g(w)ᵀ Δw ≤ ubg - g(w),   lbw - w ≤ Δw ≤ ubw - w,   Δx_0 = x̂ - x_0

H is a generalised Gauss-Newton Hessian: the Hessian of the objective alone (the dynamics'
curvature, which multiplies the multipliers, is left out), made positive definite stage by stage
by raising each block's diagonal to Gershgorin dominance with margin ``floor``. It needs no
multipliers, so the QP is strictly convex whatever the plan, unlike the exact Hessian of CasADi's
SQP, whose near-singular clipped QPs were where qrqp failed.

The QP keeps the OCP's stage-wise layout ``[x_0 u_0 s_0 | x_1 u_1 s_1 | ... | x_N]`` and its
constraints ``[gap_0, soft_0, gap_1, soft_1, ...]`` (x_0 = x̂ moves from the constraints into the
bounds), which is the form HPIPM's Riccati-based interior point method takes: the inputs of stage
k are its u_k and slacks s_k. HPIPM's last stage has no inputs, so the terminal slacks s_N join
stage N-1 and the terminal soft bounds are imposed on F(x_{N-1}, u_{N-1}), equal to x_N wherever
the dynamics hold (the same NLP solution). All QP data come from one CasADi function of
``(w, x̂)``, optionally compiled to C and cached like the NLP solvers.
"""

from __future__ import annotations

import threading
from typing import Any

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from ...core.errors import ConfigError
from .codegen import compiled_function
from .ocp import OCP

__all__ = ["QP_SOLVERS", "StageQP"]

#: QP solvers of the real-time iteration (all in the casadi wheel): "hpipm" through CasADi's interface,
#: "hpipm-direct" HPIPM's own OCP-QP interface with structures created once (`controlkit.controllers.mpc.hpipm`).
QP_SOLVERS = ("hpipm", "hpipm-direct", "qrqp", "osqp")
#: HPIPM's stand-in for an infinite bound of a boxed variable or a one-sided general constraint
_HPIPM_INF = 1e6


def _block_diag_sparsity(sizes: list[int]) -> ca.Sparsity:
    return ca.diagcat(*[ca.Sparsity.dense(m, m) for m in sizes])


def _gershgorin(H: ca.SX, sizes: list[int], floor: float) -> ca.SX:
    """H (block diagonal) with each row's diagonal raised until its Gershgorin disc lies in [floor, inf).

    Each diagonal entry becomes at least ``floor + sum_j!=i |H_ij|``: every block is then diagonally
    dominant, so positive definite with eigenvalues >= floor (acados' GERSHGORIN_LEVENBERG_MARQUARDT
    regularisation). Symbolic, so it is part of the generated QP data (no eigendecomposition per step).
    """
    out, o = [], 0
    for m in sizes:
        B = H[o:o + m, o:o + m]
        off = ca.sum2(ca.fabs(B)) - ca.fabs(ca.diag(B))
        lift = ca.fmax(0, floor + off - ca.diag(B))
        out.append(B + ca.diag(lift))
        o += m
    return ca.diagcat(*out)



def _qp_options(qp_solver: str, N: int, nx: int, nu: int, ns: int) -> dict[str, Any]:
    """The QP solver's options for the real-time iteration's QP (stage sizes for HPIPM)."""
    opts: dict[str, Any] = {"print_time": False, "error_on_fail": False}
    if qp_solver == "hpipm":
        # the interface boxes every variable, the free ones at ±inf (CasADi's default 1e8): from a cold
        # start HPIPM then reached the solution but not its stopping test in 100 iterations; a step
        # bounded by ±1e6 converges in 4-7. Mode "speed_abs" (absolute tolerances) stopped 1e-3 away
        # from the solution; "speed" agrees with qrqp to 1e-6 (tests/test_mpc_rti.py)
        opts.update({"N": N, "nx": [nx] * (N + 1), "nu": [nu + ns] * (N - 1) + [nu + 2 * ns, 0],
                     "ng": [2 * ns] * (N - 1) + [4 * ns, 0], "inf": 1e6,
                     "hpipm": {"mode": "speed", "iter_max": 50}})
    elif qp_solver == "qrqp":
        opts.update({"print_iter": False, "print_header": False, "print_info": False})
    else:
        opts.update({"osqp": {"verbose": False, "eps_abs": 1e-6, "eps_rel": 1e-6, "polish": True}})
    return opts


class StageQP:
    """The real-time iteration's QP of ``ocp``: built once, linearised and solved each step.

    Args:
        ocp: The problem (`OCP`).
        qp_solver: One of `QP_SOLVERS`.
        floor: The Gauss-Newton Hessian's smallest eigenvalue (Gershgorin margin of each row).
        compile: Evaluate the QP data as compiled C (cached on disk by a hash of the function).
        qp_options: Extra options of ``casadi.conic``.
    """

    def __init__(self, ocp: OCP, *, qp_solver: str = "hpipm", floor: float = 1e-2, compile: bool = False,
                 qp_options: dict[str, Any] | None = None) -> None:
        if qp_solver not in QP_SOLVERS:
            raise ConfigError(f"qp_solver must be one of {list(QP_SOLVERS)}, got {qp_solver!r}")
        if not (isinstance(floor, (int, float)) and np.isfinite(floor) and floor > 0):
            raise ConfigError(f"the Hessian floor must be a number > 0, got {floor!r}")
        self.ocp, self.floor = ocp, float(floor)
        N, nx, nu, ns = ocp.N, ocp.nx, ocp.nu, ocp.ns
        # QP order: the OCP's stage blocks [x_k u_k s_k], except that the terminal slacks s_N join the
        # inputs of stage N-1 (HPIPM's last stage has no inputs) and the terminal soft bounds are
        # written on F(x_{N-1}, u_{N-1}), which the dynamics make equal to x_N
        self.perm = np.concatenate([ocp.ix[:-1], ocp.iu, ocp.is_[:-1]], axis=1).ravel()
        if ns:
            self.perm = np.concatenate([self.perm, ocp.is_[-1]])
        self.perm = np.concatenate([self.perm, ocp.ix[-1]]).astype(int)
        sizes = [nx + nu + ns] * (N - 1) + [nx + nu + 2 * ns, nx]
        hsp = _block_diag_sparsity(sizes)
        wq, x_hat = ca.SX.sym("w", ocp.nw), ca.SX.sym("x_hat", nx)
        w = ca.SX.zeros(ocp.nw)
        w[self.perm.tolist()] = wq  # the OCP's vector in terms of the QP's
        J, g_all, x_last, lin = self._objective_and_constraints(w, x_hat)
        g = g_all[nx:]  # x_0 = x̂ becomes a bound
        lbg, ubg = ocp.lbg[nx:].copy(), ocp.ubg[nx:].copy()
        if ns:  # the terminal soft bounds on the prediction of x_N
            xn = x_last[ocp.soft.tolist()]
            sn = w[ocp.is_[N].tolist()]
            g = ca.vertcat(g[:-2 * ns], xn + sn, xn - sn)
        # the objective's Hessian alone (no multipliers), its blocks made diagonally dominant
        H = ca.project(_gershgorin(ca.project(ca.hessian(J, wq)[0], hsp), sizes, self.floor), hsp)
        A = ca.jacobian(g, wq)
        grad = ca.gradient(J, wq)
        # the QP in the step dw: bounds moved by the linearisation point; dx_0 = x̂ - x_0
        lbx = ca.DM(ocp.lbw[self.perm]) - wq
        ubx = ca.DM(ocp.ubw[self.perm]) - wq
        ix0 = list(range(nx))  # x_0 leads both orders
        lbx[ix0] = x_hat - wq[ix0]
        ubx[ix0] = x_hat - wq[ix0]
        names_in = ["w", "x_hat", *("fv", "jx", "ju", "wbar")[:len(lin)]]
        data = ca.Function("rti_qp_data", [wq, x_hat, *lin], [H, grad, A, ca.DM(lbg) - g, ca.DM(ubg) - g, lbx, ubx],
                           names_in, ["h", "g", "a", "lba", "uba", "lbx", "ubx"])
        if data.sparsity_out("h") != hsp:
            raise AssertionError("the QP Hessian lost its block structure")  # the QP solvers index it blockwise
        self.library: str | None = None
        self.qp_solver = qp_solver
        self._data = data  # the QP data as CasADi matrices (`_qp_data`), whichever solver takes them
        if qp_solver == "hpipm-direct":
            other = sorted(set(qp_options or {}) - {"hpipm"})
            if other:
                raise ConfigError(f"qp_solver 'hpipm-direct' takes only HPIPM's own options (under 'hpipm'), "
                                  f"got {other}")
            parts = {"h": H, "g": grad, "a": A, "lba": ca.DM(lbg) - g, "uba": ca.DM(ubg) - g, "lbx": lbx, "ubx": ubx}
            blocks = _HpipmBlocks(ocp, self.perm, sizes, parts, [wq, x_hat, *lin], names_in, compile,
                                  (qp_options or {}).get("hpipm", {}))
            self._direct, self.library = blocks, blocks.library
            return
        self._direct = None
        if compile:
            self._data, self.library = compiled_function(data)
        opts = {**_qp_options(qp_solver, N, nx, nu, ns), **(qp_options or {})}
        self._qp = ca.conic("rti_qp", qp_solver, {"h": hsp, "a": A.sparsity()}, opts)

    def _objective_and_constraints(self, w: ca.SX, x_hat: ca.SX) -> tuple[ca.SX, ca.SX, ca.SX, list[ca.SX]]:
        """J, g, the prediction F(x_{N-1}, u_{N-1}) and the data function's extra inputs.

        The OCP in SX, its stage functions expanded, so that the QP data are one flat expression. A
        learned model with a NumPy linearisation (`LearnedModel`) is not expanded: its values and
        Jacobians at the plan's stages are inputs (``fv``, ``jx``, ``ju``, at the plan ``wbar``), and
        the dynamics are their first-order form, exact in value and slope at ``w = wbar``.
        """
        ocp = self.ocp
        N, nx, nu = ocp.N, ocp.nx, ocp.nu
        if ocp.linearize is None:
            J, g = ca.Function("nlp", [ocp.w, ocp.p], [ocp.J, ocp.g]).expand()(w, x_hat)
            return J, g, ocp.F(w[ocp.ix[N - 1].tolist()], w[ocp.iu[N - 1].tolist()]), []
        fv, jx, ju = ca.SX.sym("fv", nx, N), ca.SX.sym("jx", nx, nx * N), ca.SX.sym("ju", nx, nu * N)
        wbar_q = ca.SX.sym("wbar", ocp.nw)
        wbar = ca.SX.zeros(ocp.nw)
        wbar[self.perm.tolist()] = wbar_q
        cols = []
        for k in range(N):
            ix, iu = ocp.ix[k].tolist(), ocp.iu[k].tolist()
            cols.append(fv[:, k] + ca.mtimes(jx[:, k * nx:(k + 1) * nx], w[ix] - wbar[ix])
                        + ca.mtimes(ju[:, k * nu:(k + 1) * nu], w[iu] - wbar[iu]))
        J = ca.Function("objective", [ocp.w, ocp.p], [ocp.J]).expand()(w, x_hat)
        g = ocp.g_of.expand()(w, x_hat, ca.horzcat(*cols))
        return J, g, cols[-1], [fv, jx, ju, wbar_q]

    def _inputs(self, w: NDArray[np.float64], x_hat: NDArray[np.float64]) -> list[NDArray[np.float64]]:
        """The QP data function's inputs: (w in QP order, x̂) and, for a learned model, its linearisation."""
        wq = w[self.perm]
        lin = self.ocp.linearize
        if lin is None:
            return [wq, x_hat]
        ocp = self.ocp
        N, nx, nu = ocp.N, ocp.nx, ocp.nu
        fv, fx, fu = lin(w[ocp.ix[:-1]], w[ocp.iu])
        return [wq, x_hat, fv.T, fx.transpose(1, 0, 2).reshape(nx, N * nx), fu.transpose(1, 0, 2).reshape(nx, N * nu),
                wq]

    def _qp_data(self, w: NDArray[np.float64], x_hat: NDArray[np.float64]) -> list[ca.DM]:
        return self._data(*self._inputs(w, x_hat))

    def step(self, w: NDArray[np.float64], x_hat: NDArray[np.float64]) -> tuple[NDArray[np.float64], dict[str, Any]]:
        """One real-time iteration from ``w`` (with x_0 as it is): ``(w + dw, stats)``."""
        if self._direct is not None:
            dw, stats = self._direct.solve(self._inputs(w, x_hat))
            if dw is None:
                return np.full_like(w, np.nan), stats
            w_next = w.copy()
            w_next[self.perm] += dw
            stats["success"] = stats["success"] and bool(np.all(np.isfinite(w_next)))
            return w_next, stats
        # two calls: inside one composed function the QP solver's statistics would not be readable
        d = self._qp_data(w, x_hat)
        try:
            sol = self._qp(h=d[0], g=d[1], a=d[2], lba=d[3], uba=d[4], lbx=d[5], ubx=d[6])
        except RuntimeError as exc:  # non-finite data (a diverged plan): the solver refuses them
            return np.full_like(w, np.nan), {"success": False, "iter_count": 0,
                                             "return_status": f"exception: {str(exc).splitlines()[-1][:80]}"}
        w_next = w.copy()
        w_next[self.perm] += np.asarray(sol["x"]).ravel()
        st = self._qp.stats()
        ok = bool(st.get("success", False)) and bool(np.all(np.isfinite(w_next)))
        return w_next, {"success": ok, "return_status": str(st.get("return_status", "")),
                        "iter_count": int(st.get("iter_count", 1))}


class _HpipmBlocks:
    """The real-time iteration's QP as HPIPM's stage blocks, in one array a `HpipmOcpQp` reads in place.

    One CasADi function writes every block. HPIPM's stage k has the states x_k and, as its inputs,
    the QP's [u_k, s_k] (stage N-1 also s_N): the QP's own stage layout. The dynamics rows give A_k,
    B_k and b_k (their block on x_{k+1} is -I by construction, checked here); the soft-bound rows of
    stage k (and the terminal ones at N-1) are its general constraints; a variable is boxed where
    the OCP bounds it (x_0 always: x_0 = x̂).
    """

    def __init__(self, ocp: OCP, perm: NDArray[np.int_], sizes: list[int], qp: dict[str, ca.SX],
                 inputs: list[ca.SX], names_in: list[str], compile: bool, options: dict[str, Any]) -> None:
        from .hpipm import HpipmOcpQp

        N, nx = ocp.N, ocp.nx
        self.cols = np.concatenate([[0], np.cumsum(sizes)]).astype(int)
        self.nus = [m - nx for m in sizes[:-1]] + [0]
        boxed = np.isfinite(ocp.lbw[perm]) | np.isfinite(ocp.ubw[perm])
        boxed[:nx] = True  # x_0 = x̂
        self._out: list[ca.SX] = []
        self._n = 0
        self.layout: list[tuple[str, int, int, int]] = []  # (field, stage, offset, size)
        self.idx: dict[str, list[NDArray[np.int32] | None]] = {"idxbx": [], "idxbu": []}
        ng = [self._stage(ocp, k, qp, boxed) for k in range(N + 1)]
        fn = ca.Function("rti_hpipm_data", inputs, [ca.vertcat(*self._out)], names_in, ["blocks"])
        self.library: str | None = None
        if compile:
            fn, self.library = compiled_function(fn)
        self.data = np.zeros(fn.nnz_out(0))
        self._inputs = [np.zeros(fn.nnz_in(i)) for i in range(fn.n_in())]  # dense: column-major values
        self._buf, self._eval = fn.buffer()
        self._lock = threading.Lock()
        for i, a in enumerate(self._inputs):
            self._buf.set_arg(i, memoryview(a))
        self._buf.set_res(0, memoryview(self.data))
        stages: dict[str, list] = {f: [None] * (N if f in ("A", "B", "b") else N + 1) for f in
                                   ("A", "B", "b", "Q", "S", "R", "q", "r", "lbx", "ubx", "lbu", "ubu",
                                    "C", "D", "lg", "ug")}
        for field, k, off, size in self.layout:
            stages[field][k] = self.data[off:off + size]
        nb = {p: [0 if a is None else a.size for a in self.idx[f"idxb{p}"]] for p in ("x", "u")}
        self.qp = HpipmOcpQp([nx] * (N + 1), self.nus, nb["x"], nb["u"], ng, options)
        self.qp.bind_data({**stages, **self.idx})
        self.dw = np.zeros(self.cols[-1])
        c, n = self.cols, self.nus
        self.qp.bind_solution([self.dw[c[k] + nx:c[k] + nx + n[k]] for k in range(N + 1)],
                              [self.dw[c[k]:c[k] + nx] for k in range(N + 1)])

    def _put(self, field: str, k: int, e: ca.SX) -> None:
        v = ca.vec(ca.densify(e))
        self.layout.append((field, k, self._n, v.numel()))
        self._out.append(v)
        self._n += v.numel()

    def _stage(self, ocp: OCP, k: int, qp: dict[str, ca.SX], boxed: NDArray[np.bool_]) -> int:
        """Stage k's blocks appended to the output; returns its number of general constraints."""
        N, nx, ns = ocp.N, ocp.nx, ocp.ns
        H, A, lba = qp["h"], qp["a"], qp["lba"]
        c0 = self.cols[k]
        ix, iu = list(range(c0, c0 + nx)), list(range(c0 + nx, c0 + nx + self.nus[k]))
        if k < N:
            gap = list(range(k * (nx + 2 * ns), k * (nx + 2 * ns) + nx))
            nxt = list(range(self.cols[k + 1], self.cols[k + 1] + nx))
            if not np.array_equal(np.asarray(ca.evalf(ca.densify(A[gap, nxt]))), -np.eye(nx)):
                raise AssertionError("a dynamics row of the QP is not x_{k+1} = F(x_k, u_k)")
            self._put("A", k, A[gap, ix])
            self._put("B", k, A[gap, iu])
            self._put("b", k, -lba[gap])
        for field, e in (("Q", H[ix, ix]), ("S", H[iu, ix]), ("R", H[iu, iu]), ("q", qp["g"][ix]),
                         ("r", qp["g"][iu])):
            self._put(field, k, e)
        for part, iv in (("x", ix), ("u", iu)):
            b = [i for i in iv if boxed[i]]
            self.idx[f"idxb{part}"].append(np.array([i - iv[0] for i in b], dtype=np.int32) if b else None)
            if b:
                self._put(f"lb{part}", k, _clip(qp["lbx"][b]))
                self._put(f"ub{part}", k, _clip(qp["ubx"][b]))
        rows = []
        if k < N and ns:
            r = k * (nx + 2 * ns) + nx
            rows = list(range(r, r + 2 * ns))
            if k == N - 1:
                rows += list(range(N * (nx + 2 * ns), N * (nx + 2 * ns) + 2 * ns))
        if rows:
            self._put("C", k, A[rows, ix])
            self._put("D", k, A[rows, iu])
            self._put("lg", k, _clip(lba[rows]))
            self._put("ug", k, _clip(qp["uba"][rows]))
        return len(rows)

    def solve(self, inputs: list[NDArray[np.float64]]) -> tuple[NDArray[np.float64] | None, dict[str, Any]]:
        """The step dw (QP order; None for non-finite QP data) and the solver's statistics.

        The buffers are this object's: one solve at a time (a lock, for controllers that share a built
        solver across threads).
        """
        with self._lock:
            for dst, src in zip(self._inputs, inputs):
                dst[:] = np.ravel(src, order="F")
            self._eval()
            if not np.all(np.isfinite(self.data)):  # a diverged plan: HPIPM is not handed NaNs
                return None, {"success": False, "iter_count": 0, "return_status": "non-finite QP data"}
            status, iters = self.qp.solve()
            return self.dw.copy(), {"success": status == 0, "return_status": str(status), "iter_count": iters}


def _clip(e: ca.SX) -> ca.SX:
    """A bound with infinities replaced by HPIPM's stand-in."""
    return ca.fmin(ca.fmax(e, -_HPIPM_INF), _HPIPM_INF)
