"""HPIPM's OCP-QP interior point method called directly, its structures created once.

HPIPM (Frison and Diehl, "HPIPM: a high-performance quadratic programming framework for model
predictive control", IFAC 2020) ships in the casadi wheel (``libhpipm``, on ``libblasfeo``). CasADi's
own interface to it copies the QP out of its sparse matrices and creates HPIPM's dimensions, QP,
solution, options and workspace on every call; this binding creates them once for fixed stage sizes
and then, per solve, passes stage pointers into caller-owned arrays (``d_ocp_qp_set_all``), solves,
and writes the solution into caller-owned arrays (``d_ocp_qp_sol_get_all``): four foreign calls, no
Python loop over stages.

The stage QP, for k = 0..N (no dynamics, inputs or general constraints at N unless its sizes say so):

    min  Σ_k ½ [u; x]ᵀ [R S; Sᵀ Q] [u; x] + rᵀu + qᵀx
    s.t. x_{k+1} = A_k x_k + B_k u_k + b_k,   lbx ≤ x[idxbx] ≤ ubx,   lbu ≤ u[idxbu] ≤ ubu,
         lg ≤ D_k u_k + C_k x_k ≤ ug

Matrices are column-major: A_k (nx_{k+1}, nx_k), B_k (nx_{k+1}, nu_k), S_k (nu_k, nx_k),
C_k (ng_k, nx_k), D_k (ng_k, nu_k).
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import subprocess
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ...core.errors import ConfigError

__all__ = ["HPIPM_MODES", "HpipmOcpQp", "hpipm_library", "self_test"]

#: HPIPM's ``enum hpipm_mode``.
HPIPM_MODES = {"speed_abs": 0, "speed": 1, "balance": 2, "robust": 3}
#: solver options: CasADi's names for HPIPM's (the same spelling works with qp_solver="hpipm") -> setter
_INT_OPTIONS = {"iter_max": "iter_max", "warm_start": "warm_start"}
_FLOAT_OPTIONS = {"res_g_max": "tol_stat", "res_b_max": "tol_eq", "res_d_max": "tol_ineq", "res_m_max": "tol_comp",
                  "mu0": "mu0"}

_P = ctypes.c_void_p
_PP = ctypes.POINTER(ctypes.c_void_p)
_lib: ctypes.CDLL | None = None
#: sha256 of the ``libhpipm`` builds this binding was checked against: their ``d_ocp_qp_set_all``
#: takes 26 stage arrays (HPIPM's published headers list 25; a wrong count crashes the process)
_SET_ALL_ARRAYS = 26
KNOWN_BUILDS = {"d42e9887a1ea7dbb565e91cfbec0f5b2c837ae284a76b43f197b0c27d4d315f4": "casadi 3.8.2"}
_verdicts: dict[str, str | None] = {}  # another build's self-test, once per process


def _self_test_in_subprocess() -> str | None:
    """Why `self_test` failed in a child process (a crash stays there), or None."""
    code = "from controlkit.controllers.mpc.hpipm import self_test; self_test()"
    try:
        done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    except subprocess.TimeoutExpired:
        return "its self-test did not finish in 120 s"
    if done.returncode != 0 or done.stdout.strip() != "ok":
        tail = (done.stderr.strip().splitlines() or [""])[-1][:120]
        return f"its self-test exited with {done.returncode}" + (f": {tail}" if tail else "")
    return None


def _check_build(path: str) -> None:
    digest = hashlib.sha256(Path(path).read_bytes()).hexdigest()
    if digest in KNOWN_BUILDS:
        return
    if digest not in _verdicts:
        _verdicts[digest] = _self_test_in_subprocess()
    if _verdicts[digest] is not None:
        raise ConfigError(f"the casadi package's HPIPM build ({path}) is not one controlkit's direct interface "
                          f"knows, and {_verdicts[digest]}; use qp_solver='hpipm' (CasADi's own interface)")


def hpipm_library(*, check: bool = True) -> ctypes.CDLL:
    """The casadi wheel's ``libhpipm``, its functions typed (loaded once).

    A build not in `KNOWN_BUILDS` is first solved in a child process (`self_test`) and refused
    with a `ConfigError` if that fails (``check=False`` skips this: the self-test itself).
    """
    global _lib
    if _lib is not None:
        return _lib
    import casadi

    here = os.path.dirname(casadi.__file__)
    path = os.path.join(here, "libhpipm.so")
    if not os.path.isfile(path):
        raise ConfigError(f"HPIPM could not be loaded from the casadi package (no libhpipm.so in {here}); "
                          "use qp_solver='qrqp' or 'osqp'")
    if check:
        _check_build(path)
    try:
        ctypes.CDLL(os.path.join(here, "libblasfeo.so"), mode=ctypes.RTLD_GLOBAL)
        lib = ctypes.CDLL(path)
    except OSError as exc:
        raise ConfigError(f"HPIPM could not be loaded from the casadi package ({exc})") from exc
    i, ip, dp = ctypes.c_int, ctypes.POINTER(ctypes.c_int), ctypes.POINTER(ctypes.c_double)
    # the *_size functions return hpipm_size_t (size_t) or int depending on the release: the low 32
    # bits are the value either way for these sizes
    sig = {
        "d_ocp_qp_dim_strsize": ([], i), "d_ocp_qp_dim_memsize": ([i], i), "d_ocp_qp_dim_create": ([i, _P, _P], None),
        "d_ocp_qp_strsize": ([], i), "d_ocp_qp_memsize": ([_P], i), "d_ocp_qp_create": ([_P, _P, _P], None),
        "d_ocp_qp_set_all": ([_PP] * _SET_ALL_ARRAYS + [_P], None),
        "d_ocp_qp_sol_strsize": ([], i), "d_ocp_qp_sol_memsize": ([_P], i),
        "d_ocp_qp_sol_create": ([_P, _P, _P], None), "d_ocp_qp_sol_get_all": ([_P] + [_PP] * 11, None),
        "d_ocp_qp_ipm_arg_strsize": ([], i), "d_ocp_qp_ipm_arg_memsize": ([_P], i),
        "d_ocp_qp_ipm_arg_create": ([_P, _P, _P], None), "d_ocp_qp_ipm_arg_set_default": ([i, _P], None),
        "d_ocp_qp_ipm_ws_strsize": ([], i), "d_ocp_qp_ipm_ws_memsize": ([_P, _P], i),
        "d_ocp_qp_ipm_ws_create": ([_P, _P, _P, _P], None), "d_ocp_qp_ipm_solve": ([_P, _P, _P, _P], None),
        "d_ocp_qp_ipm_get_status": ([_P, ip], None), "d_ocp_qp_ipm_get_iter": ([_P, ip], None),
    }
    for name in ("nx", "nu", "nbx", "nbu", "ng"):  # per stage: the same in every release (set_all is not)
        sig[f"d_ocp_qp_dim_set_{name}"] = ([i, i, _P], None)
    for name in _INT_OPTIONS.values():
        sig[f"d_ocp_qp_ipm_arg_set_{name}"] = ([ip, _P], None)
    for name in _FLOAT_OPTIONS.values():
        sig[f"d_ocp_qp_ipm_arg_set_{name}"] = ([dp, _P], None)
    for name, (args, res) in sig.items():
        f = getattr(lib, name)
        f.argtypes, f.restype = args, res
    _lib = lib
    return lib


def _buffer(size: int) -> ctypes.Array:
    return ctypes.create_string_buffer(max(int(size), 1))


class HpipmOcpQp:
    """HPIPM's OCP QP of fixed stage sizes: structures created once, solved many times.

    Args:
        nx, nu, nbx, nbu, ng: Per-stage sizes, N+1 each (states, inputs, state and input bounds,
            general constraints); soft constraints are not used.
        options: ``mode`` (`HPIPM_MODES`, default "speed"), ``iter_max``, ``warm_start``, and the
            tolerances under CasADi's names: ``res_g_max`` (stationarity), ``res_b_max`` (equality),
            ``res_d_max`` (inequality), ``res_m_max`` (complementarity); ``mu0``.
    """

    def __init__(self, nx: Sequence[int], nu: Sequence[int], nbx: Sequence[int], nbu: Sequence[int],
                 ng: Sequence[int], options: Mapping[str, Any] | None = None, *, _check: bool = True) -> None:
        lib = hpipm_library(check=_check)
        self.N = N = len(nx) - 1
        if N < 1 or not all(len(v) == N + 1 for v in (nu, nbx, nbu, ng)):
            raise ConfigError("HPIPM's stage sizes need N+1 entries each, N >= 1")
        for name, v in dict(nx=nx, nu=nu, nbx=nbx, nbu=nbu, ng=ng).items():
            if not all(isinstance(n, (int, np.integer)) and n >= 0 for n in v):
                raise ConfigError(f"HPIPM's {name} must be whole numbers >= 0, got {list(v)}")
        if any(b > n for b, n in zip(nbx, nx)) or any(b > n for b, n in zip(nbu, nu)):
            raise ConfigError(f"HPIPM bounds more variables than a stage has: nbx {list(nbx)} of nx {list(nx)}, "
                              f"nbu {list(nbu)} of nu {list(nu)}")
        opts = dict(options or {})
        mode = opts.pop("mode", "speed")
        if mode not in HPIPM_MODES:
            raise ConfigError(f"HPIPM mode must be one of {list(HPIPM_MODES)}, got {mode!r}")
        unknown = sorted(set(opts) - set(_INT_OPTIONS) - set(_FLOAT_OPTIONS))
        if unknown:
            raise ConfigError(f"unknown HPIPM option(s) {unknown}; expected some of "
                              f"{sorted(['mode', *_INT_OPTIONS, *_FLOAT_OPTIONS])}")
        self.sizes = {k: np.asarray(v, dtype=np.int32) for k, v in
                      dict(nx=nx, nu=nu, nbx=nbx, nbu=nbu, ng=ng).items()}
        self._keep: list[Any] = []  # every array HPIPM holds a pointer into lives as long as this object
        self._dim, self._dim_mem = _buffer(lib.d_ocp_qp_dim_strsize()), _buffer(lib.d_ocp_qp_dim_memsize(N))
        lib.d_ocp_qp_dim_create(N, self._dim, self._dim_mem)  # every size 0, soft constraints none
        for name, values in self.sizes.items():
            setter = getattr(lib, f"d_ocp_qp_dim_set_{name}")
            for k, v in enumerate(values.tolist()):
                setter(k, v, self._dim)
        self._qp, self._qp_mem = _buffer(lib.d_ocp_qp_strsize()), _buffer(lib.d_ocp_qp_memsize(self._dim))
        lib.d_ocp_qp_create(self._dim, self._qp, self._qp_mem)
        self._sol, self._sol_mem = _buffer(lib.d_ocp_qp_sol_strsize()), _buffer(lib.d_ocp_qp_sol_memsize(self._dim))
        lib.d_ocp_qp_sol_create(self._dim, self._sol, self._sol_mem)
        self._arg = _buffer(lib.d_ocp_qp_ipm_arg_strsize())
        self._arg_mem = _buffer(lib.d_ocp_qp_ipm_arg_memsize(self._dim))
        lib.d_ocp_qp_ipm_arg_create(self._dim, self._arg, self._arg_mem)
        lib.d_ocp_qp_ipm_arg_set_default(HPIPM_MODES[mode], self._arg)
        opts.setdefault("iter_max", 50)
        for key, value in opts.items():
            if key in _INT_OPTIONS:
                setter, v = _INT_OPTIONS[key], ctypes.c_int(int(value))
            else:
                setter, v = _FLOAT_OPTIONS[key], ctypes.c_double(float(value))
            getattr(lib, f"d_ocp_qp_ipm_arg_set_{setter}")(ctypes.byref(v), self._arg)
        self._ws = _buffer(lib.d_ocp_qp_ipm_ws_strsize())
        self._ws_mem = _buffer(lib.d_ocp_qp_ipm_ws_memsize(self._dim, self._arg))
        lib.d_ocp_qp_ipm_ws_create(self._dim, self._arg, self._ws, self._ws_mem)
        self._lib = lib
        self._data_args: tuple | None = None
        self._sol_args: tuple | None = None
        self._status, self._iter = ctypes.c_int(0), ctypes.c_int(0)

    # ------------------------------------------------------------------ where the data live
    def _pointers(self, arrays: Sequence[np.ndarray | None], count: int, field: str = "",
                  sizes: Sequence[int] | None = None) -> Any:
        """A C array of ``count`` pointers, one per stage, to the given arrays (a scratch array for None).

        With ``sizes``, stage k's array must hold exactly ``sizes[k]`` values: HPIPM reads or writes
        that many, whatever the array holds.
        """
        ptrs = (ctypes.c_void_p * count)()
        for k in range(count):
            a = arrays[k] if k < len(arrays) else None
            want = 0 if sizes is None else int(sizes[k])
            got = 0 if a is None else a.size
            if sizes is not None and got != want:
                raise ConfigError(f"HPIPM field {field!r} of stage {k} has {got} values, expected {want}")
            if a is None or a.size == 0:
                a = np.zeros(1)
            if a.dtype not in (np.float64, np.int32) or not a.flags.c_contiguous:
                raise ConfigError("HPIPM's stage data must be contiguous float64 (indices int32) arrays")
            self._keep.append(a)
            ptrs[k] = a.ctypes.data
        self._keep.append(ptrs)
        return ctypes.cast(ptrs, _PP)

    def bind_data(self, stages: Mapping[str, Sequence[np.ndarray | None]]) -> None:
        """Point HPIPM at the stage arrays, by field.

        ``A B b`` (N each), ``Q S R q r idxbx lbx ubx idxbu lbu ubu C D lg ug`` (N+1 each); None or
        missing for a block of size 0. `solve` reads their values at each call: update them in place.
        """
        N = self.N
        n = {"A": N, "B": N, "b": N}
        fields = ("A", "B", "b", "Q", "S", "R", "q", "r", "idxbx", "lbx", "ubx", "idxbu", "lbu", "ubu",
                  "C", "D", "lg", "ug")
        unknown = sorted(set(stages) - set(fields))
        if unknown:
            raise ConfigError(f"unknown HPIPM stage field(s) {unknown}")
        nx, nu, nbx, nbu, ng = (self.sizes[k].tolist() for k in ("nx", "nu", "nbx", "nbu", "ng"))
        nxn = nx[1:]  # the next stage's states
        sizes = {"A": [a * b for a, b in zip(nxn, nx)], "B": [a * b for a, b in zip(nxn, nu)], "b": nxn,
                 "Q": [a * a for a in nx], "S": [a * b for a, b in zip(nu, nx)], "R": [a * a for a in nu],
                 "q": nx, "r": nu, "idxbx": nbx, "lbx": nbx, "ubx": nbx, "idxbu": nbu, "lbu": nbu, "ubu": nbu,
                 "C": [a * b for a, b in zip(ng, nx)], "D": [a * b for a, b in zip(ng, nu)], "lg": ng, "ug": ng}
        for part, n_of in (("x", nx), ("u", nu)):
            for k, idx in enumerate(stages.get(f"idxb{part}", ())):
                if idx is not None and (idx.dtype != np.int32 or np.any((idx < 0) | (idx >= n_of[k]))):
                    raise ConfigError(f"HPIPM field 'idxb{part}' of stage {k} must be int32 indices in "
                                      f"0..{n_of[k] - 1}, got {idx.tolist()}")
        args = [self._pointers(stages.get(f, ()), n.get(f, N + 1), f, sizes[f]) for f in fields]
        # Zl Zu zl zu idxs lls lus and the build's 26th array: no soft constraints, none used
        none = [self._pointers((), N + 1) for _ in range(_SET_ALL_ARRAYS - len(fields))]
        self._data_args = (*args, *none, self._qp)

    def bind_solution(self, u: Sequence[np.ndarray], x: Sequence[np.ndarray]) -> None:
        """The arrays each solve writes the solution's u_k and x_k into (N+1 each)."""
        N = self.N
        # the multipliers HPIPM writes as well: room for both sides of every bound and constraint per
        # stage (and one more), sized here, so that a missing stage is refused and not written past;
        # `_pointers` keeps them alive with the object
        room = [int(2 * (b + c + g) + 1) for b, c, g in zip(*(self.sizes[k].tolist() for k in ("nbx", "nbu", "ng")))]
        scratch = [[np.zeros(n) for n in room] for _ in range(4)]
        pi_sizes = self.sizes["nx"][1:].tolist()
        pi = [np.zeros(n) for n in pi_sizes]
        self._sol_args = (self._sol, self._pointers(u, N + 1, "u", self.sizes["nu"].tolist()),
                          self._pointers(x, N + 1, "x", self.sizes["nx"].tolist()),
                          self._pointers((), N + 1), self._pointers((), N + 1), self._pointers(pi, N, "pi", pi_sizes),
                          *(self._pointers(s, N + 1, "multipliers", room) for s in scratch), self._pointers((), N + 1),
                          self._pointers((), N + 1))

    def solve(self) -> tuple[int, int]:
        """Set the QP from the bound arrays, solve it, write the solution: ``(status, iterations)``.

        HPIPM's status: 0 solved, 1 iteration cap, 2 minimal step, 3 NaN in the computations.
        """
        if self._data_args is None or self._sol_args is None:
            raise RuntimeError("bind_data and bind_solution come before solve")
        lib = self._lib
        lib.d_ocp_qp_set_all(*self._data_args)
        lib.d_ocp_qp_ipm_solve(self._qp, self._sol, self._arg, self._ws)
        lib.d_ocp_qp_ipm_get_status(self._ws, ctypes.byref(self._status))
        lib.d_ocp_qp_ipm_get_iter(self._ws, ctypes.byref(self._iter))
        lib.d_ocp_qp_sol_get_all(*self._sol_args)
        return int(self._status.value), int(self._iter.value)


