"""controlkit.estimators: state estimation for partially measured plants."""

from .base import Estimator
from .kalman import ExtendedKalmanFilter, LinearKalmanFilter, UnscentedKalmanFilter
from .kinematic import KinematicKalmanFilter
from .lowpass import DifferentiatingFilter
from .smoothing import rts_smooth, zero_phase_states

__all__ = [
    "DifferentiatingFilter",
    "Estimator",
    "ExtendedKalmanFilter",
    "KinematicKalmanFilter",
    "LinearKalmanFilter",
    "UnscentedKalmanFilter",
    "rts_smooth",
    "zero_phase_states",
]
