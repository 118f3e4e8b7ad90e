"""Sampling MPC: derivative-free sequence optimisers on batched torch prediction models.

Optimisers: random shooting, CEM, MPPI, ABC, cannon. Models: the CasADi plant, an NN ensemble, a GP.
"""

from .mpc import SamplingMPC
from .optimizers import (
           ABC,
           CEM,
           MPPI,
           OPTIMIZERS,
           Cannon,
           OptimResult,
           RandomShooting,
           SequenceOptimizer,
           make_optimizer,
)
from .predict import EnsemblePredictor, MeanPredictor, PlantPredictor, Predictor, make_predictor, sequence_costs

__all__ = ["ABC", "CEM", "MPPI", "OPTIMIZERS", "Cannon", "EnsemblePredictor", "MeanPredictor", "OptimResult",
           "PlantPredictor", "Predictor", "RandomShooting", "SamplingMPC", "SequenceOptimizer", "make_optimizer",
           "make_predictor", "sequence_costs"]
