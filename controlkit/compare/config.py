"""Comparison configs in TOML: scenarios and controllers by registry name, with their settings.

.. code-block:: toml

    seeds = "0..4"                       # a count (5), a list ([0, 3, 7]) or a range "A..B" (inclusive)
    metrics = ["success", "total_cost"]  # optional; default: every registered metric
    order = "controllers"                # optional: the cells of the first controller run first

    scenarios = ["qube/balance"]         # registered names ...

    [[scenario]]                         # ... or tables: a registered base with changes, or a new one
    base = "mcpilco-cartpole/balance"
    name = "mcpilco-cartpole/balance-heavy-pole"
    plant_changes = { pole_mass = 0.75 }

    [[controller]]
    name = "lqr"                         # label; kind defaults to the name
    scenarios = ["qube/balance"]         # optional: only these scenarios
    settings = { r = 0.5 }
    seeds = "100..104"                   # optional: only these seeds (default: the comparison's)
    wall_budget_s = 1800                 # optional, learners: stop at the next checkpoint after 30 min

Everything is checked (unknown keys and names are listed with the valid ones) before a cell runs.
"""

from __future__ import annotations

import os
import re
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

from ..core.errors import ConfigError
from ..core.scenario import Scenario, load_scenario, scenario_from_dict
from .cells import ControllerSpec, seeds_from

__all__ = ["CompareConfig", "default_config_text", "load_config", "parse_config", "parse_seeds"]

_TOP = {"seeds", "metrics", "scenarios", "scenario", "controller", "controllers", "title", "order"}
_CONTROLLER_KEYS = {"name", "kind", "settings", "scenarios", "seeds", "wall_budget_s"}


@dataclass(frozen=True)
class CompareConfig:
    """A parsed config: what `compare` takes."""

    scenarios: list[Scenario]
    controllers: list[ControllerSpec]
    seeds: list[int]
    metrics: list[str] | None
    title: str = "controlkit comparison"
    order: str = "scenarios"


def parse_seeds(value: Any) -> list[int]:
    """``5`` -> 0..4; ``[0, 3]``; ``"0..9"`` (inclusive); ``"3"`` -> [3]."""
    if isinstance(value, str):
        m = re.fullmatch(r"\s*(\d+)\s*(?:\.\.\s*(\d+)\s*)?", value)
        if not m:
            raise ConfigError(f"seeds must look like 5, [0, 1, 2] or '0..9', got {value!r}")
        a, b = int(m.group(1)), int(m.group(2) if m.group(2) is not None else m.group(1))
        if b < a:
            raise ConfigError(f"seed range {value!r} is empty (end before start)")
        return list(range(a, b + 1))
    if isinstance(value, list):
        return seeds_from(value)
    if isinstance(value, int) and not isinstance(value, bool):
        return seeds_from(value)
    raise ConfigError(f"seeds must be a count, a list or 'A..B', got {type(value).__name__}")


def _scenario(entry: Any, where: str) -> Scenario:
    if isinstance(entry, str):
        return load_scenario(entry)
    if not isinstance(entry, Mapping):
        raise ConfigError(f"{where}: a scenario is a registered name or a table, got {type(entry).__name__}")
    d = dict(entry)
    base = d.pop("base", None)
    if base is not None and not isinstance(base, str):
        raise ConfigError(f"{where}: base must be a scenario name")
    if base is None and set(d) == {"name"}:
        return load_scenario(d["name"])
    return scenario_from_dict(d, base=load_scenario(base) if base else None)


