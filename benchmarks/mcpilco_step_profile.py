"""Where the time of one MC-PILCO policy-optimisation step goes, on a saved run's model.

Usage: python benchmarks/mcpilco_step_profile.py RUN_DIR [--trial 1] [--steps 100] [--scenario cartpole-se-p2]
       [--prior] [--compile] [--ops] [--floor]

Loads trial K's GP (``RUN_DIR/trial_KK/gp``) and the policy of the trial before, then times with
one thread (fixed seeds):
1. ``MCPilco.optimize_policy`` for ``--steps`` steps with the `fast` settings (dropout included):
   seconds per step;
2. a dropout-free forward + backward through the horizon, whole and split into its parts: the GP
   predictive alone, the RBF policy alone, the cost alone (medians of 15).

``--prior`` profiles a run made with the physics prior (``--prior`` of mcpilco_cartpole.py), and then
times the whole step and the GP alone twice more, with the prior evaluated by CasADi's virtual
machine and as compiled C (`CasadiTorch` ``compile``), alternating, medians of 15 each.

``--ops`` then profiles the dropout-free forward + backward with ``torch.profiler`` (eager): the
operators' share of the step's CPU time (self time, the ten largest), and the share of the
backward pass.

``--floor`` then times the exact variance's linear algebra alone, the part that no fusion removes:
the triangular solve L⁻¹K*ᵀ of every step's forward pass and the one its backward adds, over the
horizon (medians of 15), against the whole step; and the cached-inverse form kᵀK⁻¹k (one matrix
product, its backward free) with its largest relative error in the variance on the particles'
states, measured against the Cholesky form: why the step keeps the solves.

``--compile`` then times ``optimize_policy`` (the same `fast` settings, ``--steps`` steps from the
same policy) eager and with the particle step fused by ``torch.compile``
(`PolicyOptConfig.compile`), alternating three times after one warm-up run of each (which holds
the compilation): seconds per step, medians.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("run_dir")
    ap.add_argument("--trial", type=int, default=1)
    ap.add_argument("--steps", type=int, default=100)
    ap.add_argument("--scenario", default="cartpole-se-p2")
    ap.add_argument("--prior", action="store_true", help="the run used the physics prior")
    ap.add_argument("--compile", action="store_true", help="time eager against torch.compile'd steps")
    ap.add_argument("--ops", action="store_true", help="the operators' shares of a step (torch.profiler)")
    ap.add_argument("--floor", action="store_true", help="the variance's solves alone, and the inverse form's error")
    args = ap.parse_args()

    import numpy as np
    import torch

    torch.set_num_threads(1)
    from controlkit.controllers.mcpilco import load_policy, particle_rollout
    from controlkit.controllers.mcpilco.experiments import build
    from controlkit.models.gp import GPDynamicsModel, PhysicsPrior

    sim, task, trainer = build(args.scenario, fast_run=True, prior=args.prior)
    gp_dir = os.path.join(args.run_dir, f"trial_{args.trial:02d}", "gp")
    model = GPDynamicsModel.load(gp_dir, prior=trainer.prior)
    n_train = int(model.fit_log["n_points"])

    _, policy = load_policy(args.run_dir, max(args.trial - 1, 0))
    # --steps steps at the task's horizon: a scenario's horizon curriculum (the Qube's) would add its
    # shorter stages' steps first (300 each)
    cfg = dataclasses.replace(trainer.config.policy_opt, max_steps=args.steps, horizon_stages=())
    t0 = time.perf_counter()
    log = trainer.optimize_policy(model, policy, task, cfg, np.random.default_rng(0), torch.Generator().manual_seed(0))
    per_step = (time.perf_counter() - t0) / log["steps"]
    print(f"trial {args.trial}: N = {n_train} training points, {cfg.n_particles} particles, {task.n_steps} model steps")
    print(f"optimize_policy (fast settings, dropout {cfg.p_dropout}): {per_step:.4f} s per step "
          f"over {log['steps']} steps")

    _, policy = load_policy(args.run_dir, max(args.trial - 1, 0))
    policy.train()
    policy.p_dropout = 0.0
    P, T = cfg.n_particles, task.n_steps
    g = torch.Generator().manual_seed(1)
    x0 = torch.as_tensor(task.initial_state.sample(np.random.default_rng(1), P))
    noise = torch.randn(T, P, model.n_outputs, generator=g, dtype=torch.float64)
    states = [x0 + 0.01 * k for k in range(T)]  # fixed inputs for the policy / cost alone

    def whole(model=model):
        particle_rollout(model, policy, task, x0, noise=noise)[2].mean().backward()

    def gp_alone(model=model):
        x = x0.clone().requires_grad_(True)
        u = torch.zeros(P, sim.plant.nu, dtype=torch.float64, requires_grad=True)
        for k in range(T):
            x = model.sample(x, 0.1 * u, noise[k])
        x.sum().backward()

    def policy_alone():
        total, act = 0.0, policy.prepared()
        for k in range(T):
            total = total + act(states[k].clone().requires_grad_(True), k).sum()
        total.backward()

    def cost_alone():
        total = 0.0
        for k in range(T):
            u = torch.zeros(P, sim.plant.nu, dtype=torch.float64, requires_grad=True)
            total = total + task.cost.at(k).torch(states[k].clone().requires_grad_(True), u).sum()
        total.backward()

    def median_ms(f, reps=15):
        f()
        ts = []
        for _ in range(reps):
            t1 = time.perf_counter()
            f()
            ts.append(time.perf_counter() - t1)
        return 1000 * float(np.median(ts))

    print("| part (dropout-free forward + backward over the horizon) | ms |\n|---|---|")
    for name, f in (("whole step", whole), ("GP predictive", gp_alone), ("RBF policy", policy_alone),
                    ("cost", cost_alone)):
        print(f"| {name} | {median_ms(f):.1f} |")

    if args.ops:
        _ops_profile(whole)

    if args.floor:
        _variance_floor(model, policy, task, x0, noise, median_ms(whole), median_ms)

    if args.prior:
        pr = trainer.prior
        models = {c: GPDynamicsModel.load(gp_dir, prior=PhysicsPrior(pr.plant, pr.spec, compile=c))
                  for c in (False, True)}
        out = {(c, part): [] for c in models for part in ("whole", "gp")}
        for _ in range(3):  # alternate the backends: a shared machine drifts
            for c, m in models.items():
                out[(c, "whole")].append(median_ms(lambda m=m: whole(m), 5))
                out[(c, "gp")].append(median_ms(lambda m=m: gp_alone(m), 5))
        print("\n| prior evaluated by | whole step, ms | GP predictive (prior included), ms |\n|---|---|---|")
        for c, label in ((False, "CasADi virtual machine"), (True, "compiled C")):
            print(f"| {label} | {float(np.median(out[(c, 'whole')])):.1f} | {float(np.median(out[(c, 'gp')])):.1f} |")

    if args.compile:
        rates: dict[bool, list[float]] = {False: [], True: []}
        for rep in range(4):  # the first of each is the warm-up (it compiles)
            for c in (False, True):
                _, pol = load_policy(args.run_dir, max(args.trial - 1, 0))
                t1 = time.perf_counter()
                lg = trainer.optimize_policy(model, pol, task, dataclasses.replace(cfg, compile=c),
                                             np.random.default_rng(0), torch.Generator().manual_seed(0))
                dt = time.perf_counter() - t1
                if c and not lg["compiled"]:
                    raise SystemExit(f"torch.compile did not apply: {lg['compile_note']}")
                if rep:
                    rates[c].append(dt / lg["steps"])
                else:
                    print(f"warm-up, {'compiled' if c else 'eager'}: {dt:.1f} s for {lg['steps']} steps")
        e, f = float(np.median(rates[False])), float(np.median(rates[True]))
        print(f"\n| optimize_policy, s / step (medians of 3) | eager | torch.compile | ratio |\n|---|---|---|---|\n"
              f"| trial {args.trial}, N = {n_train} | {e:.4f} | {f:.4f} | {e / f:.2f} |")


def _variance_floor(model, policy, task, x0, noise, whole_ms: float, median_ms) -> None:
    """The variance's triangular solves alone over the horizon, and the cached-inverse alternative."""
    import dataclasses

    import torch

    from controlkit.controllers.mcpilco import particle_rollout

    c = model.posterior
    P, T = x0.shape[0], task.n_steps
    with torch.no_grad():
        xs, us, _ = particle_rollout(model, policy, task, x0, noise=noise)
        x, u = xs[:-1].reshape(-1, xs.shape[-1]), us.reshape(-1, us.shape[-1])  # every step's particles
        cholesky = model.config
        try:  # the model's own predictive in both of its variance forms
            var = {}
            for form in ("cholesky", "inverse"):
                model.config = dataclasses.replace(cholesky, variance=form)
                var[form] = model.predict_outputs(x, u)[1]
        finally:
            model.config = cholesky
        z = model.features(x[:P], u[:P])
        K1 = c.fast.cross(z.unsqueeze(0).expand(c.m, *z.shape)).contiguous()  # (m, P, n): the first step's
    rel = float(((var["inverse"] - var["cholesky"]).abs() / var["cholesky"].clamp_min(1e-300)).max())

    def solves():  # forward L⁻¹K*ᵀ, and the backward's solve with Lᵀ
        for _ in range(T):
            w = torch.linalg.solve_triangular(c.L, K1.transpose(-2, -1), upper=False)
            torch.linalg.solve_triangular(c.L.transpose(-2, -1), w, upper=True)

    def inverse():  # K* K⁻¹ (the backward reuses it)
        for _ in range(T):
            K1 @ c.Kinv

    s_ms, i_ms = median_ms(solves), median_ms(inverse)
    flops = 2 * c.m * P * c.Z.shape[1] ** 2 * T
    print(f"\n| N | whole step, ms | variance solves (fwd + bwd), ms | share | GFLOP/s | cached-inverse product, ms "
          f"| its largest relative variance error |\n|---|---|---|---|---|---|---|\n"
          f"| {c.Z.shape[1]} | {whole_ms:.1f} | {s_ms:.1f} | {100 * s_ms / whole_ms:.0f} % | {flops / s_ms / 1e6:.1f} "
          f"| {i_ms:.1f} | {rel:.2g} |")


def _ops_profile(step) -> None:
    """The operators' shares of one dropout-free forward + backward (self CPU time, 3 steps profiled)."""
    from torch.profiler import ProfilerActivity, profile

    step()
    with profile(activities=[ProfilerActivity.CPU]) as prof:
        for _ in range(3):
            step()
    events = [e for e in prof.key_averages() if e.self_cpu_time_total > 0]
    total = sum(e.self_cpu_time_total for e in events)
    backward = sum(e.self_cpu_time_total for e in events if "Backward" in e.key or e.key.startswith("autograd::"))
    print(f"\nprofiled: {total / 3e3:.1f} ms per step of operator self time; backward nodes "
          f"{100 * backward / total:.0f} %")
    print("| operator | share of self CPU time | calls per step |\n|---|---|---|")
    for e in sorted(events, key=lambda e: -e.self_cpu_time_total)[:10]:
        print(f"| {e.key} | {100 * e.self_cpu_time_total / total:.1f} % | {e.count // 3} |")


if __name__ == "__main__":
    main()
