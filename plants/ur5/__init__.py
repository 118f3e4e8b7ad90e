"""The UR5 arm on MuJoCo (MJCF written by the project from the reference tables)."""

from .ur5 import UR5, reference_trajectory, tracking_cost, tracking_rmse, tracking_task

__all__ = ["UR5", "reference_trajectory", "tracking_cost", "tracking_rmse", "tracking_task"]
