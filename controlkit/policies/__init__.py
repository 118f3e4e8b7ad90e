"""controlkit.policies: parametric torch policies and exploration policies."""

from .exploration import PDReference, SumOfSinusoids, UniformRandom
from .rbf import LinearPolicy, RBFPolicy, RBFPolicyConfig, TanhSquash

__all__ = ["LinearPolicy", "PDReference", "RBFPolicy", "RBFPolicyConfig", "SumOfSinusoids", "TanhSquash",
           "UniformRandom"]
