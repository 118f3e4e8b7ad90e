"""controlkit.testing: systems with closed-form answers (and, later, user-facing checks)."""

from .doubles import DoubleIntegrator, DoubleIntegratorParams, ScalarLinear, ScalarLinearParams

__all__ = ["DoubleIntegrator", "DoubleIntegratorParams", "ScalarLinear", "ScalarLinearParams"]
