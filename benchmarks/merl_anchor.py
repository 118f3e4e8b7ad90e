"""MERL's MC-PILCO beside controlkit's: the particle step and the GP fit, same data, same run.

The anchor is the reference implementation of Amadio, Dalla Libera, Romeres et al. (MERL's
MC-PILCO, release 1.0.0, AGPL), fetched outside this repository and run from its own directory
and its own environment; nothing of it is copied here. The environment: a venv with
``torch==2.13.0`` (the CPU wheel), ``"numpy<2"``, ``scipy`` and ``matplotlib``; ``--merl-python``
names its interpreter, ``--merl-dir`` the tree. Two shims are applied before MERL's code runs
(nothing is edited in its tree): its cart-pole ODE receives ``float(u)`` (its simulator hands it a
one-element array), and torch's distribution argument validation is switched off (newer torch
validates arguments MERL's code passes).

The problem, on both sides: the MC-PILCO cart-pole swing-up of MC-PILCO's paper and of MERL's
cart-pole experiment (its parameter values restated, not its code): two speed-integration GPs with
SE + P(2) kernels on [p, ṗ, θ̇, cos θ, sin θ, u], a 200-basis squashed RBF policy with dropout
0.25, 400 particles, 3 s at 0.05 s (60 steps), the saturating cost with lengthscales (3, 1),
Adam at lr 0.01, float64, one thread. controlkit runs its ``cartpole-se-p2`` preset on all N points;
MERL selects a subset of data with its relative threshold 0.5 after its fit, so a third controlkit run
(compiled) trains each GP on MERL's own subset of the same points (``GPDynamicsModel.fit(subsets=)``):
the identical problem size, except that controlkit pads both GPs to the larger subset.

The data are generated once by controlkit's simulator (x0 ~ N(0, 0.01²), inputs U(-10, 10) held
for a step, measurement noise 0.01) and fed to both: N = 60 / 180 / 300 training points are 1 / 3
/ 5 rollouts of 60 transitions.

What is timed, the same boundary on both sides: one whole iteration of each implementation's own
policy-optimisation loop (particles through the GP, cost, backward, Adam update), stamped at each
Adam ``step()`` call; the first ``--warmup`` iterations are dropped (controlkit's compiled step
compiles there), the median of the next ``--steps`` reported. The GP fit: MERL's
``reinforce_model`` (1501 Adam epochs), controlkit's fit with the same optimiser and epochs, and
controlkit's default L-BFGS. The sides run one process at a time, alternating (MERL, controlkit
eager, compiled, compiled on MERL's subsets, per N, ``--rounds`` rounds), so the machine's drift falls on all.

Usage:
  python benchmarks/merl_anchor.py --merl-dir DIR --merl-python PY [--sizes 60,180,300] [--steps 10]
      [--rounds 2] [--json benchmarks/results/merl_anchor.json]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np

DT, T_STEPS, ROLLOUT = 0.05, 60, 60  # 3 s horizon; 60 transitions per exploration rollout
U_MAX, NOISE, P, DROPOUT, LR = 10.0, 0.01, 400, 0.25, 0.01


# ------------------------------------------------------------------------------------------ shared
class _Stamps:
    """Wall-clock stamps of an optimiser's step() calls: one per loop iteration."""

    def __init__(self) -> None:
        self.t: list[float] = []

    def per_step(self, warmup: int) -> list[float]:
        d = np.diff(self.t)
        return d[warmup:].tolist()


def _stamped_adam(stamps: _Stamps):
    import torch

    class StampedAdam(torch.optim.Adam):
        def step(self, closure=None):
            out = super().step(closure)
            stamps.t.append(time.perf_counter())
            return out

    return StampedAdam


