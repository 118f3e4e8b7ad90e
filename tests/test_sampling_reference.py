"""The bee colony and the cannon search against plain per-source / per-cannon loop implementations.

Each reference below is written from the algorithm's description (`ABC`'s and `Cannon`'s
docstrings: Karaboga's employed, onlooker and scout phases in batches; the report's bisection per
coordinate), one source or cannon at a time, and draws its random numbers in the same calls as the
vectorised code, so that both must evaluate exactly the same sequences in the same order and return
the same one. Tolerances on a quadratic's minimum leave room for a changed step; this does not.
"""

import math

import pytest
import torch

from controlkit.controllers.sampling import ABC, CEM, MPPI, Cannon

torch.set_default_dtype(torch.float64)

H, NU = 3, 2
LOW, HIGH = torch.tensor([-1.0, -2.0]), torch.tensor([1.5, 0.5])


def _objective(seed, nan_above=None, scale=1.0):
    """``scale`` × a non-separable quadratic of the flattened sequence, NaN where the first input sums above
    ``nan_above``; the objective and the list of the batches it was called with."""
    g = torch.Generator().manual_seed(seed)
    A = torch.randn(H * NU, H * NU, generator=g)
    Q, c = A @ A.T / (H * NU) + 0.1 * torch.eye(H * NU), torch.randn(H * NU, generator=g)
    trace = []

    def f(U):
        trace.append(U.clone())
        x = U.reshape(U.shape[0], -1) - c
        J = scale * (((x @ Q) * x).sum(1) - 1.0)  # negative near the minimum: both fitness branches are used
        if nan_above is not None:
            J = torch.where(U[:, :, 0].sum(1) > nan_above, torch.full_like(J, math.nan), J)
        return J

    return f, trace


def _clip(U):
    return torch.maximum(torch.minimum(U, HIGH), LOW)


def _uniform(n, g):
    return LOW + torch.rand(n, H, NU, generator=g, dtype=torch.float64) * (HIGH - LOW)


def _finite(J):
    return [float(j) if math.isfinite(float(j)) else math.inf for j in J]


def abc_reference(objective, init, g, *, SN, limit, budget):
    """Karaboga's bee colony in batches, one source at a time; (the best source, cycles)."""
    D = H * NU

    def ev(rows):
        U = _clip(torch.stack(rows).reshape(-1, H, NU))
        return list(U.reshape(len(rows), D)), _finite(objective(U))

    def neighbours(X, idx):
        n = len(idx)
        k = torch.randint(0, SN - 1, (n,), generator=g)
        j = torch.randint(0, D, (n,), generator=g)
        phi = torch.rand(n, generator=g, dtype=torch.float64) * 2 - 1
        out = []
        for m, i in enumerate(idx):
            partner = int(k[m]) if int(k[m]) < i else int(k[m]) + 1  # any source but i
            v = X[i].clone()
            v[int(j[m])] = X[i][int(j[m])] + phi[m] * (X[i][int(j[m])] - X[partner][int(j[m])])
            out.append(v)
        return out

    X0 = _uniform(SN, g)
    X0[0] = init
    X, J = ev(list(X0.reshape(SN, D)))
    trials, left, cycles = [0] * SN, budget - SN, 0
    while left > 0:
        n_emp = min(SN, left)
        V, JV = ev(neighbours(X, list(range(n_emp))))
        for i in range(n_emp):
            if JV[i] < J[i]:
                X[i], J[i], trials[i] = V[i], JV[i], 0
            else:
                trials[i] += 1
        left -= n_emp
        if left <= 0:
            break
        n_onl = min(SN, left)
        scouts = [i for i in range(SN) if trials[i] > limit][:n_onl]
        n_look = n_onl - len(scouts)
        fit = []
        for j in J:
            if not math.isfinite(j):
                fit.append(1e-12)  # a source without a finite cost is (almost) never chosen
            else:
                fit.append((1 / (1 + j) if j >= 0 else 1 + abs(j)) + 1e-12)
        fit = torch.tensor(fit)
        src = ([int(s) for s in torch.multinomial(fit / fit.sum(), n_look, replacement=True, generator=g)]
               if n_look else [])
        rows = list(_uniform(len(scouts), g).reshape(len(scouts), D)) + neighbours(X, src)
        C, JC = ev(rows)
        for m, i in enumerate(scouts):
            X[i], J[i], trials[i] = C[m], JC[m], 0
        onl = {}
        for m, i in enumerate(src):
            onl.setdefault(i, []).append(len(scouts) + m)
        for i, ms in onl.items():  # the best onlooker of a source competes with it
            m = min(ms, key=lambda q: JC[q])
            if JC[m] < J[i]:
                X[i], J[i], trials[i] = C[m], JC[m], 0
            else:
                trials[i] += 1
        left -= n_onl
        cycles += 1
    best = min(range(SN), key=lambda i: J[i])
    return X[best].reshape(H, NU), cycles


