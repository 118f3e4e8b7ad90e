"""controlkit: model-based controllers built, learned and compared on the same plants.

The top level re-exports the torch-free core (plants are passed in; see the ``plants`` package):

>>> from controlkit import Simulator, Task, rollout

Learned models, policies and MC-PILCO live in ``controlkit.models``, ``controlkit.policies`` and
``controlkit.controllers.mcpilco`` (they import torch); estimators in ``controlkit.estimators``.
"""

from .core import (
    Constraints,
    DiscretizationSpec,
    FixedState,
    GaussianState,
    MeasurementModel,
    MixtureState,
    SymbolicPlant,
    Task,
    Trajectory,
    UniformState,
    make_plant,
    make_task,
    n_steps,
)
from .rollout import rollout
from .sim import Simulator

__version__ = "0.1.0"

__all__ = [
    "Constraints",
    "DiscretizationSpec",
    "FixedState",
    "GaussianState",
    "MeasurementModel",
    "MixtureState",
    "Simulator",
    "SymbolicPlant",
    "Task",
    "Trajectory",
    "UniformState",
    "__version__",
    "make_plant",
    "make_task",
    "n_steps",
    "rollout",
]
