"""mbrl-lib's CEM and MPPI beside controlkit's, on the same true-model objective, in one run.

The anchor is mbrl-lib (Pineda et al., "MBRL-Lib: a modular library for model-based reinforcement
learning", 2021), installed outside the project's environment (it pins old gym and hydra versions)::

    pip download --no-deps mbrl==0.2.0 -d WHEELS
    pip install --no-deps --target DIR WHEELS/mbrl-0.2.0-py3-none-any.whl hydra-core omegaconf \\
        antlr4-python3-runtime==4.9.3 termcolor

and put on ``sys.path`` by ``--mbrl-dir DIR``. Both sides plan the MC-PILCO cart-pole swing-up
(5 s, the sampling-MPC benchmark's problem) with a 15-step horizon on the nominal plant's RK4 map:
every candidate sequence is scored by the same compiled horizon-cost function, so the optimisers
alone differ. mbrl-lib runs through its own `TrajectoryOptimizer` (its warm start: the previous
solution shifted, the last step at the box centre), with actions normalised to [-1, 1] as its
environments use them, and its published settings: CEM as in its PETS cart-pole configuration
(5 iterations × 350, elite ratio 0.1, alpha 0.1, the mean of the elites returned), MPPI as in its
PETS MPPI configurations (5 iterations × 350, gamma 0.9, sigma 1.0, beta 0.9). controlkit's CEM and
MPPI run at its default budget (1000 sequences per step) and at mbrl-lib's (1750); MPPI also with
mbrl-lib's schedule (5 rounds of 350, noise filtered with beta 0.9) and as the best-sample variant.
Report seeds 100-119 (docs/evaluation.md).

Usage: python benchmarks/mbrl_anchor.py --mbrl-dir DIR [--seeds 20] [--json OUT.json]
"""

from __future__ import annotations

import argparse
import os
import sys

os.environ.setdefault("OMP_NUM_THREADS", "1")

import _result  # the sibling module (this folder is on sys.path when a script runs)
import numpy as np
import torch

from controlkit.compare import ControllerSpec, compare
from controlkit.core import load_scenario
from controlkit.core.plant import DiscretizationSpec

torch.set_num_threads(1)

HORIZON = 15
SCENARIO = load_scenario("mcpilco-cartpole/swing-up").replace(name="mcpilco-cartpole/swing-up-5s",
                                                              task_kwargs={"duration": 5.0})
MBRL = {  # mbrl-lib's optimiser settings: its PETS cart-pole CEM and its PETS MPPI configurations
    "cem": {"_target_": "mbrl.planning.CEMOptimizer", "num_iterations": 5, "elite_ratio": 0.1,
            "population_size": 350, "alpha": 0.1, "return_mean_elites": True, "clipped_normal": False},
    "mppi": {"_target_": "mbrl.planning.MPPIOptimizer", "num_iterations": 5, "population_size": 350,
             "gamma": 0.9, "sigma": 1.0, "beta": 0.9},
}


