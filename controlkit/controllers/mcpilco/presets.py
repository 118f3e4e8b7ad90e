"""MC-PILCO's presets as data: ``presets.toml`` (package data) read into `MCPilcoPreset` objects.

A preset is a registered scenario and MC-PILCO's settings for it, plus one typed layer of what the
`fast` schedule changes for it (`ScheduleChanges`), applied by `apply_schedule_changes`.
"""

from __future__ import annotations

import dataclasses
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from importlib import resources
from typing import Any

from ...core.errors import ConfigError
from ...core.scenario import Scenario, load_scenario
from ...core.success import SuccessCriterion
from ...models.gp_config import GPConfig, SODConfig
from ...models.kernels import KernelConfig
from ...policies.rbf import RBFPolicyConfig
from .config import MCPilcoConfig, PMSConfig, PolicyOptConfig

__all__ = ["MCPilcoPreset", "ScheduleChanges", "apply_schedule_changes", "load_presets"]


@dataclass(frozen=True)
class ScheduleChanges:
    """Fields a schedule sets otherwise for one preset, per config they belong to.

    Attributes:
        policy_opt: `PolicyOptConfig` fields, every trial.
        later_policy_opt: `PolicyOptConfig` fields from the second trial on (after ``policy_opt``).
        gp: `GPConfig` fields.
        policy: `RBFPolicyConfig` fields.
        config: `MCPilcoConfig`'s own fields (``keep_previous``, say; not its sections above).
    """

    policy_opt: Mapping[str, Any] = field(default_factory=dict)
    later_policy_opt: Mapping[str, Any] = field(default_factory=dict)
    gp: Mapping[str, Any] = field(default_factory=dict)
    policy: Mapping[str, Any] = field(default_factory=dict)
    config: Mapping[str, Any] = field(default_factory=dict)


def apply_schedule_changes(cfg: MCPilcoConfig, changes: ScheduleChanges) -> MCPilcoConfig:
    """``cfg`` with a preset's schedule changes applied (each field checked by its config class)."""
    if changes.policy_opt:
        first = cfg.first_policy_opt
        cfg = dataclasses.replace(cfg, policy_opt=dataclasses.replace(cfg.policy_opt, **changes.policy_opt),
                                  first_policy_opt=None if first is None
                                  else dataclasses.replace(first, **changes.policy_opt))
    if changes.later_policy_opt:
        cfg = dataclasses.replace(cfg, policy_opt=dataclasses.replace(cfg.policy_opt, **changes.later_policy_opt))
    if changes.gp:
        cfg = dataclasses.replace(cfg, gp=dataclasses.replace(cfg.gp, **changes.gp))
    if changes.policy:
        cfg = dataclasses.replace(cfg, policy=dataclasses.replace(cfg.policy, **changes.policy))
    if changes.config:
        nested = sorted(set(changes.config) & set(_SECTIONS))
        unknown = sorted(set(changes.config) - {f.name for f in dataclasses.fields(MCPilcoConfig)})
        if nested or unknown:
            raise ConfigError(f"a schedule's config changes MCPilcoConfig's own fields: {nested or unknown} "
                              + ("are sections of their own" if nested else "are not MCPilcoConfig fields"))
        cfg = dataclasses.replace(cfg, **changes.config)
    return cfg


@dataclass(frozen=True, kw_only=True)
class MCPilcoPreset:
    """One runnable MC-PILCO preset: a registered scenario and MC-PILCO's settings for it.

    Attributes:
        name: Preset name (``controlkit mcpilco NAME``).
        scenario: The registered scenario it runs on (plant, simulation, sensors, task, success rule).
        config: MC-PILCO's configuration (the paper's schedule).
        prior_changes: Parameter changes of the deliberately wrong nominal plant of ``--prior``.
        fast: What the `fast` schedule sets otherwise for this preset.
        description: One line.
    """

    name: str
    scenario: str
    config: MCPilcoConfig
    prior_changes: dict[str, float] | None = None
    fast: ScheduleChanges = field(default_factory=ScheduleChanges)
    description: str = ""

    @property
    def settings(self) -> Scenario:
        """The registered scenario (`controlkit.core.Scenario`)."""
        return load_scenario(self.scenario)

    @property
    def success(self) -> SuccessCriterion:
        """The scenario's success rule."""
        return self.settings.success


def _tuples(v: Any) -> Any:
    """TOML arrays as tuples, nested (the configs' pairs and sequences are tuples)."""
    return tuple(_tuples(x) for x in v) if isinstance(v, list) else v


def _section(key: str, table: Mapping[str, Any]) -> Any:
    t = {k: _tuples(v) for k, v in table.items()}
    if key == "policy":
        return RBFPolicyConfig(**t)
    if key == "gp":
        if "kernel" in t:
            t["kernel"] = KernelConfig(**t["kernel"])
        if "sod" in t:
            t["sod"] = SODConfig(**t["sod"])
        return GPConfig(**t)
    if key == "pms":
        return PMSConfig(**t)
    return PolicyOptConfig(**t)


_SECTIONS = ("policy", "gp", "policy_opt", "first_policy_opt", "pms")
_PRESET_KEYS = {"scenario", "description", "base", "prior_changes", "fast"}


def _config(name: str, table: Mapping[str, Any]) -> MCPilcoConfig:
    kw: dict[str, Any] = {}
    for k, v in table.items():
        if k in _SECTIONS:
            kw[k] = None if v is False else _section(k, v)
        else:
            kw[k] = _tuples(v)
    try:
        return MCPilcoConfig(**kw)
    except TypeError as exc:
        raise ConfigError(f"MC-PILCO preset {name!r}: {exc}") from None


def parse_presets(data: Mapping[str, Any]) -> dict[str, MCPilcoPreset]:
    """Presets from the tables of a presets file (``[base.*]`` and ``[preset.*]``)."""
    bases = data.get("base", {})
    out: dict[str, MCPilcoPreset] = {}
    for name, t in data.get("preset", {}).items():
        t = dict(t)
        base = t.get("base")
        if base is not None and base not in bases:
            raise ConfigError(f"MC-PILCO preset {name!r}: unknown base {base!r}; the file has {sorted(bases)}")
        settings = {**(bases[base] if base else {}), **{k: v for k, v in t.items() if k not in _PRESET_KEYS}}
        fast = t.get("fast", {})
        bad = sorted(set(fast) - {f.name for f in dataclasses.fields(ScheduleChanges)})
        if bad:
            raise ConfigError(f"MC-PILCO preset {name!r}: unknown fast section(s) {bad}")
        fast = {k: {kk: _tuples(vv) for kk, vv in v.items()} for k, v in fast.items()}
        out[name] = MCPilcoPreset(name=name, scenario=t["scenario"], config=_config(name, settings),
                                  prior_changes=dict(t["prior_changes"]) if "prior_changes" in t else None,
                                  fast=ScheduleChanges(**fast), description=t.get("description", ""))
    return out


def load_presets() -> dict[str, MCPilcoPreset]:
    """The shipped presets (``controlkit/controllers/mcpilco/presets.toml``), in the file's order."""
    text = resources.files("controlkit.controllers.mcpilco").joinpath("presets.toml").read_text()
    return parse_presets(tomllib.loads(text))
