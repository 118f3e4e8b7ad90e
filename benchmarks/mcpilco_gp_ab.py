"""Seconds per policy-optimisation step under different GP settings, fitted on the same saved data.

Usage: python benchmarks/mcpilco_gp_ab.py RUN_DIR --trial K [--steps 40] [--repeats 3]
                                          [--variant KEY=VALUE[,KEY=VALUE] ...] [--scenario cartpole-se-p2]

Each variant is a set of `scenarios.build` options (``symmetry=odd``, ``drop_inputs=p``, ``prior=true``;
``base`` for none). Every variant's GP is fitted on the data that trial K of RUN_DIR fitted its GP
on (trial K-1's saved data set), then `MCPilco.optimize_policy` with the `fast` settings runs
``--steps`` steps from trial K-1's policy. After one warm-up each (compilation), the variants
alternate ``--repeats`` times; the script prints the median seconds per step of each and their
ratios to the first variant. Same data and same policy, so the figures differ only by the GP's
settings (and the machine's noise, which the alternation spreads over all variants).
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")


def parse_variant(text: str) -> dict:
    """``"symmetry=odd,drop_inputs=p"`` -> build keyword arguments; ``"base"`` -> {}."""
    if text in ("", "base"):
        return {}
    out: dict = {}
    for item in text.split(","):
        key, sep, value = item.partition("=")
        if not sep:
            raise SystemExit(f"--variant wants KEY=VALUE[,KEY=VALUE], got {text!r}")
        if key == "drop_inputs":
            out[key] = tuple(v for v in value.split("+") if v)
        elif key == "prior":
            out[key] = value.lower() in ("1", "true", "yes")
        elif key == "symmetry":
            out[key] = value
        else:
            raise SystemExit(f"--variant: unknown key {key!r}; known: symmetry, drop_inputs (a+b), prior")
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("run_dir")
    ap.add_argument("--trial", type=int, required=True, help="K >= 1: the GP of trial K (fitted on trial K-1's data)")
    ap.add_argument("--steps", type=int, default=40)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--scenario", default="cartpole-se-p2")
    ap.add_argument("--variant", action="append", default=None, metavar="KEY=VALUE",
                    help="build options of one variant (repeat; default: base and symmetry=odd)")
    args = ap.parse_args()
    if args.trial < 1:
        raise SystemExit("--trial must be >= 1 (trial 0 fits on the exploration data alone)")
    variants = args.variant or ["base", "symmetry=odd"]

    import numpy as np
    import torch

    torch.set_num_threads(1)
    from controlkit.controllers.mcpilco import load_policy
    from controlkit.controllers.mcpilco.experiments import build
    from controlkit.data import TransitionDataset

    data = TransitionDataset.load(os.path.join(args.run_dir, f"trial_{args.trial - 1:02d}", "data.npz"))
    X, U, Xn = data.arrays()
    runs = []
    for text in variants:
        sim, task, trainer = build(args.scenario, fast_run=True, **parse_variant(text))
        model = trainer._new_model(sim)
        model.fit(X, U, Xn, generator=torch.Generator().manual_seed(0))
        runs.append((text, task, trainer, model))
    print(f"{args.run_dir}, GP of trial {args.trial}: N = {len(X)} training points, {args.steps} steps per timing")
    rates: dict[str, list[float]] = {text: [] for text in variants}
    for rep in range(args.repeats + 1):
        for text, task, trainer, model in runs:
            _, policy = load_policy(args.run_dir, args.trial - 1)
            cfg = dataclasses.replace(trainer.config.policy_opt, max_steps=args.steps, min_steps=args.steps,
                                      horizon_stages=())
            t0 = time.perf_counter()
            log = trainer.optimize_policy(model, policy, task, cfg, np.random.default_rng(0),
                                          torch.Generator().manual_seed(0))
            dt = time.perf_counter() - t0
            if rep:
                rates[text].append(dt / log["steps"])
            else:
                print(f"warm-up {text}: {dt:.1f} s for {log['steps']} steps (compiled: {log.get('compiled')})")
    base = float(np.median(rates[variants[0]]))
    print("| variant | s/step (median) | each repeat | time vs the first |\n|---|---|---|---|")
    for text in variants:
        med = float(np.median(rates[text]))
        print(f"| {text} | {med:.4f} | {' '.join(f'{r:.4f}' for r in rates[text])} | {med / base:.2f} |")


if __name__ == "__main__":
    main()
