"""A wall-clock budget for learning: a learner stops at its next checkpoint once the budget is spent.

A comparison cell runs a learner's ``fit`` inside ``wall_budget(seconds)``; the learner asks
`budget_spent` at its checkpoints (between trials, optimisation steps, episodes or environment
steps) and, when it is spent, stops, returns the controller it has at that moment and says so in
its `LearnReport` (``stopped = "wall budget"``). Nothing is killed: what was learned up to the
budget, and the learning curve so far, are kept and reported (status ``timed-out``).

Budgets nest; the innermost one that is spent counts. Outside any budget `budget_spent` is False.
"""

from __future__ import annotations

import contextvars
import math
import time
from collections.abc import Iterator
from contextlib import contextmanager

from .errors import ConfigError

__all__ = ["budget_left", "budget_spent", "wall_budget"]

_DEADLINES: contextvars.ContextVar[tuple[float, ...]] = contextvars.ContextVar("controlkit_deadlines", default=())


@contextmanager
def wall_budget(seconds: float | None) -> Iterator[None]:
    """Give the code inside ``seconds`` of wall-clock time (None: no budget)."""
    if seconds is None:
        yield
        return
    if isinstance(seconds, bool) or not isinstance(seconds, (int, float)) or not math.isfinite(seconds) \
            or seconds <= 0:
        raise ConfigError(f"a wall budget is a positive number of seconds, got {seconds!r}")
    token = _DEADLINES.set((*_DEADLINES.get(), time.monotonic() + float(seconds)))
    try:
        yield
    finally:
        _DEADLINES.reset(token)


def budget_left() -> float:
    """Seconds left of the tightest budget in force (``inf`` without one; negative once spent)."""
    d = _DEADLINES.get()
    return min(d) - time.monotonic() if d else math.inf


def budget_spent() -> bool:
    """True once the tightest budget in force is spent."""
    return budget_left() <= 0.0