def _controller(entry: Any, where: str) -> ControllerSpec:
    if isinstance(entry, str):
        spec = ControllerSpec(name=entry)
        spec.check_settings()
        return spec
    if not isinstance(entry, Mapping):
        raise ConfigError(f"{where}: a controller is a kind name or a table, got {type(entry).__name__}")
    bad = sorted(set(entry) - _CONTROLLER_KEYS)
    if bad:
        raise ConfigError(f"{where}: unknown key(s) {bad}; expected some of {sorted(_CONTROLLER_KEYS)}")
    if "name" not in entry or not isinstance(entry["name"], str):
        raise ConfigError(f"{where}: needs a name (a string)")
    settings = entry.get("settings", {})
    if not isinstance(settings, Mapping):
        raise ConfigError(f"{where}: settings must be a table")
    scn = entry.get("scenarios")
    if scn is not None and (not isinstance(scn, list) or not all(isinstance(s, str) for s in scn)):
        raise ConfigError(f"{where}: scenarios must be a list of scenario names")
    kind = entry.get("kind")
    if kind is not None and not isinstance(kind, str):
        raise ConfigError(f"{where}: kind must be a string")
    try:
        seeds = parse_seeds(entry["seeds"]) if "seeds" in entry else None
    except ConfigError as exc:
        raise ConfigError(f"{where}: {exc}") from None
    budget = entry.get("wall_budget_s")
    if budget is not None and (isinstance(budget, bool) or not isinstance(budget, (int, float))):
        raise ConfigError(f"{where}: wall_budget_s must be a number of seconds, got {budget!r}")
    spec = ControllerSpec(name=entry["name"], kind=kind, settings=dict(settings),
                          scenarios=tuple(scn) if scn is not None else None,
                          seeds=tuple(seeds) if seeds is not None else None, wall_budget_s=budget)
    spec.check_settings()
    return spec


def parse_config(data: Mapping[str, Any], *, source: str = "config") -> CompareConfig:
    """Check a config's tables (already parsed from TOML) and build its scenarios and controllers.

    Raises:
        ConfigError / UnknownNameError: naming the entry and listing the valid keys or names.
    """
    bad = sorted(set(data) - _TOP)
    if bad:
        raise ConfigError(f"{source}: unknown key(s) {bad}; expected some of {sorted(_TOP)}")
    scen_entries = list(data.get("scenarios", [])) + list(data.get("scenario", []))
    ctl_entries = list(data.get("controllers", [])) + list(data.get("controller", []))
    if not scen_entries:
        raise ConfigError(f"{source}: no scenarios (add scenarios = [...] or [[scenario]] tables)")
    if not ctl_entries:
        raise ConfigError(f"{source}: no controllers (add controllers = [...] or [[controller]] tables)")
    scenarios = [_scenario(e, f"{source}: scenario {i + 1}") for i, e in enumerate(scen_entries)]
    controllers = [_controller(e, f"{source}: controller {i + 1}") for i, e in enumerate(ctl_entries)]
    seeds = parse_seeds(data.get("seeds", 5))
    metrics = data.get("metrics")
    if metrics is not None and (not isinstance(metrics, list) or not all(isinstance(m, str) for m in metrics)):
        raise ConfigError(f"{source}: metrics must be a list of metric names")
    title = data.get("title", "controlkit comparison")
    if not isinstance(title, str):
        raise ConfigError(f"{source}: title must be a string")
    order = data.get("order", "scenarios")
    if order not in ("scenarios", "controllers"):
        raise ConfigError(f"{source}: order must be 'scenarios' or 'controllers' (the order cells run in), "
                          f"got {order!r}")
    return CompareConfig(scenarios, controllers, seeds, metrics, title, order)


def load_config(path: str | os.PathLike[str] | None = None) -> CompareConfig:
    """Read a TOML config (None: the embedded default comparison)."""
    if path is None:
        return parse_config(tomllib.loads(default_config_text()), source="default config")
    p = Path(path)
    try:
        text = p.read_text()
    except OSError as exc:
        raise ConfigError(f"cannot read config {p}: {exc.strerror}") from None
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{p} is not UTF-8 text (byte {exc.start}); a TOML config is UTF-8") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{p} is not valid TOML: {exc}") from None
    return parse_config(data, source=str(p))


def default_config_text() -> str:
    """The embedded default comparison (``controlkit/compare/configs/default.toml``)."""
    return resources.files("controlkit.compare").joinpath("configs/default.toml").read_text()
