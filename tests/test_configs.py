"""The comparison configs shipped in configs/: each parses and plans (every setting and pairing checked)."""

from pathlib import Path

import pytest

from controlkit.compare import plan
from controlkit.compare.config import load_config
from controlkit.controllers.rl import ALGORITHMS, rl_available
from controlkit.core.errors import ConfigError

CONFIGS = sorted((Path(__file__).resolve().parent.parent / "configs").glob("*.toml"))
RL_KINDS = set(ALGORITHMS)


def test_there_are_configs():
    assert {p.name for p in CONFIGS} >= {"full.toml", "learned.toml"}


@pytest.mark.parametrize("path", CONFIGS, ids=lambda p: p.name)
def test_a_shipped_config_plans(path):
    cfg = load_config(path)
    ctls = cfg.controllers
    if rl_available() is not None:  # without the rl extra PPO/TRPO are refused by name, the rest must plan
        rl = [c for c in ctls if (c.kind or c.name) in RL_KINDS]
        ctls = [c for c in ctls if (c.kind or c.name) not in RL_KINDS]
        if rl:
            with pytest.raises(ConfigError, match="needs the rl extra"):
                plan(cfg.scenarios, rl, cfg.seeds, metrics=cfg.metrics)
    cells = plan(cfg.scenarios, ctls, cfg.seeds, metrics=cfg.metrics)
    assert cells
    ran = {c.controller.name for c in cells}  # every controller has at least one scenario it runs on
    assert ran == {c.name for c in ctls}
