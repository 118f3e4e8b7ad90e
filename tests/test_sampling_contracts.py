"""What every sampling optimiser promises: settings named when refused and accepted at their bounds, the
warm start kept on a flat objective, the same result from the same generator under either torch
default dtype, the box's middle as the default plan, MPPI's weights unchanged by a cost offset."""

import math

import numpy as np
import pytest
import torch

from controlkit.controllers.sampling import OPTIMIZERS, make_optimizer
from controlkit.controllers.sampling.optimizers import MPPI

H = 3
LOW, HIGH = [-1.0, 0.0], [2.0, 0.5]
CASES = {"random": {}, "cem": {"iterations": 3}, "mppi": {"iterations": 2}, "mppi-filtered": {"beta": 0.6},
         "mppi-best": {"iterations": 2, "select": "best"}, "abc": {"n_sources": 7, "limit": 2},
         "cannon": {"restarts": 3}}


def _make(case, budget=120):
    return make_optimizer(case.split("-")[0], H, LOW, HIGH, budget=budget, **CASES[case])


def _bowl(U):
    c = torch.tensor([0.3, 0.2], dtype=torch.float64)
    return ((U - c) ** 2).sum((1, 2)) + 0.5 * (U[:, 1:, 0] * U[:, :-1, 1]).sum(1)


@pytest.mark.parametrize(("name", "bad", "setting"), [
    ("random", {"horizon": 0}, "horizon"), ("random", {"budget": 1}, "budget"),
    ("cem", {"iterations": 0}, "iterations"),
    ("cem", {"init_std": 0.0}, "init_std"), ("mppi", {"iterations": 0}, "iterations"),
    ("mppi", {"noise_std": 0.0}, "noise_std"), ("mppi", {"temperature": -1.0}, "temperature"),
    ("abc", {"n_sources": 1}, "n_sources"), ("abc", {"limit": 0}, "limit"), ("cannon", {"restarts": 0}, "restarts"),
    ("cannon", {"tol": 0.0}, "tol")])
def test_a_refused_setting_is_named_first(name, bad, setting):
    kw = {"horizon": H, "budget": 200, **bad}
    with pytest.raises(Exception, match=rf"^{setting} must be"):
        make_optimizer(name, kw.pop("horizon"), LOW, HIGH, **kw)


@pytest.mark.parametrize(("name", "ok"), [
    ("random", {"budget": 2}), ("cem", {"budget": 2, "iterations": 1}), ("cem", {"budget": 4, "iterations": 2}),
    ("cem", {"elite_frac": 1.0}), ("mppi", {"budget": 5, "iterations": 2}),
    ("mppi", {"budget": 4, "iterations": 2, "select": "best"}), ("abc", {"budget": 2, "n_sources": 2}),
    ("cannon", {"budget": 3, "restarts": 1})])
def test_the_smallest_accepted_settings_run(name, ok):
    kw = {"budget": 200, **ok}
    res = make_optimizer(name, H, LOW, HIGH, **kw).minimize(_bowl, None, torch.Generator().manual_seed(0))
    assert res.n_evals == kw["budget"] and math.isfinite(res.cost)


def test_the_default_budget_and_the_bee_colonys_default_limit():
    for name, cls in OPTIMIZERS.items():
        assert make_optimizer(name, H, LOW, HIGH).budget == cls(H, LOW, HIGH).budget == 1000
    # Karaboga's SN · D / 2 (D = H · nu), at least 1, at most 20
    assert make_optimizer("abc", 3, LOW, HIGH, n_sources=2).limit == 6
    assert make_optimizer("abc", 1, [-1.0], [1.0], n_sources=2).limit == 1
    assert make_optimizer("abc", 1, [-1.0], [1.0], n_sources=3).limit == 1
    assert make_optimizer("abc", 5, LOW, HIGH, n_sources=100).limit == 20


@pytest.mark.parametrize("case", sorted(set(CASES) - {"mppi", "mppi-filtered"}))
def test_a_flat_objective_keeps_the_warm_start(case):
    """Nothing is better than the warm start: it is what is returned (MPPI's mean averages instead)."""
    init = torch.tensor([[1.5, 0.1], [-0.5, 0.4], [0.0, 0.25]], dtype=torch.float64)
    res = _make(case).minimize(lambda U: torch.zeros(U.shape[0], dtype=torch.float64), init,
                               torch.Generator().manual_seed(1))
    assert torch.equal(res.U, init) and res.cost == 0.0


