"""Kernel evaluation for the GP's particle hot path, with the fitted hyperparameters frozen.

`FastCross` gives K(z, Z_train) and k(z, z) of the SE, P(d) and SE+P(d) kernels (and their odd
parts) from training-side factors computed once; `dense_kernel` is the reference through the
gpytorch modules' ``forward``; `QuadForm` is kᵀSk with its cheaper backward.
"""

from __future__ import annotations

import gpytorch
import torch

from .kernels import PolynomialKernel

__all__ = ["EXPANSION_LIMIT", "EXP_FLOOR", "FastCross", "QuadForm", "dense_kernel", "se_expanded"]


def dense_kernel(kernel: gpytorch.kernels.Kernel, x1: torch.Tensor, x2: torch.Tensor,
                 diag: bool = False) -> torch.Tensor:
    """Dense kernel values through the modules' ``forward`` (no lazy tensors in the hot path)."""
    if isinstance(kernel, gpytorch.kernels.AdditiveKernel):
        out = None
        for k in kernel.kernels:
            v = dense_kernel(k, x1, x2, diag)
            out = v if out is None else out + v
        return out
    return kernel.forward(x1, x2, diag=diag)


#: Floor of the SE cross-kernel's exponent in `FastCross` (exp(-700) ~ 1e-304).
EXP_FLOOR = -700.0
#: Largest squared scaled training input |Z/ℓ|² for which `FastCross` expands |a - b|² (rounding
#: error of the exponent ~1e-16 times this: 1e-10).
EXPANSION_LIMIT = 1e6


def se_expanded(zs: torch.Tensor, ZsT: torch.Tensor, half_Zn: torch.Tensor, log_s2: torch.Tensor) -> torch.Tensor:
    """s² exp(-|a - b|²/2) as exp(a·b - |a|²/2 - |b|²/2 + log s²) for scaled queries ``zs`` (m, P, d)."""
    row = log_s2 - 0.5 * (zs * zs).sum(-1, keepdim=True)  # (m, P, 1)
    # floored at -700 (exp = 1e-304, zero against any other term): below about -745 exp
    # underflows to zero on a scalar slow path, 25-40x slower per element than the vector
    # path (a collapsed lengthscale puts whole cross-kernels there; BENCHMARKS.md)
    return torch.exp((torch.baddbmm(half_Zn, zs, ZsT) + row).clamp_min_(EXP_FLOOR))


