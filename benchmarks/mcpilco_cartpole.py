"""MC-PILCO Scenario 1 (cart-pole swing-up, SE+P(2)) over several seeds.

Usage: python benchmarks/mcpilco_cartpole.py [--seeds 0 1 2] [--fast] [--prior] [--trials 5]
                                             [--out DIR] [--jobs 2] [--exploration sinusoids] [--[no-]compile]
                                             [--symmetry none|odd] [--state-scales STATE=S ... | none]
                                             [--data-limits STATE=L ... | none]
                                             [--cost-barriers STATE=B ... | none] [--[no-]keep-previous]
       python benchmarks/mcpilco_cartpole.py --step-timing [--compile]

Records per trial the success rate (rule in controlkit.controllers.mcpilco.experiments), the
interaction time to first success and the wall-clock per trial; each seed's run directory stays
under DIR for inspection (plots in DIR/seed_N/plots).
"""

from __future__ import annotations

import argparse
import json
import os
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("TORCHINDUCTOR_COMPILE_THREADS", "1")  # --compile: compile in the worker, no extra pool


def map_jobs(fn, jobs: list, n_jobs: int) -> list:
    """``[fn(j) for j in jobs]``, in ``n_jobs`` processes when ``n_jobs`` > 1."""
    if n_jobs > 1:
        with ProcessPoolExecutor(n_jobs) as ex:
            return list(ex.map(fn, jobs))
    return [fn(j) for j in jobs]


def run_seed(args: tuple) -> dict:
    """One seed's run (resumed where its directory already holds trials); its trials' summary rows."""
    (seed, scenario, fast, prior, trials, out, exploration, compile_, drop, symmetry, scales, limits, barriers,
     keep) = args
    import torch

    torch.set_num_threads(1)
    from controlkit.controllers.mcpilco.experiments import build

    sim, task, trainer = build(scenario, fast_run=fast, prior=prior, n_trials=trials, exploration=exploration,
                               compile=compile_, drop_inputs=drop, symmetry=symmetry, state_scales=scales,
                               data_limits=limits, cost_barriers=barriers, keep_previous=keep)
    t0 = time.perf_counter()
    _, res = trainer.fit(sim, task, seed=seed, run_dir=Path(out) / f"seed_{seed}", resume=True, progress=False)
    return {"seed": seed, "trials": res.trials, "wall_s": time.perf_counter() - t0}


def step_timing(repeats: int = 5, variances: tuple[str, ...] = ("cholesky", "inverse"), compiled: bool = False) -> None:
    """Seconds per policy-optimisation step of the paper configuration (400 particles, 200 bases,
    dropout 0.25, 60 steps, two SE+P(2) GPs) at N = 60, 180, 300 training points, for each GP
    variance mode (wall-clock and process CPU time, medians of ``repeats``).

    ``compiled``: each variance mode eager and with the particle step through ``torch.compile``
    (`compiled_particle_step`), both with the dropout masks drawn outside the step as
    `MCPilco.optimize_policy` does; the compiled row's first step (the compilation) is not timed."""
    import dataclasses

    import numpy as np
    import torch

    torch.set_num_threads(1)
    from controlkit.controllers.mcpilco import particle_rollout
    from controlkit.controllers.mcpilco.experiments import build
    from controlkit.controllers.mcpilco.particles import compiled_particle_step
    from controlkit.policies import RBFPolicy

    sim, task, trainer = build("cartpole-se-p2")
    modes = [(v, c) for v in variances for c in ((False, True) if compiled else (False,))]
    print("| N | variance | step | wall s / step | CPU s / step | reference | ratio (wall) |")
    print("|---|---|---|---|---|---|---|")
    for (n, ref), (variance, comp) in ((r, m) for r in ((60, 0.63), (180, 0.93), (300, 1.34)) for m in modes):
        rng = np.random.default_rng(n)  # the same data for every variance mode
        Xs, Us, Xn = [], [], []
        while sum(len(x) for x in Xs) < n:
            U = rng.uniform(-10, 10, (60, 1))
            X = sim.simulate(rng.normal(0, 0.01, 4), U)
            Y = X + rng.normal(0, 0.01, X.shape)
            Xs.append(Y[:-1]), Us.append(U), Xn.append(Y[1:])
        trainer.config = dataclasses.replace(trainer.config,
                                             gp=dataclasses.replace(trainer.config.gp, variance=variance))
        model = trainer._new_model(sim).fit(np.vstack(Xs)[:n], np.vstack(Us)[:n], np.vstack(Xn)[:n])
        policy = RBFPolicy(sim.plant.states, np.array([10.0]), trainer.config.policy,
                           generator=torch.Generator().manual_seed(0))
        policy.train()
        policy.p_dropout = 0.25
        opt = torch.optim.Adam(policy.parameters(), lr=0.01)
        g = torch.Generator().manual_seed(1)

        fused, note = compiled_particle_step(model, policy, task) if comp else (None, "")
        if comp and fused is None:
            raise SystemExit(f"the particle step did not compile: {note}")

        def step():
            x0 = torch.as_tensor(task.initial_state.sample(rng, 400))
            if compiled:  # masks drawn outside the step, as optimize_policy does
                masks = (torch.rand(task.n_steps, 400, policy.config.n_basis, generator=g) >= 0.25).double() / 0.75
                _, _, per = particle_rollout(model, policy, task, x0, g, dropout_masks=masks, step=fused)
            else:
                _, _, per = particle_rollout(model, policy, task, x0, g)
            opt.zero_grad()
            per.mean().backward()
            opt.step()

        step()
        ts, cs = [], []
        for _ in range(repeats):
            t0, c0 = time.perf_counter(), time.process_time()
            step()
            ts.append(time.perf_counter() - t0)
            cs.append(time.process_time() - c0)
        kind = "compiled" if comp else "eager"
        print(f"| {n} | {variance} | {kind} | {np.median(ts):.3f} | {np.median(cs):.3f} | {ref} | "
              f"{ref / np.median(ts):.2f}× |", flush=True)