def cannon_reference(objective, init, g, *, R, tol, budget):
    """The bisection search of each cannon, one cannon at a time; (evaluated sequences' best, passes, restarts)."""
    D = H * NU
    box_lo, box_hi = LOW.expand(H, NU).reshape(-1), HIGH.expand(H, NU).reshape(-1)
    width = box_hi - box_lo
    cur = list(_uniform(R, g).reshape(R, D))
    cur[0] = init.reshape(-1).clone()
    lo, hi = [box_lo.clone() for _ in range(R)], [box_hi.clone() for _ in range(R)]
    seen = [(init, _finite(objective(init.unsqueeze(0)))[0])]
    left, step, passes, restarts, moved = budget - 1, 0, 0, 0, [0.0] * R
    while left >= 2 * R:
        j = step % D
        lower, upper = [c.clone() for c in cur], [c.clone() for c in cur]
        for r in range(R):
            lower[r][j], upper[r][j] = lo[r][j], hi[r][j]
        C = torch.stack(lower + upper).reshape(2 * R, H, NU)
        J = _finite(objective(C))
        seen += list(zip(C, J))
        left -= 2 * R
        for r in range(R):
            c = float(cur[r][j])
            if J[r] > J[R + r]:  # the upper end is better: bisect towards it
                moved[r] += abs(float(hi[r][j]) - c) / 2 / float(width[j])
                lo[r][j] = c
                cur[r][j] = (hi[r][j] + c) / 2
            else:
                moved[r] += abs(c - float(lo[r][j])) / 2 / float(width[j])
                hi[r][j] = c
                cur[r][j] = (lo[r][j] + c) / 2
        step += 1
        if step % D == 0:
            passes += 1
            done = [r for r in range(R) if moved[r] < tol]
            if done:
                fresh = _uniform(len(done), g).reshape(len(done), D)
                for m, r in enumerate(done):
                    lo[r], hi[r], cur[r] = box_lo.clone(), box_hi.clone(), fresh[m].clone()
                restarts += len(done)
            moved = [0.0] * R
    if left > 0:
        U = torch.stack([cur[i % R] for i in range(left)]).reshape(left, H, NU)
        seen += list(zip(U, _finite(objective(U))))
    best = min(range(len(seen)), key=lambda i: seen[i][1])  # the first of the lowest
    return seen[best][0], passes, restarts


def _init(seed):
    return _clip(torch.randn(H, NU, generator=torch.Generator().manual_seed(seed)))


def _side_by_side(opt, reference, seed, nan_above=None, scale=1.0, atol=0.0):
    """(our result, the reference's, the sequences both evaluated): ``opt`` and ``reference(f, init, g)``
    from the same warm start and generator seed must evaluate the same sequences in the same order."""
    f, trace = _objective(seed, nan_above, scale)
    res = opt.minimize(f, _init(seed), torch.Generator().manual_seed(10 + seed))
    ours = torch.cat(trace)
    trace.clear()
    out = reference(f, _init(seed), torch.Generator().manual_seed(10 + seed))
    ref = torch.cat(trace)
    assert ours.shape == ref.shape == (opt.budget, H, NU)
    torch.testing.assert_close(ours, ref, rtol=0, atol=atol)
    return res, out, ref, f