# ------------------------------------------------------------------------------------------ MERL side
def merl_side(merl_dir: str, data_path: str, n: int, steps: int, warmup: int) -> dict:
    """Runs in MERL's environment: its GP fit and its policy loop on the first n transitions."""
    import torch

    torch.set_num_threads(1)
    sys.path.insert(0, merl_dir)
    torch.distributions.Distribution.set_default_validate_args(False)  # shim (b)
    import gpr_lib.Likelihood.Gaussian_likelihood as Likelihood
    import gpr_lib.Utils.Parameters_covariance_functions  # noqa: F401  (the kernels look it up as an attribute)
    import model_learning.Model_learning as ML
    import policy_learning.Cost_function as Cost_function
    import policy_learning.MC_PILCO as MC_PILCO
    import policy_learning.Policy as Policy
    import simulation_class.ode_systems as f_ode

    ode = f_ode.cartpole

    def cartpole(*args):  # shim (a): MERL's ODE wants a scalar input
        *head, u = args
        return ode(*head, float(np.ravel(u)[0]))

    dtype, device = torch.float64, torch.device("cpu")
    rng = np.random.RandomState(0)
    d = np.load(data_path)
    gp_in = 6
    se = {"active_dims": np.arange(gp_in), "lengthscales_init": np.ones(gp_in), "flg_train_lengthscales": True,
          "lambda_init": np.ones(1), "flg_train_lambda": False, "sigma_n_init": np.ones(1), "flg_train_sigma_n": True,
          "sigma_n_num": None, "dtype": dtype, "device": device}
    poly = {"active_dims": np.arange(gp_in), "poly_deg": 2,
            "Sigma_pos_par_init_list": [np.ones(gp_in + 1), np.ones(2 * gp_in)],
            "flg_train_Sigma_pos_par_list": [True, True], "dtype": dtype, "device": device}
    ml_par = {"num_gp": 2, "angle_indeces": [2], "not_angle_indeces": [0, 1, 3], "T_sampling": DT,
              "vel_indeces": [1, 3], "not_vel_indeces": [0, 2], "device": device, "dtype": dtype,
              "approximation_mode": "SOD",
              "approximation_dict": {"SOD_threshold_mode": "relative", "SOD_threshold": 0.5,
                                     "flg_SOD_permutation": False},
              "init_dict_list": [[se, poly]] * 2}
    nb = 200
    ang = np.pi * 2 * (rng.rand(nb, 1) - 0.5)
    pol_par = {"state_dim": 4, "input_dim": 1, "angle_indices": np.array([2]), "non_angle_indices": np.array([0, 1, 3]),
               "u_max": U_MAX, "num_basis": nb, "dtype": dtype, "device": device,
               "centers_init": np.concatenate([np.pi * 2 * (rng.rand(nb, 3) - 0.5), np.cos(ang), np.sin(ang)], 1),
               "lengthscales_init": np.ones(5), "weight_init": U_MAX * (rng.rand(1, nb) - 0.5),
               "flg_squash": True, "flg_drop": True}
    obj = MC_PILCO.MC_PILCO(
        T_sampling=DT, state_dim=4, input_dim=1, f_sim=cartpole, std_meas_noise=NOISE * np.ones(4),
        f_model_learning=ML.Speed_Model_learning_RBF_MPK_angle_state, model_learning_par=ml_par,
        f_rand_exploration_policy=Policy.Random_exploration,
        rand_exploration_policy_par={"state_dim": 4, "input_dim": 1, "u_max": U_MAX, "dtype": dtype, "device": device},
        f_control_policy=Policy.Sum_of_gaussians_with_angles, control_policy_par=pol_par,
        f_cost_function=Cost_function.Cart_pole_cost,
        cost_function_par={"pos_index": 0, "angle_index": 2,
                           "target_state": torch.tensor([np.pi, 0.0], dtype=dtype, device=device),
                           "lengthscales": torch.tensor([3.0, 1.0], dtype=dtype, device=device)},
        log_path=None, dtype=dtype, device=device)
    for k in range(n // ROLLOUT):  # MERL's rollouts: states and inputs of equal length, the last input unused
        obj.model_learning.add_data(new_state_samples=d["states"][k], new_input_samples=d["inputs"][k])
    opt = {"f_optimizer": "lambda p : torch.optim.Adam(p, lr = 0.01)", "criterion": Likelihood.Marginal_log_likelihood,
           "N_epoch": 1501, "N_epoch_print": 10**6}
    t0 = time.perf_counter()
    obj.model_learning.reinforce_model(optimization_opt_list=[opt, opt])
    fit_s = time.perf_counter() - t0
    sod = [np.asarray(ix.cpu() if hasattr(ix, "cpu") else ix).ravel().astype(int).tolist()
           for ix in obj.model_learning.SOD_indices]
    stamps = _Stamps()
    MC_PILCO._StampedAdam = _stamped_adam(stamps)  # MERL eval()s the optimiser string in its module
    obj.reinforce_policy(
        T_control=T_STEPS * DT, num_particles=P, trial_index=0,
        particles_initial_state_mean=torch.zeros(4, dtype=dtype, device=device),
        particles_initial_state_var=torch.full((4,), 1e-4, dtype=dtype, device=device),
        flg_particles_init_uniform=False, particles_init_up_bound=None, particles_init_low_bound=None,
        flg_particles_init_multi_gauss=False,
        opt_steps_list=[steps + warmup + 1], lr_list=[LR], f_optimizer="lambda p, lr : _StampedAdam(p, lr)",
        num_step_print=10**6, policy_reinit_dict={"lenghtscales_par": np.ones(5),
                                                  "centers_par": np.array([np.pi, np.pi, np.pi, 1.0, 1.0]),
                                                  "weight_par": U_MAX},
        p_dropout_list=[DROPOUT], p_drop_reduction=DROPOUT / 2, alpha_diff_cost=0.99, min_diff_cost=0.08,
        num_min_diff_cost=200, min_step=200, lr_min=0.0025)
    return {"n": n, "fit_adam_s": fit_s, "sod_sizes": [len(ix) for ix in sod], "sod_indices": sod,
            "step_s": stamps.per_step(warmup)}


def _merl_subprocess(args, data_path: str, n: int) -> dict:
    cmd = [args.merl_python, os.path.abspath(__file__), "--merl-side", "--merl-dir", args.merl_dir,
           "--data", data_path, "--n", str(n), "--steps", str(args.steps), "--warmup", str(args.warmup)]
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1"}
    with tempfile.TemporaryDirectory() as cwd:  # MERL writes nothing with log_path None; keep it out of the repo
        out = subprocess.run(cmd, capture_output=True, text=True, check=False, env=env, cwd=cwd)
    if out.returncode != 0:
        raise SystemExit(f"MERL's run failed (N = {n}):\n{out.stderr[-3000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


# ------------------------------------------------------------------------------------------ controlkit side
def make_data(path: str, rollouts: int = 5, seed: int = 0) -> None:
    """The shared data: ``rollouts`` exploration rollouts of 60 transitions, noisy measurements."""
    import plants
    from controlkit.sim import Simulator

    sim = Simulator.reference(plants.MCPilcoCartPole())
    rng = np.random.default_rng(seed)
    S, U = [], []
    for _ in range(rollouts):
        u = rng.uniform(-U_MAX, U_MAX, (ROLLOUT, 1))
        x = sim.simulate(rng.normal(0.0, 0.01, 4), u)  # (61, 4)
        S.append(x + rng.normal(0.0, NOISE, x.shape))
        U.append(np.vstack([u, np.zeros((1, 1))]))  # MERL's rollouts carry one more input; unused
    np.savez(path, states=np.array(S), inputs=np.array(U))


def controlkit_side(data_path: str, n: int, steps: int, warmup: int, compile: bool, fits: bool,
                    subsets: list[list[int]] | None = None) -> dict:
    import dataclasses

    import torch

    from controlkit.controllers.mcpilco.experiments import build
    from controlkit.policies import RBFPolicy

    torch.set_num_threads(1)
    d = np.load(data_path)
    k = n // ROLLOUT
    X = np.concatenate([s[:-1] for s in d["states"][:k]])
    Xn = np.concatenate([s[1:] for s in d["states"][:k]])
    U = np.concatenate([u[:-1] for u in d["inputs"][:k]])
    sim, task, trainer = build("cartpole-se-p2", compile=compile)
    out: dict = {"n": int(X.shape[0]), "compiled": compile}
    if fits:
        from controlkit.models.gp import GPDynamicsModel

        for opt, iters, lr in (("lbfgs", None, None), ("adam", 1501, 0.01)):
            cfg = trainer.config.gp if opt == "lbfgs" else dataclasses.replace(trainer.config.gp, optimizer=opt,
                                                                                 max_iters=iters, lr=lr)
            m = GPDynamicsModel(sim.plant.states, sim.plant.nu, trainer._new_model(sim).target, cfg)
            t0 = time.perf_counter()
            m.fit(X, U, Xn)
            out[f"fit_{opt}_s"] = time.perf_counter() - t0
    model = trainer._new_model(sim)
    if subsets is None:
        trainer._fit(model, X, U, Xn, torch.Generator().manual_seed(0), 0)
    else:  # the GPs on MERL's own subsets of the same points (each output padded to the larger one)
        model.fit(X, U, Xn, generator=torch.Generator().manual_seed(0), subsets=subsets)
        out["kept"] = model.fit_log["n_kept"]
    policy = RBFPolicy(sim.plant.states, np.asarray(task.constraints.u_high), trainer.config.policy,
                       generator=torch.Generator().manual_seed(0))
    stamps = _Stamps()
    adam = torch.optim.Adam
    torch.optim.Adam = _stamped_adam(stamps)  # the trainer's optimiser, stamped at each step
    try:
        cfg = dataclasses.replace(trainer.config.policy_opt, max_steps=steps + warmup + 1)
        log = trainer.optimize_policy(model, policy, task, cfg, np.random.default_rng(0),
                                      torch.Generator().manual_seed(0))
    finally:
        torch.optim.Adam = adam
    if compile and not log.get("compiled"):
        raise SystemExit(f"torch.compile did not apply: {log.get('compile_note')}")
    out["step_s"] = stamps.per_step(warmup)
    return out


def _controlkit_subprocess(args, data_path: str, n: int, compile: bool, fits: bool,
                           subsets: list[list[int]] | None = None) -> dict:
    cmd = [sys.executable, os.path.abspath(__file__), "--controlkit-side", "--data", data_path, "--n", str(n),
           "--steps", str(args.steps), "--warmup", str(args.warmup)] + (["--compiled"] if compile else []) + \
          (["--fits"] if fits else [])
    path = None
    if subsets is not None:
        with tempfile.NamedTemporaryFile("w", suffix=".json", delete=False) as f:
            json.dump(subsets, f)
        path = f.name
        cmd += ["--subsets", path]
    try:
        out = subprocess.run(cmd, capture_output=True, text=True, check=False)
    finally:
        if path is not None:
            os.unlink(path)
    if out.returncode != 0:
        raise SystemExit(f"controlkit's run failed (N = {n}):\n{out.stderr[-3000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


# ------------------------------------------------------------------------------------------ main
def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--merl-dir", help="a plain tree of MERL's MC-PILCO (git archive of its repository)")
    ap.add_argument("--merl-python", help="the interpreter of MERL's environment")
    ap.add_argument("--sizes", default="60,180,300")
    ap.add_argument("--steps", type=int, default=10, help="timed optimisation steps per run")
    ap.add_argument("--warmup", type=int, default=2, help="untimed steps first (compilation happens there)")
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--json", default=None)
    ap.add_argument("--merl-side", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--controlkit-side", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--data", help=argparse.SUPPRESS)
    ap.add_argument("--n", type=int, help=argparse.SUPPRESS)
    ap.add_argument("--compiled", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--fits", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--subsets", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.merl_side:
        print(json.dumps(merl_side(args.merl_dir, args.data, args.n, args.steps, args.warmup)))
        return
    if args.controlkit_side:
        subsets = None
        if args.subsets:
            with open(args.subsets) as f:
                subsets = json.load(f)
        print(json.dumps(controlkit_side(args.data, args.n, args.steps, args.warmup, args.compiled, args.fits,
                                         subsets)))
        return
    if not (args.merl_dir and os.path.isdir(os.path.join(args.merl_dir, "policy_learning"))):
        raise SystemExit("--merl-dir must name a tree of MERL's MC-PILCO (with policy_learning/)")
    if not (args.merl_python and os.access(args.merl_python, os.X_OK)):
        raise SystemExit("--merl-python must name the interpreter of MERL's environment")
    sizes = [int(s) for s in args.sizes.split(",")]
    if any(s % ROLLOUT or not 0 < s <= 5 * ROLLOUT for s in sizes):
        raise SystemExit(f"--sizes must be multiples of {ROLLOUT} up to {5 * ROLLOUT}")
    runs: dict = {(side, n): [] for side in ("merl", "eager", "compiled", "subset") for n in sizes}
    with tempfile.TemporaryDirectory() as tmp:
        data = os.path.join(tmp, "data.npz")
        make_data(data)
        for r in range(args.rounds):
            for n in sizes:
                runs[("merl", n)].append(_merl_subprocess(args, data, n))
                runs[("eager", n)].append(_controlkit_subprocess(args, data, n, False, fits=r == 0))
                runs[("compiled", n)].append(_controlkit_subprocess(args, data, n, True, fits=False))
                runs[("subset", n)].append(_controlkit_subprocess(args, data, n, True, fits=False,
                                                                  subsets=runs[("merl", n)][-1]["sod_indices"]))
                print(f"round {r}, N = {n}: MERL {np.median(runs[('merl', n)][-1]['step_s']):.3f} s, "
                      f"eager {np.median(runs[('eager', n)][-1]['step_s']):.3f} s, "
                      f"compiled {np.median(runs[('compiled', n)][-1]['step_s']):.3f} s, "
                      f"compiled on MERL's subsets {np.median(runs[('subset', n)][-1]['step_s']):.3f} s per step",
                      file=sys.stderr)
    rows = []
    med = lambda side, n: float(np.median([s for run in runs[(side, n)] for s in run["step_s"]]))  # noqa: E731
    for n in sizes:
        m, e, c, sub = med("merl", n), med("eager", n), med("compiled", n), med("subset", n)
        first_m, first_e = runs[("merl", n)][0], runs[("eager", n)][0]
        rows.append({"N": n, "merl_step_s": m, "compiled_step_s": c, "compiled_ratio": m / c,
                     "eager_step_s": e, "eager_ratio": m / e,
                     "subset_compiled_step_s": sub, "subset_compiled_ratio": m / sub,
                     "merl_fit_adam_s": float(np.median([run["fit_adam_s"] for run in runs[("merl", n)]])),
                     "fit_adam_s": first_e["fit_adam_s"], "fit_lbfgs_s": first_e["fit_lbfgs_s"],
                     "merl_sod_sizes": first_m["sod_sizes"], "n_steps": len(runs[("merl", n)]) * args.steps})
    print("| N | MERL s/step | controlkit compiled | ratio | controlkit eager | ratio | compiled on MERL's subsets "
          "| ratio | MERL fit (1501 Adam) s | controlkit fit (1501 Adam) s | controlkit fit (L-BFGS) s "
          "| MERL's SOD points |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['N']} | {r['merl_step_s']:.3f} | {r['compiled_step_s']:.3f} | {r['compiled_ratio']:.2f}× | "
              f"{r['eager_step_s']:.3f} | {r['eager_ratio']:.2f}× | {r['subset_compiled_step_s']:.3f} | "
              f"{r['subset_compiled_ratio']:.2f}× | {r['merl_fit_adam_s']:.1f} | "
              f"{r['fit_adam_s']:.1f} | {r['fit_lbfgs_s']:.1f} | {r['merl_sod_sizes']} |")
    if args.json:
        import _result

        _result.save(args.json, rows, sizes=args.sizes, steps=args.steps, warmup=args.warmup, rounds=args.rounds,
                     particles=P, threads=1)


if __name__ == "__main__":
    main()