class MbrlPlanner:
    """An mbrl-lib `TrajectoryOptimizer` as a controlkit controller on the plant's fused horizon cost."""

    def __init__(self, plant, task, method: str, seed: int) -> None:
        import omegaconf
        from mbrl.planning import TrajectoryOptimizer

        from controlkit.controllers.sampling import PlantPredictor

        self._make = lambda: TrajectoryOptimizer(
            omegaconf.OmegaConf.create({**MBRL[method], "device": "cpu"}), -np.ones(plant.nu), np.ones(plant.nu),
            planning_horizon=HORIZON, replan_freq=1, keep_last_solution=True)
        pred = PlantPredictor(plant, DiscretizationSpec(dt=task.dt, scheme="rk4", substeps=1))
        self._cost = pred.fused_cost(task.cost, HORIZON, 1.0)
        lo, hi = task.constraints.finite_input_box()
        self._mid, self._half = torch.as_tensor((hi + lo) / 2), torch.as_tensor((hi - lo) / 2)
        self._seed = int(seed)
        self.step_info: dict = {}
        self.reset()

    def reset(self, *, seed: int | None = None) -> None:
        if seed is not None:
            self._seed = int(seed)
        torch.manual_seed(self._seed)  # mbrl-lib samples from torch's global generator
        self._opt = self._make()  # MPPI keeps its mean inside the optimiser: a new one per episode

    def __call__(self, t: float, x_hat: np.ndarray) -> np.ndarray:
        x0 = torch.as_tensor(x_hat, dtype=torch.float64)

        def returns(a: torch.Tensor) -> torch.Tensor:  # mbrl-lib maximises
            return -self._cost(x0, self._mid + self._half * a.to(torch.float64)).to(torch.float32)

        a = self._opt.optimize(returns)
        return (self._mid + self._half * torch.as_tensor(a[0], dtype=torch.float64)).numpy()


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--mbrl-dir", required=True, help="folder holding the mbrl package (pip install --target)")
    ap.add_argument("--seeds", type=int, default=20, help="how many report seeds, from 100 (docs/evaluation.md)")
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    sys.path.insert(0, os.path.abspath(args.mbrl_dir))
    try:
        import mbrl  # noqa: F401
    except ImportError as e:
        raise SystemExit(f"error: no importable mbrl under {args.mbrl_dir}: {e}") from None

    def mbrl_factory(method):
        def factory(plant, sim, task, rng):
            return MbrlPlanner(plant, task, method, seed=int(rng.integers(2**31)))
        return factory

    ctls = [ControllerSpec(name=f"mbrl-lib {m} (1750/step)", factory=mbrl_factory(m)) for m in MBRL]
    ctls += [ControllerSpec(name=f"controlkit {o} ({b}/step)", kind="sampling-mpc",
                            settings={"optimizer": o, "horizon": HORIZON, "budget": b})
             for o in ("cem", "mppi") for b in (1000, 1750)]
    # MPPI with mbrl-lib's schedule (5 rounds of 350, time-filtered noise beta 0.9), and the best-sample variant
    ctls += [ControllerSpec(name="controlkit mppi (1750/step, 5 rounds, beta 0.9)", kind="sampling-mpc",
                            settings={"optimizer": "mppi", "horizon": HORIZON, "budget": 1750,
                                      "options": {"iterations": 5, "beta": 0.9}}),
             ControllerSpec(name="controlkit mppi, best sample (1750/step)", kind="sampling-mpc",
                            settings={"optimizer": "mppi", "horizon": HORIZON, "budget": 1750,
                                      "options": {"select": "best"}})]
    res = compare([SCENARIO], ctls, seeds=list(range(100, 100 + args.seeds)),
                      metrics=["success", "total_cost", "compute_median_s"],
                  progress=True)
    w = res.wide()
    rows = []
    for c in ctls:
        steps = np.concatenate([tr.compute_s for (s, n, _), tr in res.trajectories.items() if n == c.name])
        wc = w[w["controller"] == c.name]
        rows.append({"optimizer": c.name, "success": f"{int(wc['success'].sum())}/{len(wc)}",
                     "median_ms": 1e3 * float(np.median(steps)), "p95_ms": 1e3 * float(np.quantile(steps, 0.95)),
                     "mean_cost": float(wc["total_cost"].mean())})
    print(f"| optimiser (H = {HORIZON}) | swing-up and hold | median ms/step | p95 ms/step | mean cost |")
    print("|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['optimizer']} | {r['success']} | {r['median_ms']:.2f} | {r['p95_ms']:.2f} "
              f"| {r['mean_cost']:.2f} |")
    if args.json:
        _result.save(args.json, rows, seeds=f"{args.seeds} report seeds (100-{99 + args.seeds})",
                     horizon=HORIZON, threads=torch.get_num_threads())


if __name__ == "__main__":
    main()
