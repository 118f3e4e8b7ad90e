"""Bridge a CasADi function into torch autograd, batched with ``map`` (no dynamics written twice).

Forward: the mapped CasADi function on the particles (numpy). Backward: CasADi's reverse-mode
derivative (``Function.reverse(1)``), also mapped. Float64 only; first derivatives only.

CasADi's virtual machine evaluates an SX function one scalar instruction at a time; inside a particle
rollout (hundreds of calls per optimisation step) that dominates. ``compile=True`` generates C for the
function and its reverse derivative once, compiles it with the system C compiler (``$CC`` or ``cc``)
into a temporary shared library and maps the compiled functions instead: the same instructions in
the same order, tested equal to the virtual machine.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import tempfile
import weakref

import casadi as ca
import numpy as np
import torch

__all__ = ["CasadiTorch", "c_compiler"]


def c_compiler() -> str | None:
    """The C compiler ``compile=True`` uses: ``$CC`` if set, else ``cc`` or ``gcc`` on the PATH (None if none)."""
    cc = os.environ.get("CC")
    if cc:
        return shutil.which(cc)
    return shutil.which("cc") or shutil.which("gcc")


def _compile(fns: list[ca.Function], stem: str) -> tuple[list[ca.Function], str]:
    """Generate C for ``fns``, build a shared library in a fresh temporary folder, load them back."""
    cc = c_compiler()
    if cc is None:
        raise RuntimeError("compile=True needs a C compiler: none found (set $CC, install cc/gcc, "
                           "or pass compile=False to use CasADi's virtual machine)")
    folder = tempfile.mkdtemp(prefix="controlkit_cg_")
    try:
        cg = ca.CodeGenerator(f"{stem}.c")
        for f in fns:
            cg.add(f)
        cg.generate(folder + os.sep)
        lib = os.path.join(folder, f"{stem}.so")
        cmd = [cc, "-O2", "-fPIC", "-shared", os.path.join(folder, f"{stem}.c"), "-o", lib, "-lm"]
        res = subprocess.run(cmd, capture_output=True, text=True)
        if res.returncode != 0:
            raise RuntimeError(f"compiling the generated C for {stem} failed ({' '.join(cmd)}):\n{res.stderr[-2000:]}")
        return [ca.external(f.name(), lib) for f in fns], folder
    except BaseException:
        shutil.rmtree(folder, ignore_errors=True)
        raise


class _Apply(torch.autograd.Function):
    @staticmethod
    def forward(ctx, bridge: CasadiTorch, *inputs: torch.Tensor) -> torch.Tensor:
        n = inputs[0].shape[0]
        arrays = [t.detach().cpu().numpy().T for t in inputs]
        out = np.asarray(bridge.mapped(n)(*arrays)).T.reshape(n, bridge.n_out)
        ctx.bridge, ctx.arrays, ctx.out = bridge, arrays, out
        ctx.meta = [(t.dtype, t.device) for t in inputs]
        return torch.as_tensor(out, dtype=inputs[0].dtype, device=inputs[0].device)

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx, grad_out: torch.Tensor):
        n = grad_out.shape[0]
        adj = ctx.bridge.reverse_mapped(n)(*ctx.arrays, ctx.out.T, grad_out.detach().cpu().numpy().T)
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
        self._eval_fn, self._eval_rev = fn, self._rev
        if self.compiled:
            (self._eval_fn, self._eval_rev), folder = _compile([fn, self._rev], f"ck_{fn.name()}")
            # the library stays loaded while this bridge lives; its folder goes with it
            weakref.finalize(self, shutil.rmtree, folder, True)
        self._maps: dict[int, ca.Function] = {}
        self._rmaps: dict[int, ca.Function] = {}

    def mapped(self, n: int) -> ca.Function:
        """``fn`` mapped over n columns (cached)."""
        if n not in self._maps:
            self._maps[n] = self._eval_fn.map(n)
        return self._maps[n]

    def reverse_mapped(self, n: int) -> ca.Function:
        """Reverse-mode derivative mapped over n columns (cached)."""
        if n not in self._rmaps:
            self._rmaps[n] = self._eval_rev.map(n)
        return self._rmaps[n]

    def __call__(self, *inputs: torch.Tensor) -> torch.Tensor:
        """Evaluate on (P, n_i) tensors; differentiable."""
        if len(inputs) != len(self.n_in):
            raise ValueError(f"{self.fn.name()} takes {len(self.n_in)} inputs, got {len(inputs)}")
        P = inputs[0].shape[0]
        for i, (t, n) in enumerate(zip(inputs, self.n_in)):
            if t.ndim != 2 or t.shape != (P, n):
                raise ValueError(f"input {i} of {self.fn.name()} has shape {tuple(t.shape)}, expected ({P}, {n})")
        return _Apply.apply(self, *inputs)
