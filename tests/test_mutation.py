"""Mutation testing as a check (slow: minutes per module; `python benchmarks/mutation.py` runs it)."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("mutmut")
ROOT = Path(__file__).resolve().parent.parent


@pytest.mark.slow
@pytest.mark.parametrize("module", ["controlkit.compare.stats", "controlkit.estimators.kalman",
                                    "controlkit.models.gp_casadi"])
def test_the_tests_catch_at_least_80_percent_of_the_mutants(module, tmp_path):
    out = tmp_path / "mutation.json"
    subprocess.run([sys.executable, str(ROOT / "benchmarks" / "mutation.py"), "--only", module, "--json", str(out)],
                   cwd=ROOT, check=True, capture_output=True)
    row = next(r for r in json.loads(out.read_text())["rows"] if r["module"] == module)
    assert row["score"] >= 0.8, f"{module}: {row['score']:.0%} of the mutants caught"