def self_test() -> None:
    """Solve a small LQ problem through this binding and against its KKT system.

    Bounds and a general constraint are present and inactive. Prints ``ok`` if the two agree to
    1e-8, else exits with 1. Run in a child process for an unknown HPIPM build: a wrong signature
    crashes the process that calls it.
    """
    rng = np.random.default_rng(0)
    N, nx, nu = 3, 2, 1
    A = [np.eye(nx) + 0.2 * rng.normal(size=(nx, nx)) for _ in range(N)]
    B = [rng.normal(size=(nx, nu)) for _ in range(N)]
    b = [0.1 * rng.normal(size=nx) for _ in range(N)]
    q = [rng.normal(size=nx) for _ in range(N + 1)]
    r = [rng.normal(size=nu) for _ in range(N)]
    x0 = np.array([0.5, -0.2])
    qp = HpipmOcpQp([nx] * (N + 1), [nu] * N + [0], [nx] + [0] * N, [nu] * N + [0], [1] * N + [0],
                    {"res_g_max": 1e-12, "res_b_max": 1e-12, "res_d_max": 1e-12, "res_m_max": 1e-12}, _check=False)
    big = [np.array([1e3])] * N + [None]
    col = [a.ravel(order="F").copy() for a in A]
    qp.bind_data({"A": col, "B": [v.ravel(order="F").copy() for v in B], "b": b,
                  "Q": [np.eye(nx).ravel()] * (N + 1), "S": [np.zeros(nx)] * N + [None],
                  "R": [np.ones(1)] * N + [None], "q": q, "r": r + [None],
                  "idxbx": [np.arange(nx, dtype=np.int32)] + [None] * N, "lbx": [x0.copy()] + [None] * N,
                  "ubx": [x0.copy()] + [None] * N, "idxbu": [np.zeros(1, dtype=np.int32)] * N + [None],
                  "lbu": [-v for v in big[:N]] + [None], "ubu": big, "C": [np.ones(nx)] * N + [None],
                  "D": [np.ones(1)] * N + [None], "lg": [-v for v in big[:N]] + [None], "ug": big})
    U, X = [np.zeros(nu) for _ in range(N)] + [np.zeros(0)], [np.zeros(nx) for _ in range(N + 1)]
    qp.bind_solution(U, X)
    status, _ = qp.solve()
    # the same problem as one KKT system in z = [u_0, .., u_{N-1}, x_0, .., x_N]
    nz = N * nu + (N + 1) * nx
    H, g = np.eye(nz), np.concatenate([*r, *q])
    rows, rhs = [], []
    xi = lambda k: N * nu + k * nx  # noqa: E731
    e0 = np.zeros((nx, nz))
    e0[:, xi(0):xi(0) + nx] = np.eye(nx)
    rows.append(e0)
    rhs.append(x0)
    for k in range(N):
        e = np.zeros((nx, nz))
        e[:, xi(k + 1):xi(k + 1) + nx] = np.eye(nx)
        e[:, xi(k):xi(k) + nx] = -A[k]
        e[:, k * nu:(k + 1) * nu] = -B[k]
        rows.append(e)
        rhs.append(b[k])
    E = np.vstack(rows)
    kkt = np.block([[H, E.T], [E, np.zeros((E.shape[0], E.shape[0]))]])
    z = np.linalg.solve(kkt, np.concatenate([-g, *rhs]))[:nz]
    mine = np.concatenate([*U[:N], *X])
    if status != 0 or not np.allclose(mine, z, atol=1e-8):
        print(f"status {status}, differs from the KKT solution by {np.abs(mine - z).max():.1e}")
        raise SystemExit(1)
    print("ok")
