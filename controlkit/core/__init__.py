"""controlkit.core: the shared vocabulary (numpy and casadi only; no torch, no matplotlib)."""

from .costs import (
    CosineHeightReward,
    ExpQuadraticReward,
    QuadraticCost,
    RewardAsCost,
    SaturatingCost,
    SaturatingTrackingCost,
    StageFunction,
    swing_up_cost,
)
from .errors import (
    ConfigError,
    DivergenceError,
    NonFiniteError,
    ShapeError,
    SolverError,
    UnknownNameError,
)
from .measurement import MeasurementModel
from .plant import SCHEMES, DiscretizationSpec, Params, SymbolicPlant
from .registry import available_plants, available_tasks, load_plant, make_plant, make_task, register_plant
from .signals import Signal, SignalSpec
from .task import Constraints, FixedState, GaussianState, InitialStateDistribution, MixtureState, Task, UniformState
from .timegrid import n_steps
from .trajectory import Trajectory

__all__ = [
    "SCHEMES",
    "ConfigError",
    "Constraints",
    "CosineHeightReward",
    "DiscretizationSpec",
    "DivergenceError",
    "ExpQuadraticReward",
    "FixedState",
    "GaussianState",
    "InitialStateDistribution",
    "MeasurementModel",
    "MixtureState",
    "NonFiniteError",
    "Params",
    "QuadraticCost",
    "RewardAsCost",
    "SaturatingCost",
    "SaturatingTrackingCost",
    "ShapeError",
    "Signal",
    "SignalSpec",
    "SolverError",
    "StageFunction",
    "SymbolicPlant",
    "Task",
    "Trajectory",
    "UniformState",
    "UnknownNameError",
    "available_plants",
    "available_tasks",
    "load_plant",
    "make_plant",
    "make_task",
    "n_steps",
    "register_plant",
    "swing_up_cost",
]
