"""A fitted GP dynamics model's posterior mean and its Jacobians at many points at once (NumPy).

What a real-time iteration needs of the model at each step: the predicted next states
``F(x_k, u_k)`` and the Jacobians ``∂F/∂x``, ``∂F/∂u`` at every stage of the plan. CasADi builds
them from `gp_mean_function` too, but as a graph over the training set whose evaluation costs
milliseconds per stage; here they are a few dense array operations over all stages together, with
the derivatives written out:

* SE kernel, k_i = s² exp(-½|z_s - Z_s,i|²), z_s = (z - c)/ℓ: ∂(kᵀα)/∂z = [(α∘k)ᵀ Z_s - (αᵀk) z_s] / ℓ;
* MC-PILCO's polynomial kernel Π_r (w_r0 + zᵀ W_r z_i): the product rule over its factors;
* the odd-symmetric variant ½[k(z) - k(Rz)]: ½[∇k(z) - R ∇k(Rz)];
* the angle features (cos, sin), the output scaling, the physics prior's discrete map (CasADi's own
  Jacobian of the plant) and the target's linear assembly (speed integration, Δx, x⁺).

The same arithmetic as `GPDynamicsModel.predict`'s mean and `gp_mean_function` (tested equal, and
the Jacobians equal CasADi's of `gp_mean_function`).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from ..data.features import DeltaTarget, NextStateTarget, VelocityTarget
from .gp import GPDynamicsModel
from .gp_cross import EXP_FLOOR

__all__ = ["GPLinearization"]


def _np(t) -> np.ndarray:
    return np.asarray(t.detach().cpu().numpy(), dtype=np.float64)


class GPLinearization:
    """``(F, ∂F/∂x, ∂F/∂u)`` of the posterior mean of a fitted ``model`` at P points.

    The model's arrays are copied at construction: a refit needs a new instance.

    Raises:
        RuntimeError: the model is not fitted.
        TypeError: the model's target has no linearisation here.
    """

    def __init__(self, model: GPDynamicsModel) -> None:
        c = model.posterior
        if c is None:
            raise RuntimeError("the model is not fitted; call fit(X, U, X_next) first")
        fast = c.fast
        self.nx, self.nu, self.m = model.nx, model.nu, model.m
        f = model.features
        self.plain, self.angles = list(f.plain_idx), list(f.angle_idx)
        self.alpha = _np(c.alpha)  # (m, n)
        self.sd, self.mu = _np(c.sd).reshape(-1), _np(c.mu).reshape(-1)
        self.flip = None if fast.flip is None else _np(fast.flip).reshape(-1)
        self.se = None
        if fast.se is not None:
            ell, ZsT, half_Zn, log_s2, _, center = fast.se
            self.se = (_np(ell)[:, 0, :], _np(ZsT), _np(half_Zn)[:, 0, :], _np(log_s2).reshape(-1),
                       _np(center)[:, 0, :])
        self.direct = list(fast.direct)
        self.poly = None if fast.poly is None else [_np(ZwT) for _, ZwT, _ in fast.poly]
        self.poly_w0 = None if fast.poly is None else [_np(w0).reshape(-1) for w0, _, _ in fast.poly]
        self.target = model.target
        self.prior = model.prior
        # the target's maps, once (an unknown target is refused here, not at the first call)
        self._ab = self._assembly()
        self._st = self._selector() if self.prior is not None else None

    # ------------------------------------------------------------------ the GP part
    def _features(self, X: NDArray, U: NDArray) -> tuple[NDArray, NDArray, NDArray]:
        """Z (P, d) and its Jacobians (P, d, nx), (P, d, nu)."""
        P = X.shape[0]
        cols = [X[:, i] for i in self.plain]
        for i in self.angles:
            cols += [np.cos(X[:, i]), np.sin(X[:, i])]
        z = np.concatenate([np.stack(cols, 1) if cols else np.zeros((P, 0)), U], axis=1)
        d = z.shape[1]
        Dx, Du = np.zeros((P, d, self.nx)), np.zeros((P, d, self.nu))
        r = 0
        for i in self.plain:
            Dx[:, r, i] = 1.0
            r += 1
        for i in self.angles:
            Dx[:, r, i], Dx[:, r + 1, i] = -np.sin(X[:, i]), np.cos(X[:, i])
            r += 2
        Du[:, r:, :] = np.eye(self.nu)
        return z, Dx, Du

    def _weighted(self, j: int, z: NDArray) -> tuple[NDArray, NDArray]:
        """kᵀα_j (P,) and its gradient in z (P, d) of output j, without the odd symmetry."""
        a = self.alpha[j]
        val, grad = 0.0, 0.0
        if self.se is not None:
            ell, ZsT, half_Zn, log_s2, center = self.se
            zs = (z - center[j]) / ell[j]
            if j in self.direct:  # collapsed lengthscales: the difference form (as the torch model)
                e = log_s2[j] - 0.5 * ((zs[:, None, :] - ZsT[j].T[None]) ** 2).sum(-1)
            else:
                e = half_Zn[j] + zs @ ZsT[j] + log_s2[j] - 0.5 * (zs * zs).sum(1, keepdims=True)
            k = np.exp(np.maximum(e, EXP_FLOOR)) * (e > EXP_FLOOR)  # CasADi's fmax: no slope below the floor
            ka = k * a
            s = ka.sum(1)
            val = s
            grad = (ka @ ZsT[j].T - s[:, None] * zs) / ell[j]
        if self.poly is not None:
            lins = [w0[j] + z @ ZwT[j] for w0, ZwT in zip(self.poly_w0, self.poly)]
            prod = np.prod(lins, axis=0)
            val = val + prod @ a
            g = 0.0
            for r, ZwT in enumerate(self.poly):
                others = np.prod([lins[q] for q in range(len(lins)) if q != r], axis=0) if len(lins) > 1 else 1.0
                g = g + (others * a) @ ZwT[j].T
            grad = grad + g
        return val, grad

    def _gp(self, z: NDArray) -> tuple[NDArray, NDArray]:
        """Y (P, m) standardised back to targets, and ∂y/∂z (P, m, d)."""
        P, d = z.shape
        y, G = np.empty((P, self.m)), np.empty((P, self.m, d))
        for j in range(self.m):
            v, g = self._weighted(j, z)
            if self.flip is not None:
                v2, g2 = self._weighted(j, z * self.flip)
                v, g = 0.5 * (v - v2), 0.5 * (g - g2 * self.flip)
            y[:, j] = v * self.sd[j] + self.mu[j]
            G[:, j] = g * self.sd[j]
        return y, G

    # ------------------------------------------------------------------ the target
    def _selector(self) -> tuple[NDArray, NDArray]:
        """(S, T) with the targets of a next state xn: y = S xn - T x (column convention)."""
        t, nx = self.target, self.nx
        if isinstance(t, DeltaTarget):
            return np.eye(nx), np.eye(nx)
        if isinstance(t, NextStateTarget):
            return np.eye(nx), np.zeros((nx, nx))
        if isinstance(t, VelocityTarget):
            S = np.zeros((len(t.vel_idx), nx))
            S[np.arange(len(t.vel_idx)), t.vel_idx] = 1.0
            return S, S
        raise TypeError(f"no linearisation for the target {type(t).__name__}")

    def _assembly(self) -> tuple[NDArray, NDArray]:
        """(A, B) with x⁺ = A x + B y (column convention)."""
        t, nx = self.target, self.nx
        if isinstance(t, DeltaTarget):
            return np.eye(nx), np.eye(nx)
        if isinstance(t, NextStateTarget):
            return np.zeros((nx, nx)), np.eye(nx)
        if isinstance(t, VelocityTarget):
            A, B = t.maps(np.zeros((1, nx)))  # row convention
            return A.T, B.T
        raise TypeError(f"no linearisation for the target {type(t).__name__}")

    def __call__(self, X: NDArray, U: NDArray) -> tuple[NDArray, NDArray, NDArray]:
        """``(F (P, nx), ∂F/∂x (P, nx, nx), ∂F/∂u (P, nx, nu))`` at states X (P, nx), inputs U (P, nu).

        Non-finite points (a diverged plan) give non-finite values, which the QP solver refuses and the
        real-time iteration reports as a failed step.
        """
        X = np.atleast_2d(np.asarray(X, dtype=np.float64))
        U = np.atleast_2d(np.asarray(U, dtype=np.float64))
        if X.shape[1] != self.nx or U.shape != (X.shape[0], self.nu):
            raise ValueError(f"expected X (P, {self.nx}) and U (P, {self.nu}), got {X.shape} and {U.shape}")
        z, Dx, Du = self._features(X, U)
        with np.errstate(over="ignore", invalid="ignore"):  # a diverged plan: non-finite values, which the
            y, G = self._gp(z)                               # QP refuses and reports (as CasADi's would be)
        Yx, Yu = G @ Dx, G @ Du  # (P, m, nx), (P, m, nu)
        if self._st is not None:
            S, T = self._st
            x0, jx, ju = self.prior.plant.linearize_discrete_batch(X, U, self.prior.spec)
            y = y + x0 @ S.T - X @ T.T
            Yx, Yu = Yx + S @ jx - T, Yu + S @ ju
        A, B = self._ab
        return X @ A.T + y @ B.T, A + B @ Yx, B @ Yu
