"""GP dynamics benchmarks: fit time, particle-prediction time, and cart-pole accuracy.

Usage: python benchmarks/gp_models.py [--quick] [--out FILE.json]

One thread, float64. Data: MC-PILCO cart-pole, random forces U(-10, 10) N, 0.05 s sampling,
measurement noise std 0.01; GP inputs [p, ṗ, θ̇, cos θ, sin θ, u] (6-D), speed-integration target
(2 GPs). Particle step = forward + backward of 400 particles through a 60-step rollout with a
linear-tanh policy, as in one MC-PILCO policy-optimisation step.
"""

from __future__ import annotations

import argparse
import json
import os
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np
import torch

import plants
from controlkit.core import DiscretizationSpec
from controlkit.data import VelocityTarget
from controlkit.models import GPConfig, GPDynamicsModel, KernelConfig, PhysicsPrior, rollout_mean
from controlkit.sim import Simulator

torch.set_num_threads(1)
PLANT = plants.MCPilcoCartPole()
SIM = Simulator.reference(PLANT)


def data(n_points: int, seed: int):
    """n_points transitions from 60-step random-force trajectories (noisy measurements)."""
    rng = np.random.default_rng(seed)
    Xs, Us, Xn = [], [], []
    while sum(len(x) for x in Xs) < n_points:
        U = rng.uniform(-10, 10, (60, 1))
        X = SIM.simulate(rng.normal(0, 0.01, 4), U)
        Y = X + rng.normal(0, 0.01, X.shape)
        Xs.append(Y[:-1]), Us.append(U), Xn.append(Y[1:])
    return (np.vstack(Xs)[:n_points], np.vstack(Us)[:n_points], np.vstack(Xn)[:n_points])


def model(kind="se+poly", prior=None, **cfg):
    return GPDynamicsModel(PLANT.states, 1, VelocityTarget(PLANT.states, 0.05),
                           GPConfig(kernel=KernelConfig(kind=kind), **cfg), prior=prior)


def bench_fit(sizes, repeats):
    rows = []
    for n in sizes:
        X, U, Xn = data(n, 0)
        res = {"N": n}
        for opt, iters in (("lbfgs", 200), ("adam", 1501)):
            times, mlls, evals = [], [], []
            for _ in range(repeats):
                m = model(optimizer=opt, max_iters=iters, lr=1.0 if opt == "lbfgs" else 0.01)
                t = time.perf_counter()
                m.fit(X, U, Xn)
                times.append(time.perf_counter() - t)
                mlls.append(float(m.marginal_log_likelihood().sum()))
                evals.append(m.fit_log["iterations"])
            res[opt] = {"fit_s": float(np.median(times)), "evaluations": int(np.median(evals)),
                        "ms_per_evaluation_2gps": 1e3 * float(np.median(times)) / max(1, int(np.median(evals))),
                        "mll": float(np.median(mlls))}
        rows.append(res)
    return rows


def median_time(fn, repeats: int) -> float:
    """Median wall-clock of ``repeats`` calls after one warm-up call."""
    fn()
    ts = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    return float(np.median(ts))


def particle_step(m, P=400, H=60):
    W = torch.randn(5, 1, dtype=torch.float64, generator=torch.Generator().manual_seed(0)).requires_grad_()
    x = torch.zeros(P, 4, dtype=torch.float64)
    g = torch.Generator().manual_seed(1)
    total = 0.0
    for _ in range(H):
        u = 10 * torch.tanh(torch.cat([x, torch.ones(P, 1, dtype=torch.float64)], 1) @ W / 10)
        eps = torch.randn(P, 2, generator=g, dtype=torch.float64)
        x = m.sample(x, u, eps)
        total = total + (1 - torch.exp(-((x[:, 2].abs() - np.pi) / 3) ** 2 - x[:, 0] ** 2)).mean()
    total.backward()
    return float(total.detach())


