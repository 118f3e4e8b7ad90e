"""Checked conversion from durations to step counts."""

from __future__ import annotations

from .errors import ConfigError, check_positive

__all__ = ["n_steps"]


def n_steps(duration: float, dt: float, *, tol: float = 1e-9) -> int:
    """Number of ``dt`` steps in ``duration``, refusing durations that are not a whole multiple.

    ``int(0.7 / 0.1)`` is 6; ``n_steps(0.7, 0.1)`` is 7.

    Args:
        duration: Length of the horizon [s], > 0.
        dt: Step length [s], > 0.
        tol: Relative tolerance on ``duration / dt`` being an integer.

    Returns:
        The integer number of steps, >= 1.

    Raises:
        ConfigError: non-positive arguments, or a duration that is not a whole number of steps.
    """
    check_positive("duration", duration)
    check_positive("dt", dt)
    ratio = duration / dt
    n = round(ratio)
    if n < 1 or abs(ratio - n) > tol * max(1.0, ratio):
        raise ConfigError(
            f"duration={duration} s is not a whole number of dt={dt} s steps "
            f"(duration/dt = {ratio!r}); choose a duration that is a multiple of dt"
        )
    return int(n)
