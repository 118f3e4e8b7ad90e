"""Bridge a CasADi function into torch autograd, batched with ``map`` (no dynamics written twice).

Forward: the mapped CasADi function on the particles (numpy). Backward: CasADi's reverse-mode
derivative (``Function.reverse(1)``), also mapped. Float64 only; first derivatives only.

CasADi's virtual machine evaluates an SX function one scalar instruction at a time; inside a particle
rollout (hundreds of calls per optimisation step) that, and the conversions of each call, dominate.
``compile=True`` generates C for the function and its reverse derivative once, compiles it with the
system C compiler (``$CC`` or ``cc``) into a temporary shared library with a loop over the particles,
and calls it on the tensors' own memory through ctypes: the same instructions in the same order,
tested equal to the virtual machine.
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import shutil
import subprocess
import tempfile
import weakref

import casadi as ca
import numpy as np
import torch

from ..core.ccompiler import c_compiler

__all__ = ["CasadiTorch", "c_compiler", "compiled", "eager_under_compile"]


_BATCH_C = """
/* controlkit: evaluate {name} on n columns (column k of input j at ins[j] + k * in_sz[j]) */
#include <stdlib.h>
int ck_batch_{name}(const casadi_real** ins, const casadi_int* in_sz, casadi_real** outs,
                    const casadi_int* out_sz, casadi_int n) {{
  casadi_int sz_arg, sz_res, sz_iw, sz_w, i, j;
  int flag = 0;
  const casadi_real** arg;
  casadi_real** res;
  casadi_int* iw;
  casadi_real* w;
  {name}_work(&sz_arg, &sz_res, &sz_iw, &sz_w);
  arg = (const casadi_real**) calloc(sz_arg + 1, sizeof(casadi_real*));
  res = (casadi_real**) calloc(sz_res + 1, sizeof(casadi_real*));
  iw = (casadi_int*) calloc(sz_iw + 1, sizeof(casadi_int));
  w = (casadi_real*) calloc(sz_w + 1, sizeof(casadi_real));
  if (!arg || !res || !iw || !w) flag = 2;
  for (i = 0; i < n && !flag; ++i) {{
    for (j = 0; j < {n_in}; ++j) arg[j] = ins[j] + i * in_sz[j];
    for (j = 0; j < {n_out}; ++j) res[j] = outs[j] + i * out_sz[j];
    if ({name}(arg, res, iw, w, 0)) flag = 1;
  }}
  free(arg); free(res); free(iw); free(w);
  return flag;
}}
"""


def _dense_sx(f: ca.Function) -> ca.Function:
    """``f`` as an SX function with dense outputs (a reverse derivative can be structurally sparse)."""
    try:
        xs = [ca.SX.sym(f.name_in(i), f.sparsity_in(i)) for i in range(f.n_in())]
        ys = f.call(xs)
    except RuntimeError as e:
        raise ValueError(f"cannot compile {f.name()!r}: it does not evaluate on SX ({e})") from e
    for i, x in enumerate(xs):
        if x.nnz() not in (0, x.numel()):  # an unused input (nnz 0) reads nothing
            raise ValueError(f"cannot compile {f.name()!r}: input {i} is partly sparse")
    return ca.Function(f.name(), xs, [ca.densify(y) for y in ys], f.name_in(), f.name_out())


class _Compiled:
    """A CasADi function as compiled C, called on torch buffers through ctypes (no copies).

    CasADi generates the function's C; a small loop (``_BATCH_C``, ours) evaluates it on every column.
    A (P, n) row-major float64 tensor is the (n, P) column-major matrix CasADi expects.
    """

    def __init__(self, fns: list[ca.Function], stem: str) -> None:
        cc = c_compiler()
        if cc is None:
            raise RuntimeError("compile=True needs a C compiler: none found (set $CC, install cc/gcc, "
                               "or pass compile=False to use CasADi's virtual machine)")
        for f in fns:
            if not f.name().isidentifier():
                raise ValueError(f"cannot compile {f.name()!r}: not a C identifier")
        fns = [_dense_sx(f) for f in fns]
        self.folder = tempfile.mkdtemp(prefix="controlkit_cg_")
        try:
            cg = ca.CodeGenerator(f"{stem}.c")
            for f in fns:
                cg.add(f)
            cg.generate(self.folder + os.sep)
            src = os.path.join(self.folder, f"{stem}.c")
            with open(src, "a") as fh:
                for f in fns:
                    fh.write(_BATCH_C.format(name=f.name(), n_in=f.n_in(), n_out=f.n_out()))
            lib = os.path.join(self.folder, f"{stem}.so")
            cmd = [cc, "-O2", "-fPIC", "-shared", src, "-o", lib, "-lm"]
            res = subprocess.run(cmd, capture_output=True, text=True)
            if res.returncode != 0:
                raise RuntimeError(f"compiling the generated C for {stem} failed ({' '.join(cmd)}):\n"
                                   f"{res.stderr[-2000:]}")
            self._lib = ctypes.CDLL(lib)
        except BaseException:
            shutil.rmtree(self.folder, ignore_errors=True)
            raise
        self._calls = {}
        for f in fns:
            fn = getattr(self._lib, f"ck_batch_{f.name()}")
            fn.restype = ctypes.c_int
            fn.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_longlong]
            in_sz = (ctypes.c_longlong * f.n_in())(*[f.nnz_in(i) for i in range(f.n_in())])
            out_sz = (ctypes.c_longlong * f.n_out())(*[f.numel_out(i) for i in range(f.n_out())])
            self._calls[f.name()] = (fn, in_sz, out_sz, [f.numel_out(i) for i in range(f.n_out())])

    def __call__(self, name: str, inputs: list[torch.Tensor]) -> list[torch.Tensor]:
        fn, in_sz, out_sz, n_outs = self._calls[name]
        n = inputs[0].shape[0]
        ins = [t.detach().to(torch.float64).contiguous() for t in inputs]
        outs = [torch.empty(n, k, dtype=torch.float64) for k in n_outs]
        pin = (ctypes.c_void_p * len(ins))(*[t.data_ptr() for t in ins])
        pout = (ctypes.c_void_p * len(outs))(*[t.data_ptr() for t in outs])
        flag = fn(pin, in_sz, pout, out_sz, n)
        if flag:
            raise RuntimeError(f"compiled {name} failed ({'out of memory' if flag == 2 else 'evaluation error'})")
        return outs


_CACHE: dict[str, _Compiled] = {}


def compiled(fns: list[ca.Function], stem: str) -> _Compiled:
    """The compiled C of ``fns``, generated once per process for equal functions.

    Equal means equal serialised forms (hashed): building the same controller or model again reuses
    the loaded library. A C compiler is required either way, so behaviour does not depend on what
    this process compiled before.
    """
    if c_compiler() is None:
        raise RuntimeError("compile=True needs a C compiler: none found (set $CC, install cc/gcc, "
                           "or pass compile=False to use CasADi's virtual machine)")
    key = hashlib.sha1("\0".join([stem, *(f.serialize() for f in fns)]).encode()).hexdigest()
    if key not in _CACHE:
        c = _Compiled(fns, stem)
        weakref.finalize(c, shutil.rmtree, c.folder, True)  # at exit: the cache holds it until then
        _CACHE[key] = c
    return _CACHE[key]


class _Apply(torch.autograd.Function):
    @staticmethod
    def forward(ctx, bridge: CasadiTorch, *inputs: torch.Tensor) -> torch.Tensor:
        n = inputs[0].shape[0]
        ctx.bridge = bridge
        ctx.meta = [(t.dtype, t.device) for t in inputs]
        if bridge._c is not None:
            ins = [t.detach().cpu() for t in inputs]  # _Compiled makes them float64 and contiguous
            (out,) = bridge._c(bridge.fn.name(), ins)
            # a detached alias, not the returned tensor itself: the output on ctx would close a
            # reference cycle through its grad_fn that Python's collector cannot free (it leaked
            # gigabytes over a run)
            ctx.ins, ctx.out = ins, out.detach()
            return out.to(dtype=inputs[0].dtype, device=inputs[0].device)
        arrays = [t.detach().cpu().numpy().T for t in inputs]
        out = np.asarray(bridge.mapped(n)(*arrays)).T.reshape(n, bridge.n_out)
        ctx.arrays, ctx.out = arrays, out
        return torch.as_tensor(out, dtype=inputs[0].dtype, device=inputs[0].device)

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx, grad_out: torch.Tensor):
        n = grad_out.shape[0]
        bridge = ctx.bridge
        if bridge._c is not None:
            adj = bridge._c(bridge._rev.name(), [*ctx.ins, ctx.out, grad_out.detach().cpu()])
            return (None, *[a.to(dtype=dt, device=dev) for a, (dt, dev) in zip(adj, ctx.meta)])
        adj = bridge.reverse_mapped(n)(*ctx.arrays, ctx.out.T, grad_out.detach().cpu().numpy().T)
        adj = adj if isinstance(adj, (list, tuple)) else [adj]
        grads = [torch.as_tensor(np.asarray(a).T.reshape(n, -1), dtype=dt, device=dev)
                 for a, (dt, dev) in zip(adj, ctx.meta)]
        return (None, *grads)


class CasadiTorch:
    """Torch-callable, differentiable version of a CasADi function f(a, b, ...) -> y.

    Args:
        fn: A CasADi function whose inputs are column vectors and whose single output is a column
            vector (e.g. a plant's discrete map ``F(x, u) -> x_next``).
        compile: Evaluate compiled C (generated once, here) instead of CasADi's virtual machine.

    Calling with tensors of shapes (P, n_i) returns (P, n_out).
    """

    def __init__(self, fn: ca.Function, *, compile: bool = False) -> None:
        if fn.n_out() != 1:
            raise ValueError(f"{fn.name()} must have one output, has {fn.n_out()}")
        self.fn = fn
        self.n_in = [fn.size1_in(i) for i in range(fn.n_in())]
        self.n_out = fn.size1_out(0)
        self._rev = fn.reverse(1)
        self.compiled = bool(compile)
        self._c: _Compiled | None = None
        if self.compiled:
            self._c = compiled([fn, self._rev], f"ck_{fn.name()}")
        self._maps: dict[int, ca.Function] = {}
        self._rmaps: dict[int, ca.Function] = {}

    def mapped(self, n: int) -> ca.Function:
        """``fn`` mapped over n columns (cached)."""
        if n not in self._maps:
            self._maps[n] = self.fn.map(n)
        return self._maps[n]

    def reverse_mapped(self, n: int) -> ca.Function:
        """Reverse-mode derivative mapped over n columns (cached)."""
        if n not in self._rmaps:
            self._rmaps[n] = self._rev.map(n)
        return self._rmaps[n]

    # CasADi and ctypes calls cannot be traced: inside a torch.compile'd function (the MC-PILCO
    # particle step with a physics prior) this runs eagerly between the compiled parts, once
    # `eager_under_compile` has marked it
    def __call__(self, *inputs: torch.Tensor) -> torch.Tensor:
        """Evaluate on (P, n_i) tensors; differentiable."""
        if len(inputs) != len(self.n_in):
            raise ValueError(f"{self.fn.name()} takes {len(self.n_in)} inputs, got {len(inputs)}")
        P = inputs[0].shape[0]
        for i, (t, n) in enumerate(zip(inputs, self.n_in)):
            if t.ndim != 2 or t.shape != (P, n):
                raise ValueError(f"input {i} of {self.fn.name()} has shape {tuple(t.shape)}, expected ({P}, {n})")
        return _Apply.apply(self, *inputs)


def eager_under_compile() -> None:
    """Make `CasadiTorch` calls run eagerly inside ``torch.compile``'d functions (a graph break each).

    Called by whoever compiles a function that may hold one, before compiling: marking the method at
    import (``@torch.compiler.disable``) would import ``torch._dynamo``, about 1.2 s, into every
    process that evaluates a CasADi function from torch, compiled or not.
    """
    if not getattr(CasadiTorch.__call__, "_eager_under_compile", False):
        eager = torch.compiler.disable(CasadiTorch.__call__)
        eager._eager_under_compile = True
        CasadiTorch.__call__ = eager
