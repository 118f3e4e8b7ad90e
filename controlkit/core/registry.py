"""Plant registry: names -> plant classes, filled by entry points (group ``controlkit.plants``).

``controlkit`` never imports ``plants``; a package that ships plants declares them as entry points,
and users can add their own at run time with `register_plant`.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from .entry_points import installed
from .errors import unknown_name

__all__ = ["available_plants", "available_tasks", "load_plant", "make_plant", "make_task", "register_plant"]

ENTRY_POINT_GROUP = "controlkit.plants"
TASK_GROUP = "controlkit.tasks"
_runtime: dict[str, Callable[..., Any]] = {}


def register_plant(name: str, factory: Callable[..., Any]) -> None:
    """Register a plant class (or factory with ``from_variant``) under ``name`` for this process."""
    _runtime[name] = factory


def _entry_points() -> dict[str, Any]:
    return installed(ENTRY_POINT_GROUP)


def available_plants() -> list[str]:
    """Sorted names of every registered plant."""
    return sorted(set(_entry_points()) | set(_runtime))


def load_plant(name: str) -> Any:
    """The plant class registered under ``name``."""
    if name in _runtime:
        return _runtime[name]
    eps = _entry_points()
    if name not in eps:
        raise unknown_name("plant", name, available_plants())
    return eps[name].load()


def make_plant(name: str, variant: str | None = None, **param_changes: float) -> Any:
    """Instantiate a registered plant, optionally a named variant with changed parameters."""
    return load_plant(name).from_variant(variant, **param_changes)


def available_tasks() -> list[str]:
    """Sorted names of the registered task factories (``plant/task``)."""
    return sorted(installed(TASK_GROUP))


def make_task(name: str, **kwargs: Any) -> Any:
    """Build a registered task, e.g. ``make_task("qube/swing-up", dt=0.02)``."""
    eps = installed(TASK_GROUP)
    if name not in eps:
        raise unknown_name("task", name, sorted(eps))
    return eps[name].load()(**kwargs)