@pytest.mark.parametrize("seed,SN,limit,budget,nan_above", [
    (0, 5, 2, 200, None), (1, 5, 1, 203, 1.0), (2, 8, 3, 97, None), (3, 2, 1, 41, 0.5), (4, 6, 4, 6, None),
    (5, 7, 2, 150, -0.5), (6, 5, 2, 206, None),  # 206: one evaluation left after the 20th cycle
])
def test_the_bee_colony_evaluates_what_the_per_source_loop_does(seed, SN, limit, budget, nan_above):
    res, (U, cycles), ref, f = _side_by_side(
        ABC(H, LOW, HIGH, budget=budget, n_sources=SN, limit=limit),
        lambda f, init, g: abc_reference(f, init, g, SN=SN, limit=limit, budget=budget), seed, nan_above)
    # the next warm start is the best source; the applied sequence the best one evaluated (a scout may
    # have abandoned its source since)
    assert torch.equal(res.mean, U) and res.extra["cycles"] == cycles
    J = _finite(f(ref))
    assert torch.equal(res.U, ref[min(range(budget), key=lambda i: J[i])]) and res.cost == min(J)
    if nan_above is not None:
        assert res.n_nonfinite > 0  # the non-finite branch of the fitness was exercised


@pytest.mark.parametrize("seed,R,tol,budget,nan_above", [
    (0, 3, 0.1, 200, None), (1, 4, 0.3, 157, 1.0), (2, 1, 0.05, 60, None), (3, 2, 0.5, 123, None),
    (4, 5, 1e-3, 11, None), (5, 3, 0.1, 120, -1.0),
])
def test_the_cannon_search_evaluates_what_the_per_cannon_loop_does(seed, R, tol, budget, nan_above):
    res, (U, passes, restarts), _, _ = _side_by_side(
        Cannon(H, LOW, HIGH, budget=budget, restarts=R, tol=tol),
        lambda f, init, g: cannon_reference(f, init, g, R=R, tol=tol, budget=budget), seed, nan_above)
    assert torch.equal(res.U, U) and torch.equal(res.mean, U)
    assert (res.extra["passes"], res.extra["restarts"]) == (passes, restarts)
    if nan_above is not None:
        assert res.n_nonfinite > 0


def test_the_reference_cases_reach_the_branches_they_are_meant_to():
    """Scouts, onlookers sharing a source and cannon restarts all happen in the cases above."""
    f, _ = _objective(0)
    res = Cannon(H, LOW, HIGH, budget=200, restarts=3, tol=0.1).minimize(f, _init(0), torch.Generator().manual_seed(20))
    assert res.extra["restarts"] > 0 and res.extra["passes"] > 1
    opt = ABC(H, LOW, HIGH, budget=200, n_sources=5, limit=2)
    scouted = []
    real = opt._uniform

    def uniform(n, g):
        scouted.append(n)
        return real(n, g)

    opt._uniform = uniform
    opt.minimize(f, _init(0), torch.Generator().manual_seed(10))
    assert scouted[0] == 5 and sum(scouted[1:]) > 0  # the initial sources, then scouts


