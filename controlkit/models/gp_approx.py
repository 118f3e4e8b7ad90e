"""Approximate particle predictors of a fitted GP dynamics model: single precision and sparse (DTC).

`build_approximation` computes, once, what `GPDynamicsModel.approximate` attaches to its copy;
`predict_approx` is that copy's predictive in standardised units.

References:
    Quiñonero-Candela and Rasmussen, "A unifying view of sparse approximate Gaussian process
    regression", JMLR 6, 2005 (DTC / projected process).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray

from ..core.errors import ConfigError, ShapeError, SolverError, as_array, check_int
from .gp_cross import FastCross, QuadForm
from .gp_posterior import GPPosterior

__all__ = ["build_approximation", "pivoted_cholesky_pivots", "predict_approx"]


def pivoted_cholesky_pivots(K: NDArray[np.float64], m: int) -> list[int]:
    """Indices of the m pivots of a greedy pivoted Cholesky of K (largest residual variance first).

    Fewer than ``m`` when K's residual variance runs out first (K of rank below m).
    """
    K = as_array("K", K, (None, None))
    n = K.shape[0]
    if K.shape != (n, n):
        raise ShapeError(f"K must be a square kernel matrix, got shape {K.shape}")
    m = min(check_int("m", m, low=1), n)
    d = np.diag(K).astype(np.float64).copy()
    L = np.zeros((m, n))
    piv: list[int] = []
    for i in range(m):
        j = int(np.argmax(d))
        if d[j] <= 1e-14 * max(1.0, float(np.max(np.diag(K)))):
            break
        piv.append(j)
        row = (K[j] - L[:i, j] @ L[:i]) / np.sqrt(d[j])
        L[i] = row
        d = d - row**2
        d[piv] = -np.inf
    return piv


def build_approximation(post: GPPosterior, kind: str, *, n_inducing: int = 50) -> dict[str, Any] | None:
    """What a predictor of ``post`` uses under ``kind`` (None: exact); see `GPDynamicsModel.approximate`."""
    c = post
    if kind == "exact":
        return None
    if kind == "float32":
        f32 = {k: getattr(c, k).to(torch.float32) for k in ("alpha", "L")} | {"mask": c.mask}
        return {"kind": "float32", "cache": f32, "fast": FastCross(c.kernel, c.Z, torch.float32, flip=c.flip)}
    if kind != "sparse":
        raise ConfigError(f"approximation kind must be 'exact', 'float32' or 'sparse', got {kind!r}")
    check_int("n_inducing", n_inducing, low=1)
    with torch.no_grad():
        Z, Y, mask = c.Z, c.Y, c.mask
        K = c.k(Z, Z)
        noise = c.noise
        M = min(n_inducing, int(mask.sum(-1).min()))
        Zm = torch.empty(c.m, M, c.dim, dtype=Z.dtype)
        for j in range(c.m):
            valid = torch.nonzero(mask[j]).squeeze(-1)
            Kj = K[j][valid][:, valid].numpy()
            Zm[j] = Z[j, valid[torch.as_tensor(pivoted_cholesky_pivots(Kj, M))]]
        Kmm = c.k(Zm, Zm)
        Kmn = c.k(Zm, Z) * mask.unsqueeze(-2)
        jit = 1e-8 * Kmm.diagonal(dim1=-2, dim2=-1).mean(-1).view(-1, 1, 1) * torch.eye(M, dtype=Z.dtype)
        Lm = torch.linalg.cholesky(Kmm + jit)
        A = Kmm + (Kmn @ Kmn.transpose(-2, -1)) / noise.view(-1, 1, 1)
        eye = torch.eye(M, dtype=Z.dtype)
        scale = A.diagonal(dim1=-2, dim2=-1).mean(-1).view(-1, 1, 1)
        for rel in (1e-12, 1e-10, 1e-8, 1e-6):
            La, info = torch.linalg.cholesky_ex(A + rel * scale * eye)
            if not torch.any(info):
                break
        else:
            raise SolverError("sparse predictive: K_mm + K_mn K_nm / σ² is not positive definite "
                              "even with jitter 1e-6 (relative); use fewer inducing inputs")
        w = torch.cholesky_solve((Kmn @ Y.unsqueeze(-1)) / noise.view(-1, 1, 1), La).squeeze(-1)
        S = torch.cholesky_inverse(Lm) - torch.cholesky_inverse(La)
    return {"kind": "sparse", "w": w, "S": (S + S.transpose(-2, -1)) / 2,
            "fast": FastCross(c.kernel, Zm, flip=c.flip), "n_inducing": M}


def predict_approx(a: dict[str, Any], c: GPPosterior, zb: torch.Tensor,
                   dtype: torch.dtype) -> tuple[torch.Tensor, torch.Tensor]:
    """Latent mean and variance (m, P), standardised, of the approximation ``a`` of ``c`` at features ``zb``."""
    if a["kind"] == "float32":
        c32 = a["cache"]
        z32 = zb.to(torch.float32)
        Ks = a["fast"].cross(z32)
        mean = (Ks @ c32["alpha"].unsqueeze(-1)).squeeze(-1)
        v = torch.linalg.solve_triangular(c32["L"], Ks.transpose(-2, -1), upper=False)
        if not c.full:
            v = v * c32["mask"].unsqueeze(-1)
        var = (a["fast"].diag(z32) - (v * v).sum(-2)).clamp_min(0.0)  # clamped: float32 cancellation
        return mean.to(dtype), var.to(dtype)
    Km = a["fast"].cross(zb)  # (m, P, M)
    mean = (Km @ a["w"].unsqueeze(-1)).squeeze(-1)
    var = (c.fast.diag(zb) - QuadForm.apply(Km, a["S"])).clamp_min(0.0)
    return mean, var
