"""The comparison configs shipped in configs/: each parses and plans (every setting and pairing checked)."""

from pathlib import Path

import pytest

from controlkit.compare import plan
from controlkit.compare.config import load_config

CONFIGS = sorted((Path(__file__).resolve().parent.parent / "configs").glob("*.toml"))


def test_there_are_configs():
    assert {p.name for p in CONFIGS} >= {"full.toml", "learned.toml"}


@pytest.mark.parametrize("path", CONFIGS, ids=lambda p: p.name)
def test_a_shipped_config_plans(path):
    cfg = load_config(path)
    cells = plan(cfg.scenarios, cfg.controllers, cfg.seeds, metrics=cfg.metrics)
    assert cells
    ran = {c.controller.name for c in cells}  # every controller has at least one scenario it runs on
    assert ran == {c.name for c in cfg.controllers}
