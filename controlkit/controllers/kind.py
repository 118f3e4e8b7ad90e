"""`ControllerKind`: a named way to build a controller (or learner) from a scenario.

Each controller module declares its kinds beside its controller: the name, the settings with one
default each (taken from the controller's config dataclass where it has one, `config_defaults`),
a ``check`` that says why the kind does not fit a scenario, and the factory.
`controlkit.controllers.registry` finds them by name.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..core.errors import ConfigError

__all__ = ["ControllerKind", "Factory", "config_defaults", "same_setting"]

Factory = Callable[[Any, Any, Any, np.random.Generator], Any]


def config_defaults(cls: type, *, flatten: tuple[str, ...] = (), exclude: tuple[str, ...] = ()) -> dict[str, Any]:
    """``{field: default}`` of a config dataclass: a kind's settings schema, with the config's own defaults.

    ``flatten``: fields holding a nested config dataclass whose fields become settings of their own
    (NMPC's ``ocp`` gives ``horizon``, ``terminal_weight`` ...); ``exclude``: fields that are not settings.
    """
    out: dict[str, Any] = {}
    for f in dataclasses.fields(cls):
        if f.name in exclude:
            continue
        default = f.default_factory() if f.default_factory is not dataclasses.MISSING else f.default
        if default is dataclasses.MISSING:
            raise ConfigError(f"{cls.__name__}.{f.name} has no default; a kind's settings need one")
        if f.name in flatten:
            out.update(config_defaults(type(default)))
        else:
            out[f.name] = default
    return out


def same_setting(a: Any, b: Any) -> bool:
    """Equal settings values (a TOML list equals the default tuple it spells)."""
    if isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)):
        return len(a) == len(b) and all(same_setting(x, y) for x, y in zip(a, b))
    try:
        return bool(a == b)
    except (TypeError, ValueError):  # arrays and the like: not a plain default
        return False


@dataclass(frozen=True)
class ControllerKind:
    """A named way to build a controller from a scenario.

    Attributes:
        name: Registry key.
        make: ``make(plant, sim, task, rng, **settings) -> Controller | Learner``.
        defaults: Accepted settings and their defaults (an unknown key is an error).
        check: ``check(plant, sim, task, settings) -> reason | None``: why it cannot run there.
        learner: Whether it makes a `Learner` (fit on the simulator first).
        description: One line.
        later: Settings added after results were stored, whose default is the behaviour from before
            they existed: left out of a result's identity (`identity`) while at their default, so a
            store's finished cells stay valid; set to another value, they are part of it. A later
            setting's default is the old behaviour for good: to change it, drop the setting from
            ``later`` (every stored cell of the kind is then another cell, as it should be).
        resolve: ``resolve(settings) -> mapping``: what the settings stand for beyond their own values
            (a preset's contents), part of the identity as ``resolved``, so that results of a preset
            whose contents changed are not taken for results of the new contents.
    """

    name: str
    make: Callable[..., Any]
    defaults: Mapping[str, Any] = field(default_factory=dict)
    check: Callable[[Any, Any, Any, Mapping[str, Any]], str | None] = lambda plant, sim, task, s: None
    learner: bool = False
    description: str = ""
    later: tuple[str, ...] = ()
    resolve: Callable[[Mapping[str, Any]], Mapping[str, Any]] | None = None

    def __post_init__(self) -> None:
        unknown = sorted(set(self.later) - set(self.defaults))
        if unknown:
            raise ConfigError(f"controller kind {self.name!r}: later settings {unknown} are not among its settings")

    def settings(self, given: Mapping[str, Any] | None = None) -> dict[str, Any]:
        """The defaults updated with ``given``; unknown keys raise `ConfigError` listing the valid ones."""
        given = dict(given or {})
        bad = sorted(set(given) - set(self.defaults))
        if bad:
            raise ConfigError(f"controller kind {self.name!r}: unknown setting(s) {bad}; "
                              f"expected some of {sorted(self.defaults) or '(none)'}")
        return {**self.defaults, **given}

    def identity(self, given: Mapping[str, Any] | None = None) -> dict[str, Any]:
        """What identifies a result of these settings: `settings` without the ``later`` ones at their default."""
        s = self.settings(given)
        out = {k: v for k, v in s.items() if not (k in self.later and same_setting(v, self.defaults[k]))}
        if self.resolve is not None:
            out["resolved"] = dict(self.resolve(s))
        return out

    def build(self, settings: Mapping[str, Any] | None = None) -> Factory:
        """The factory ``(plant, sim, task, rng) -> Controller | Learner`` with these settings."""
        s = self.settings(settings)

        def factory(plant: Any, sim: Any, task: Any, rng: np.random.Generator) -> Any:
            return self.make(plant, sim, task, rng, **s)

        factory.check = lambda plant, sim, task: self.check(plant, sim, task, s)  # type: ignore[attr-defined]
        factory.learner = self.learner  # type: ignore[attr-defined]
        return factory