def bench_particles(sizes, repeats):
    rows = []
    for n in sizes:
        X, U, Xn = data(n, 1)
        res = {"N": n}
        base = model(max_iters=30).fit(X, U, Xn)
        for variance in ("cholesky", "inverse"):
            m = model(max_iters=30, variance=variance).fit(X, U, Xn)
            step_s = median_time(lambda: particle_step(m), repeats)
            xq = torch.tensor(X[:50] + 0.01)
            uq = torch.tensor(U[:50])
            mean_b, var_b = base.predict(xq, uq)
            mean_m, var_m = m.predict(xq, uq)
            res[variance] = {"step_s": step_s,
                             "max_mean_diff_vs_cholesky": float((mean_m - mean_b).abs().max()),
                             "max_var_diff_over_max_var": float((var_m - var_b).abs().max() / var_b.abs().max())}
        rows.append(res)
    return rows


def bench_approximations(n=300, repeats=3):
    """Speed and accuracy of the approximate predictors against the exact one at N = n.

    Accuracy: max |Δmean| / output std and max |Δvar| / max var on 200 training-like queries, and the
    change of the MC-PILCO particle cost of a fixed policy (same random numbers for every predictor)
    against the Monte Carlo standard error of that cost with 400 particles.
    """
    X, U, Xn = data(n, 1)
    exact = model(max_iters=60, noise_floor=0.5 * 2**0.5 * 0.01).fit(X, U, Xn)
    xq, uq = torch.tensor(X[:200] + 0.01), torch.tensor(U[:200])
    m0, v0 = exact.predict_outputs(xq, uq)
    c0, sem = particle_cost(exact)
    rows = []
    for kind, kw in (("exact", {}), ("float32", {}), ("sparse", {"n_inducing": 30}), ("sparse", {"n_inducing": 60}),
                     ("sparse", {"n_inducing": 100})):
        m = exact.approximate(kind, **kw)
        mm, vv = m.predict_outputs(xq, uq)
        step_s = median_time(lambda: particle_step(m), repeats)
        c, _ = particle_cost(m)
        rows.append({"predictor": kind + (f" M={kw['n_inducing']}" if kw else ""), "step_s": step_s,
                     "mean_err_over_sd": float(((mm - m0).abs() / exact.posterior.sd).max()),
                     "var_err_over_max_var": float((vv - v0).abs().max() / v0.max()),
                     "cost_change": float(c - c0), "cost_mc_sem": sem})
    return rows


def particle_cost(m, P=400, H=60):
    """Mean particle cost of a fixed linear-tanh policy, with fixed random numbers, and its standard error."""
    W = torch.randn(5, 1, dtype=torch.float64, generator=torch.Generator().manual_seed(0))
    x = torch.zeros(P, 4, dtype=torch.float64)
    g = torch.Generator().manual_seed(1)
    per = torch.zeros(P, dtype=torch.float64)
    with torch.no_grad():
        for _ in range(H):
            u = 10 * torch.tanh(torch.cat([x, torch.ones(P, 1, dtype=torch.float64)], 1) @ W / 10)
            x = m.sample(x, u, torch.randn(P, 2, generator=g, dtype=torch.float64))
            per += 1 - torch.exp(-((x[:, 2].abs() - np.pi) / 3) ** 2 - x[:, 0] ** 2)
    return float(per.mean()), float(per.std() / P**0.5)