def main() -> None:
    from controlkit.cli_common import UsageError, parse_cost_barriers, parse_data_limits, parse_state_scales

    ap = argparse.ArgumentParser()
    ap.add_argument("--step-timing", action="store_true", help="only time optimisation steps of the paper config")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--scenario", default="cartpole-se-p2")
    ap.add_argument("--fast", action="store_true")
    ap.add_argument("--prior", action="store_true")
    ap.add_argument("--trials", type=int, default=5)
    ap.add_argument("--jobs", type=int, default=1)
    ap.add_argument("--exploration", choices=["uniform", "sinusoids"], default="uniform")
    ap.add_argument("--compile", action=argparse.BooleanOptionalAction, default=None,
                    help="fuse the particle step with torch.compile (default: on with --fast)")
    ap.add_argument("--drop-inputs", nargs="+", default=None, metavar="STATE",
                    help="states left out of the GP inputs, e.g. p (default: the scenario's, none)")
    ap.add_argument("--symmetry", choices=["none", "odd"], default=None,
                    help="odd: mirror-symmetric GPs, f(-x, -u) = -f(x, u) (default: the scenario's, none)")
    ap.add_argument("--state-scales", nargs="+", default=None, metavar="STATE=S",
                    help="the policy sees STATE divided by S, e.g. x_dot=1.2; 'none' for no scaling "
                         "(default: the scenario's)")
    ap.add_argument("--data-limits", nargs="+", default=None, metavar="STATE=L",
                    help="transitions in which STATE reaches ±L are left out of the GP data, e.g. x=4.9; "
                         "'none' to keep every one (default: the scenario's)")
    ap.add_argument("--cost-barriers", nargs="+", default=None, metavar="STATE=B",
                    help="optimise the policy with a logistic barrier on |STATE| at B added to the cost, e.g. "
                         "theta=1.3; 'none' for no barriers (default: the scenario's)")
    ap.add_argument("--keep-previous", action=argparse.BooleanOptionalAction, default=None,
                    help="MCPilcoConfig.keep_previous (default: the preset's)")
    ap.add_argument("--out", default="mcpilco_bench")
    args = ap.parse_args()
    try:
        scales = parse_state_scales(args.state_scales)
        limits = parse_data_limits(args.data_limits)
        barriers = parse_cost_barriers(args.cost_barriers)
    except UsageError as exc:
        ap.error(str(exc))
    if args.step_timing:
        step_timing(compiled=bool(args.compile))
        return
    jobs = [(s, args.scenario, args.fast, args.prior, args.trials, args.out, args.exploration, args.compile,
             tuple(args.drop_inputs) if args.drop_inputs else None, args.symmetry, scales, limits, barriers,
             args.keep_previous)
            for s in args.seeds]
    runs = map_jobs(run_seed, jobs, args.jobs)
    n = args.trials
    print(f"\n{args.scenario} ({'fast' if args.fast else 'paper'} schedule{', physics prior' if args.prior else ''}"
          f"{'' if args.compile is None else ', compile ' + ('on' if args.compile else 'off')}"
          f"{', GP without ' + ' '.join(args.drop_inputs) if args.drop_inputs else ''}"
          f"{', GP symmetry ' + args.symmetry if args.symmetry else ''}"
          f"{'' if scales is None else ', policy scales ' + (str(scales) if scales else 'none')}"
          f"{'' if limits is None else ', data limits ' + (str(limits) if limits else 'none')}"
          f"{'' if barriers is None else ', cost barriers ' + (str(barriers) if barriers else 'none')}"
          f"{'' if args.keep_previous is None else ', keep previous ' + ('on' if args.keep_previous else 'off')}), "
          f"{args.exploration} exploration, seeds {args.seeds}")
    print("| trial (0-based) | interaction s | success at this trial | first success by this trial | "
          "median policy s | median steps | median fit s |\n|---|---|---|---|---|---|---|")
    import numpy as np

    for k in range(n):
        rows = [r["trials"][k] for r in runs if len(r["trials"]) > k]
        ok = sum(bool(t["success"]) for t in rows)
        by = sum(any(bool(t["success"]) for t in r["trials"][: k + 1]) for r in runs if len(r["trials"]) > k)
        print(f"| {k} | {rows[0]['interaction_s']:.0f} | {ok}/{len(rows)} | {by}/{len(rows)} | "
              f"{np.median([t['policy_s'] for t in rows]):.1f} | {np.median([t['policy_steps'] for t in rows]):.0f} | "
              f"{np.median([t['fit_s'] for t in rows]):.2f} |")
    first = []
    for r in runs:
        hits = [t["interaction_s"] for t in r["trials"] if t["success"]]
        first.append(hits[0] if hits else None)
    print("interaction time to first success [s]:", first)
    print("wall-clock per seed [s]:", [round(r["wall_s"], 1) for r in runs])
    Path(args.out).mkdir(exist_ok=True)
    (Path(args.out) / "results.json").write_text(json.dumps(runs, indent=2))
    from controlkit.compare.plots import plot_success_over_trials

    plot_success_over_trials([{"trials": r["trials"]} for r in runs], Path(args.out) / "success_over_trials.png")


if __name__ == "__main__":
    main()