class FastCross:
    """Cross-kernel K(z, Z_train) for SE / P(d) / SE+P(d) with the fitted hyperparameters frozen.

    Numerically the same kernel as the gpytorch modules (tested equal), written for the particle
    hot path: training-side factors (scaled inputs, weighted inputs) are precomputed once, and the
    SE distance uses one matmul without gpytorch's centring and ``where`` bookkeeping. With ``flip``
    (the mirror's feature signs) it is the odd part ½[k(z, Z) - k(Rz, Z)] (`GPConfig.symmetry`).
    """

    def __init__(self, kernel: gpytorch.kernels.Kernel, Z: torch.Tensor, dtype: torch.dtype = torch.float64,
                 flip: torch.Tensor | None = None) -> None:
        parts = kernel.kernels if isinstance(kernel, gpytorch.kernels.AdditiveKernel) else [kernel]
        self.se = None
        self.poly = None
        self.direct: list[int] = []
        with torch.no_grad():
            for k in parts:
                if isinstance(k, gpytorch.kernels.ScaleKernel):
                    ell = k.base_kernel.lengthscale.detach()  # (m, 1, d)
                    # centred at the training mean: the SE kernel is shift-invariant, and the
                    # expanded distance below then cancels far less (it matters in float32)
                    center = Z.mean(-2, keepdim=True)
                    Zs = (Z - center) / ell
                    log_s2 = torch.log(k.outputscale.detach()).view(-1, 1, 1)
                    # exp(-|a - b|²/2) s² = exp(a·b - |a|²/2 - |b|²/2 + log s²): one baddbmm, one add, one exp
                    self.se = (ell, Zs.transpose(-2, -1).contiguous(), -0.5 * (Zs * Zs).sum(-1).unsqueeze(-2),
                               log_s2, k.outputscale.detach(), center)
                    # ...unless an output's lengthscales have collapsed (the fit switched its SE part off:
                    # scaled inputs of 1e5 and more); the expansion then cancels to garbage or inf - inf,
                    # so those outputs take the difference form |a - b|² (static index lists: no branch
                    # in a compiled step; none flagged, the expanded path is the only one)
                    far = (Zs * Zs).sum(-1).amax(-1) > EXPANSION_LIMIT
                    self.direct = torch.nonzero(far).flatten().tolist()
                    self.expanded = torch.nonzero(~far).flatten().tolist()
                    self.Zs_direct = Zs[self.direct]
                    self.order = torch.argsort(torch.tensor(self.expanded + self.direct))
                elif isinstance(k, PolynomialKernel):
                    W = k.weights.detach()  # (m, deg, 1 + d)
                    self.poly = [(W[:, r, 0].view(-1, 1, 1),
                                  (Z * W[:, r, 1:].unsqueeze(1)).transpose(-2, -1).contiguous(),
                                  W[:, r, 1:].unsqueeze(1)) for r in range(k.degree)]
                else:  # pragma: no cover - make_kernel builds only these
                    raise TypeError(f"unsupported kernel {type(k).__name__}")
        if dtype != torch.float64:
            cast = lambda t: t.to(dtype)  # noqa: E731
            if self.se is not None:
                self.se = tuple(cast(t) for t in self.se)
                self.Zs_direct = cast(self.Zs_direct)
            if self.poly is not None:
                self.poly = [tuple(cast(t) for t in p) for p in self.poly]
        self.flip = None if flip is None else flip.to(dtype)

    def cross(self, z: torch.Tensor) -> torch.Tensor:
        """K(z, Z) (m, P, n) for z (m, P, d)."""
        if self.flip is None:
            return self._cross(z)
        return 0.5 * (self._cross(z) - self._cross(z * self.flip))

    def _cross(self, z: torch.Tensor) -> torch.Tensor:
        out = None
        if self.se is not None:
            ell, ZsT, half_Zn, log_s2, _, center = self.se
            zs = (z - center) / ell
            out = self._se_split(zs) if self.direct else se_expanded(zs, ZsT, half_Zn, log_s2)
        if self.poly is not None:
            prod = None
            for w0, ZwT, _ in self.poly:
                lin = torch.baddbmm(w0, z, ZwT)
                prod = lin if prod is None else prod * lin
            out = prod if out is None else out + prod
        return out

    def _se_split(self, zs: torch.Tensor) -> torch.Tensor:
        """The SE part of `_cross`, the `direct` outputs' in the difference form."""
        _, ZsT, half_Zn, log_s2, _, _ = self.se
        e, d = self.expanded, self.direct
        parts = []
        if e:
            parts.append(se_expanded(zs[e], ZsT[e], half_Zn[e], log_s2[e]))
        d2 = ((zs[d].unsqueeze(-2) - self.Zs_direct.unsqueeze(-3)) ** 2).sum(-1)  # (|d|, P, n)
        parts.append(torch.exp((log_s2[d] - 0.5 * d2).clamp_min(EXP_FLOOR)))
        return torch.cat(parts)[self.order]

    def diag(self, z: torch.Tensor) -> torch.Tensor:
        """k(z, z) (m, P)."""
        if self.flip is None:
            return self._diag(z)
        return 0.5 * (self._diag(z) - self._pair(z, z * self.flip))

    def _pair(self, z1: torch.Tensor, z2: torch.Tensor) -> torch.Tensor:
        """k(z1_i, z2_i) (m, P) of paired rows."""
        out = 0.0
        if self.se is not None:
            ell, _, _, log_s2, _, _ = self.se
            out = torch.exp(log_s2.view(-1, 1) - 0.5 * (((z1 - z2) / ell) ** 2).sum(-1))
        return out + self._poly_pair(z1, z2) if self.poly is not None else out

    def _diag(self, z: torch.Tensor) -> torch.Tensor:
        out = 0.0
        if self.se is not None:
            out = self.se[4].view(-1, 1).expand(z.shape[0], z.shape[1])
        return out + self._poly_pair(z, z) if self.poly is not None else out

    def _poly_pair(self, z1: torch.Tensor, z2: torch.Tensor) -> torch.Tensor:
        """The polynomial part of k(z1_i, z2_i) (m, P)."""
        prod = None
        for w0, _, wx in self.poly:
            lin = w0.view(-1, 1) + (z1 * z2 * wx).sum(-1)
            prod = lin if prod is None else prod * lin
        return prod


class QuadForm(torch.autograd.Function):
    """q_i = k_iᵀ S k_i for the rows k_i of K* with S symmetric and constant.

    Autograd would spend a second (P, N, N) matmul on the backward; with S symmetric the gradient
    is 2 (K* S) ⊙ g, reusing the forward product.
    """

    @staticmethod
    def forward(ctx, Ks: torch.Tensor, S: torch.Tensor) -> torch.Tensor:
        """Q (…, P) from K* (…, P, N) and S (…, N, N); K* S is kept for the backward."""
        M = Ks @ S
        ctx.save_for_backward(M)
        return (M * Ks).sum(-1)

    @staticmethod
    def backward(ctx, g: torch.Tensor):
        """2 (K* S) ⊙ g for K*, nothing for S (a constant)."""
        (M,) = ctx.saved_tensors
        return M * (2 * g).unsqueeze(-1), None

