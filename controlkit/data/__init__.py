"""controlkit.data: transitions from trajectories, features and targets for learned models."""

from .dataset import TransitionDataset
from .features import AngleFeatures, DeltaTarget, NextStateTarget, Target, VelocityTarget

__all__ = ["AngleFeatures", "DeltaTarget", "NextStateTarget", "Target", "TransitionDataset", "VelocityTarget"]
