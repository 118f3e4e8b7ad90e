"""Bridge a CasADi function into torch autograd, batched with ``map`` (no dynamics written twice).

Forward: the mapped CasADi function on the particles (numpy). Backward: CasADi's reverse-mode
derivative (``Function.reverse(1)``), also mapped. Float64 only; first derivatives only.
"""

from __future__ import annotations

import casadi as ca
import numpy as np
import torch

__all__ = ["CasadiTorch"]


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

    Calling with tensors of shapes (P, n_i) returns (P, n_out).
    """

    def __init__(self, fn: ca.Function) -> None:
        if fn.n_out() != 1:
            raise ValueError(f"{fn.name()} must have one output, has {fn.n_out()}")
        self.fn = fn
        self.n_in = [fn.size1_in(i) for i in range(fn.n_in())]
        self.n_out = fn.size1_out(0)
        self._rev = fn.reverse(1)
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

    def __call__(self, *inputs: torch.Tensor) -> torch.Tensor:
        """Evaluate on (P, n_i) tensors; differentiable."""
        if len(inputs) != len(self.n_in):
            raise ValueError(f"{self.fn.name()} takes {len(self.n_in)} inputs, got {len(inputs)}")
        P = inputs[0].shape[0]
        for i, (t, n) in enumerate(zip(inputs, self.n_in)):
            if t.ndim != 2 or t.shape != (P, n):
                raise ValueError(f"input {i} of {self.fn.name()} has shape {tuple(t.shape)}, expected ({P}, {n})")
        return _Apply.apply(self, *inputs)
