"""A fitted GP dynamics model's posterior mean as a CasADi function (for gradient-based MPC).

``x⁺ = F(x, u)`` with the same arithmetic as `GPDynamicsModel.predict`'s mean: the angle
features, the frozen cross-kernel against the training inputs (SE, MC-PILCO's polynomial P(d),
their sum, the odd-symmetric variant), the weights α = K⁻¹y, the output scaling, the physics
prior's discrete map (the CasADi plant itself, not a bridge) and the target's assembly
(speed integration, Δx, x⁺). The training data enter as constant matrices (an MX function: one
dense matrix product per output, not n scalar kernel evaluations), so IPOPT or an SQP solver
differentiates it exactly. The predictive variance is not included.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from ..core.errors import check_int
from ..data.features import DeltaTarget, NextStateTarget, VelocityTarget
from .gp import GPDynamicsModel
from .gp_cross import EXP_FLOOR

__all__ = ["gp_mean_function"]


def _dm(t) -> ca.DM:
    return ca.DM(np.asarray(t.detach().cpu().numpy(), dtype=np.float64))


def _features(model: GPDynamicsModel, x: ca.MX, u: ca.MX) -> ca.MX:
    """The GP inputs (d, P) of states x (nx, P) and inputs u (nu, P), one column per point."""
    f = model.features
    parts = [x[i, :] for i in f.plain_idx]
    for i in f.angle_idx:
        parts += [ca.cos(x[i, :]), ca.sin(x[i, :])]
    parts += [u[j, :] for j in range(model.nu)]
    return ca.vertcat(*parts)


def _cols(t, P: int) -> ca.DM:
    """A vector as P equal columns (CasADi broadcasts scalars only)."""
    return ca.repmat(_dm(t).reshape((-1, 1)), 1, P)


def _cross(fast, j: int, z: ca.MX) -> ca.MX:
    """K(z, Z_train) (P, n) of output j for the points z (d, P), as `FastCross._cross`."""
    out = None
    P = z.shape[1]
    if fast.se is not None:
        ell, ZsT, half_Zn, log_s2, _, center = fast.se
        zs = (z - _cols(center[j, 0], P)) / _cols(ell[j, 0], P)
        if j in fast.direct:  # collapsed lengthscales: the difference form, as `FastCross._se_split`
            Zs = _dm(fast.Zs_direct[fast.direct.index(j)])  # (n, d)
            rows = []
            for p in range(P):
                diff = ca.repmat(zs[:, p].T, Zs.shape[0], 1) - Zs
                rows.append(float(log_s2[j, 0, 0]) - 0.5 * ca.sum2(diff * diff).T)
            exponent = ca.vertcat(*rows)
        else:
            n = ZsT[j].shape[-1]
            exponent = (ca.repmat(_dm(half_Zn[j]), P, 1) + ca.mtimes(zs.T, _dm(ZsT[j])) + float(log_s2[j, 0, 0])
                        - 0.5 * ca.repmat(ca.sum1(zs * zs).T, 1, n))
        out = ca.exp(ca.fmax(exponent, EXP_FLOOR))
    if fast.poly is not None:
        prod = None
        for w0, ZwT, _ in fast.poly:
            lin = float(w0[j, 0, 0]) + ca.mtimes(z.T, _dm(ZwT[j]))
            prod = lin if prod is None else prod * lin
        out = prod if out is None else out + prod
    return out


def _assemble(target, x: ca.MX, y: ca.MX) -> ca.MX:
    if isinstance(target, DeltaTarget):
        return x + y
    if isinstance(target, NextStateTarget):
        return y
    if isinstance(target, VelocityTarget):
        A, B = target.maps(np.zeros((1, target.nx)))  # row convention: x⁺ = x A + y B
        return ca.mtimes(ca.DM(A).T, x) + ca.mtimes(ca.DM(B).T, y)
    raise TypeError(f"no CasADi form for the target {type(target).__name__}")


def _targets(target, x: ca.MX, xn: ca.MX) -> ca.MX:
    if isinstance(target, DeltaTarget):
        return xn - x
    if isinstance(target, NextStateTarget):
        return xn
    if isinstance(target, VelocityTarget):
        return ca.vertcat(*[xn[i, :] - x[i, :] for i in target.vel_idx])
    raise TypeError(f"no CasADi form for the target {type(target).__name__}")


def gp_mean_function(model: GPDynamicsModel, *, name: str = "gp_mean", points: int = 1) -> ca.Function:
    """``F(x, u) -> x_next``: the posterior mean of ``model`` (fitted) as a CasADi function.

    With ``points = P`` the function takes P points at once, x (nx, P) and u (nu, P), one column
    each, and the cross-kernels of all of them are one matrix product per output: over an MPC
    horizon this is far fewer operations than P calls of the one-point function (and its
    Jacobian, which CasADi finds block-diagonal, as cheap).

    Raises:
        RuntimeError: the model is not fitted.
    """
    c = model.posterior
    if c is None:
        raise RuntimeError("the model is not fitted; call fit(X, U, X_next) first")
    check_int("points", points, low=1)
    fast = c.fast
    P = points
    x, u = ca.MX.sym("x", model.nx, P), ca.MX.sym("u", model.nu, P)
    z = _features(model, x, u)
    flip = None if fast.flip is None else _cols(fast.flip.reshape(-1), P)
    means = []
    for j in range(model.m):
        k = _cross(fast, j, z) if flip is None else 0.5 * (_cross(fast, j, z) - _cross(fast, j, z * flip))
        means.append(ca.mtimes(k, _dm(c.alpha[j])).T)
    y = ca.vertcat(*means) * _cols(c.sd.reshape(-1), P) + _cols(c.mu.reshape(-1), P)
    if model.prior is not None:
        F0 = model.prior.plant.discretize(model.prior.spec)
        y = y + _targets(model.target, x, F0(x, u) if P == 1 else F0.map(P)(x, u))
    return ca.Function(name, [x, u], [_assemble(model.target, x, y)], ["x", "u"], ["x_next"])