@pytest.mark.parametrize("case", sorted(CASES))
def test_the_same_generator_gives_the_same_search_and_another_one_another(case):
    runs = []
    for seed in (5, 5, 6):
        seen = []
        res = _make(case).minimize(lambda U: (seen.append(U.clone()), _bowl(U))[1], None,
                                   torch.Generator().manual_seed(seed))
        runs.append((res, torch.cat(seen)))
    (a, ta), (b, tb), (_, tc) = runs
    assert torch.equal(ta, tb) and torch.equal(a.U, b.U) and a.cost == b.cost
    assert not torch.equal(ta, tc)


@pytest.fixture
def float32_default():
    old = torch.get_default_dtype()
    torch.set_default_dtype(torch.float32)
    yield
    torch.set_default_dtype(old)


@pytest.mark.parametrize("case", sorted(CASES))
def test_the_search_is_in_float64_whatever_torchs_default_dtype(case):
    """A warm start given as a list, and every random draw, are float64 under torch's float32 default too."""
    init = [[0.1, 0.3], [1.7, 0.2], [-0.3, 0.1]]  # not representable in float32
    old = torch.get_default_dtype()
    torch.set_default_dtype(torch.float64)
    try:
        ref = _make(case).minimize(_bowl, init, torch.Generator().manual_seed(7))
        torch.set_default_dtype(torch.float32)
        got = _make(case).minimize(_bowl, init, torch.Generator().manual_seed(7))
    finally:
        torch.set_default_dtype(old)
    assert got.U.dtype == torch.float64 and torch.equal(got.U, ref.U) and got.cost == ref.cost


def test_the_default_plan_is_the_middle_of_the_box_and_bad_plans_and_objectives_are_named():
    opt = make_optimizer("random", H, LOW, HIGH, budget=10)
    np.testing.assert_array_equal(opt.initial_plan(None).numpy(), [[0.5, 0.25]] * H)
    with pytest.raises(Exception, match=r"^init \(the warm-start sequence\) holds NaN/inf$"):
        opt.initial_plan(torch.full((H, 2), math.nan, dtype=torch.float64))
    with pytest.raises(Exception, match=r"^the objective returned \(10, 1\), expected \(10,\)$"):
        opt.minimize(lambda U: torch.zeros(U.shape[0], 1, dtype=torch.float64), None, torch.Generator())


def test_mppi_weights_are_unchanged_by_a_cost_offset():
    """exp(-(J - J_min) / λ): an offset of the costs, however large, changes no weight."""
    opt = MPPI(H, LOW, HIGH, temperature=0.05)
    J = torch.tensor([0.3, 0.1, 0.7, math.inf, 0.2], dtype=torch.float64)
    w = opt.weights(J)
    assert w[3] == 0 and float(w.sum()) == pytest.approx(1.0) and int(torch.argmax(w)) == 1
    for offset in (1e6, -1e6):
        torch.testing.assert_close(opt.weights(J + offset), w, rtol=1e-6, atol=0)  # J + 1e6 rounds at 1e-10


def _traced(opt, objective, seed=3):
    seen = []
    res = opt.minimize(lambda U: (seen.append(U.clone()), objective(U))[1], None, torch.Generator().manual_seed(seed))
    return res, torch.cat(seen)


@pytest.mark.parametrize("case", sorted(CASES))
def test_integer_bounds_search_as_their_float_values_do(case):
    name = case.split("-")[0]
    a, ta = _traced(make_optimizer(name, H, [-1, 0], [2, 1], budget=120, **CASES[case]), _bowl)
    b, tb = _traced(make_optimizer(name, H, [-1.0, 0.0], [2.0, 1.0], budget=120, **CASES[case]), _bowl)
    assert torch.equal(ta, tb) and torch.equal(a.U, b.U) and a.cost == b.cost


@pytest.mark.parametrize("case", sorted(CASES))
def test_a_float32_objective_is_ranked_and_weighted_in_float64(case):
    """Costs are made float64 before anything is computed from them: a float32 objective searches as its
    values (exactly representable in float64) do."""
    a, ta = _traced(_make(case), lambda U: _bowl(U).to(torch.float32))
    b, tb = _traced(_make(case), lambda U: _bowl(U).to(torch.float32).to(torch.float64))
    assert torch.equal(ta, tb) and torch.equal(a.U, b.U) and a.cost == b.cost
