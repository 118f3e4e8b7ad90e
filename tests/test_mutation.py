"""Mutation testing as a check (slow: minutes per module; `python benchmarks/mutation.py` runs it)."""

import sys
from pathlib import Path

import pytest

pytest.importorskip("mutmut")


@pytest.mark.slow
@pytest.mark.parametrize("module", ["controlkit.compare.stats"])
def test_the_tests_catch_at_least_80_percent_of_the_mutants(module):
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "benchmarks"))
    import mutation

    score = mutation.main(["--only", module])[module]["score"]
    assert score >= 0.8, f"{module}: {score:.0%} of the mutants caught"
