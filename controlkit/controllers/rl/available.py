"""Whether the ``rl`` extra is installed, and the algorithms it provides (no import of the extra itself)."""

from __future__ import annotations

__all__ = ["ALGORITHMS", "rl_available"]

ALGORITHMS = ("ppo", "trpo", "sac")


def rl_available() -> str | None:
    """None when the ``rl`` extra is installed, else why not (a one-line reason)."""
    try:
        import gymnasium  # noqa: F401
        import sb3_contrib  # noqa: F401
        import stable_baselines3  # noqa: F401
    except ImportError as e:
        return f"needs the rl extra (pip install -e \".[rl]\"): {e.name} is not installed"
    return None