def _split(budget, iterations):
    return [budget // iterations + (1 if i < budget % iterations else 0) for i in range(iterations)]


def cem_reference(objective, init, g, *, budget, iterations, elite_frac, init_std, alpha):
    """The cross-entropy method, its refit written out; (final mean, final mean std)."""
    mean, std = init.clone(), (init_std * (HIGH - LOW)).expand(H, NU).clone()
    for n in _split(budget, iterations):
        eps = torch.randn(n, H, NU, generator=g, dtype=torch.float64)
        U = _clip(mean + std * eps)
        U[0] = _clip(mean)  # the current mean is one of the samples
        J = _finite(objective(U))
        elite = U[sorted(range(n), key=lambda i: J[i])[:max(1, round(elite_frac * n))]]
        m = elite.sum(0) / len(elite)
        sd = (((elite - m) ** 2).sum(0) / len(elite)).sqrt()  # the elite's own (population) spread
        mean, std = alpha * mean + (1 - alpha) * m, alpha * std + (1 - alpha) * sd
    return mean, float(std.mean())


def mppi_reference(objective, init, g, *, budget, iterations, noise_std, temperature, beta, select):
    """MPPI with its time filter as a recursion; (applied sequence, its cost)."""
    mean, std = init.clone(), noise_std * (HIGH - LOW)
    seen = []
    for n in _split(budget - (select == "mean"), iterations):
        eps = torch.randn(n, H, NU, generator=g, dtype=torch.float64)
        f = eps.clone()
        for t in range(1, H):  # ε_t <- β ε_t + (1 - β) ε_(t-1), the filtered one
            f[:, t] = beta * eps[:, t] + (1 - beta) * f[:, t - 1]
        U = _clip(mean + std * f)
        U[0] = mean
        J = _finite(objective(U))
        seen += list(zip(U, J))
        fin = [j for j in J if math.isfinite(j)]
        if fin:
            lam = temperature * max(max(fin) - min(fin), 1e-12)
            w = torch.tensor([math.exp(-(j - min(fin)) / lam) if math.isfinite(j) else 0.0 for j in J])
            mean = _clip((w[:, None, None] * U).sum(0) / w.sum())
    if select == "mean":
        return mean, _finite(objective(mean.unsqueeze(0)))[0]
    best = min(range(len(seen)), key=lambda i: seen[i][1])
    return seen[best]


@pytest.mark.parametrize("seed,budget,iterations,elite_frac,alpha", [
    (0, 200, 5, 0.1, 0.0), (1, 97, 3, 0.25, 0.3), (2, 60, 2, 0.05, 0.5), (3, 41, 4, 1.0, 0.9),
    (4, 60, 2, 0.02, 0.2)])  # 0.02 of 30: one elite
def test_the_cross_entropy_method_evaluates_what_its_refit_written_out_does(seed, budget, iterations, elite_frac,
                                                                           alpha):
    res, (mean, final_std), _, _ = _side_by_side(
        CEM(H, LOW, HIGH, budget=budget, iterations=iterations, elite_frac=elite_frac, init_std=0.3, alpha=alpha),
        lambda f, init, g: cem_reference(f, init, g, budget=budget, iterations=iterations, elite_frac=elite_frac,
                                         init_std=0.3, alpha=alpha), seed, atol=1e-12)
    torch.testing.assert_close(res.mean, mean, rtol=0, atol=1e-12)
    assert res.extra == {"final_std": pytest.approx(final_std, rel=1e-12)}


@pytest.mark.parametrize("seed,budget,iterations,beta,select,scale,nan_above", [
    (0, 200, 1, 1.0, "mean", 1.0, None), (1, 151, 3, 0.6, "mean", 0.01, None), (2, 120, 4, 0.3, "best", 1.0, 1.0),
    (3, 90, 2, 1.0, "best", 0.001, None), (4, 77, 5, 0.8, "mean", 1.0, 0.0)])
def test_mppi_evaluates_and_applies_what_its_update_written_out_does(seed, budget, iterations, beta, select, scale,
                                                                     nan_above):
    res, (U, cost), _, _ = _side_by_side(
        MPPI(H, LOW, HIGH, budget=budget, iterations=iterations, noise_std=0.3, temperature=0.05, beta=beta,
             select=select),
        lambda f, init, g: mppi_reference(f, init, g, budget=budget, iterations=iterations, noise_std=0.3,
                                          temperature=0.05, beta=beta, select=select),
        seed, nan_above, scale, atol=1e-12)
    torch.testing.assert_close(res.U, U, rtol=0, atol=1e-12)
    assert res.cost == pytest.approx(cost, rel=1e-12)