def bench_accuracy(seeds):
    wrong = plants.MCPilcoCartPole(plants.MCPilcoCartPoleParams(pole_mass=0.4, friction=0.2))
    prior = PhysicsPrior(wrong, DiscretizationSpec(dt=0.05, scheme="rk4", substeps=4))
    variants = {"SE": ("se", None, ()), "SE+P(2)": ("se+poly", None, ()), "SE + physics prior": ("se", prior, ()),
                "SE (p dropped)": ("se", None, ("p",)), "SE+P(2) (p dropped)": ("se+poly", None, ("p",))}
    out = {k: [] for k in variants}
    for seed in seeds:
        X, U, Xn = data(60, seed)
        rng = np.random.default_rng(seed + 1000)
        Ut = rng.uniform(-10, 10, (60, 1))
        Xt = SIM.simulate(rng.normal(0, 0.01, 4), Ut)
        Yt = Xt + rng.normal(0, 0.01, Xt.shape)
        for name, (kind, pr, drop) in variants.items():
            m = GPDynamicsModel(PLANT.states, 1, VelocityTarget(PLANT.states, 0.05),
                                GPConfig(kernel=KernelConfig(kind=kind)), prior=pr, drop_inputs=drop).fit(X, U, Xn)
            mean, _ = m.predict(torch.tensor(Yt[:-1]), torch.tensor(Ut))
            one = np.sqrt(np.mean((mean.detach().numpy() - Xt[1:]) ** 2, axis=0))
            roll = rollout_mean(m, Yt[0], Ut[:20], 20).detach().numpy()
            rerr = np.sqrt(np.mean((roll - Xt[:21]) ** 2, axis=0))
            out[name].append([one[1], one[3], rerr[0], rerr[2]])
    return {k: {"median": np.median(v, 0).tolist(), "all": v} for k, v in out.items()}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--out", default=None)
    args = ap.parse_args()
    sizes = (60, 180, 300)
    reps = 1 if args.quick else 3
    res = {"fit": bench_fit(sizes, reps), "particles": bench_particles(sizes, 2 if args.quick else 5),
           "approximations": bench_approximations(300, 2 if args.quick else 3),
           "accuracy": bench_accuracy(range(10, 40 if args.quick else 100, 10))}
    print("\n## Fit (2 GPs, SE+P(2))\n"
          "| N | L-BFGS fit s | evaluations | ms/eval | MLL | Adam 1501 fit s | ms/epoch | MLL |")
    print("|---|---|---|---|---|---|---|---|")
    for r in res["fit"]:
        a, b = r["lbfgs"], r["adam"]
        print(f"| {r['N']} | {a['fit_s']:.2f} | {a['evaluations']} | {a['ms_per_evaluation_2gps']:.2f} | "
              f"{a['mll']:.1f} | {b['fit_s']:.2f} | {b['ms_per_evaluation_2gps']:.2f} | {b['mll']:.1f} |")
    print("\n## Particle step (400 particles, 60 steps, forward + backward)\n"
          "| N | cholesky s | inverse s | inverse: max mean diff | inverse: max |Δvar| / max var |")
    print("|---|---|---|---|---|")
    for r in res["particles"]:
        print(f"| {r['N']} | {r['cholesky']['step_s']:.3f} | {r['inverse']['step_s']:.3f} | "
              f"{r['inverse']['max_mean_diff_vs_cholesky']:.1e} | {r['inverse']['max_var_diff_over_max_var']:.1e} |")
    print("\n## Approximate predictors at N = 300\n| predictor | step s | max |Δmean|/sd | max |Δvar|/max var | "
          "particle-cost change | MC standard error |\n|---|---|---|---|---|---|")
    for r in res["approximations"]:
        print(f"| {r['predictor']} | {r['step_s']:.3f} | {r['mean_err_over_sd']:.1e} | "
              f"{r['var_err_over_max_var']:.1e} | {r['cost_change']:+.3f} | {r['cost_mc_sem']:.3f} |")
    print("\n## Accuracy (median over seeds): one-step RMSE ṗ, θ̇; 20-step rollout RMSE p, θ")
    print("| model | one-step ṗ | one-step θ̇ | rollout p | rollout θ |\n|---|---|---|---|---|")
    for k, v in res["accuracy"].items():
        print(f"| {k} | " + " | ".join(f"{e:.4f}" for e in v["median"]) + " |")
    if args.out:
        with open(args.out, "w") as fh:
            json.dump(res, fh, indent=2)


if __name__ == "__main__":
    main()
