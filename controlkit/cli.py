"""The ``controlkit`` command line: inspect, simulate and demo plants from outside Python.

Plants are found through the ``controlkit.plants`` entry points (`controlkit.core.registry`), so
this module never imports ``plants``.

Exit codes: 0 success, 2 bad input (one line on stderr, no output file written), 1 a failure
while running (divergence, solver error).
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import math
import os
import sys
import textwrap
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from .cli_common import UsageError, check_writable, parse_cost_barriers, parse_data_limits, parse_state_scales
from .cli_compare import add_parsers as add_compare_parsers
from .core.errors import ConfigError, DivergenceError, NonFiniteError, ShapeError, SolverError, UnknownNameError
from .core.io import atomic_write
from .core.plant import MAX_SUBSTEPS, SCHEMES, DiscretizationSpec, SymbolicPlant
from .core.registry import available_plants, make_plant

__all__ = ["main"]


def _plant(name: str, variant: str | None) -> SymbolicPlant:
    try:
        return make_plant(name, variant)
    except UnknownNameError as exc:
        raise UsageError(str(exc)) from None


def _fmt(v: float) -> str:
    return "-inf" if v == -math.inf else "inf" if v == math.inf else f"{v:.6g}"


def cmd_describe(args: argparse.Namespace) -> int:
    """Print states, inputs and parameters."""
    plant = _plant(args.plant, args.variant)
    d = plant.describe()
    if args.json:
        print(json.dumps(d, indent=2))
        return 0
    out = [f"{args.plant} ({d['class']})" + (f", variant {args.variant}" if args.variant else "")]
    out.append("states:")
    for i, s in enumerate(plant.states):
        out.append(f"  {i:2d} {s.name:<18} [{s.unit}]  [{_fmt(s.low)}, {_fmt(s.high)}]"
                   + ("  angle" if s.is_angle else "") + (f"  {s.description}" if s.description else ""))
    out.append("inputs:")
    for i, s in enumerate(plant.inputs):
        out.append(f"  {i:2d} {s.name:<18} [{s.unit}]  [{_fmt(s.low)}, {_fmt(s.high)}]"
                   + (f"  {s.description}" if s.description else ""))
    out.append("params:")
    for k, v in d["params"].items():
        out.append(f"  {k:<14} {v:.8g}" if isinstance(v, (int, float)) else f"  {k:<14} {json.dumps(v)}")
    if "reference" in d:
        r = d["reference"]
        out.append(f"reference: dt={r['dt']} s, scheme={r['scheme']}, substeps={r['substeps']}"
                   + (f", input map {r['input_map']}" if r["input_map"] else ""))
    if d["variants"]:
        out.append("variants: " + ", ".join(d["variants"]))
    print("\n".join(out))
    return 0


def _parse_x0(text: str, plant: SymbolicPlant) -> np.ndarray:
    try:
        vals = [float(v) for v in text.split(",")]
    except ValueError:
        raise UsageError(f"--x0 must be comma-separated numbers, got {text!r}") from None
    if not all(math.isfinite(v) for v in vals):
        raise UsageError(f"--x0 must be finite, got {text!r}")
    try:
        return plant.complete_state(np.array(vals))
    except ShapeError:
        raise UsageError(f"--x0 has {len(vals)} values, expected {plant.nx} for states "
                         f"{','.join(plant.state_names)}") from None


def _read_inputs(path: str, plant: SymbolicPlant) -> np.ndarray:
    try:
        text = Path(path).read_text(encoding="utf-8-sig")  # a spreadsheet's byte-order mark is not a name
    except OSError as exc:
        raise UsageError(f"cannot read --inputs {path}: {exc.strerror}") from None
    except UnicodeDecodeError:
        raise UsageError(f"--inputs {path} is not UTF-8 text") from None
    rows = [r for r in csv.reader(io.StringIO(text)) if r and any(c.strip() for c in r)]
    if not rows:
        raise UsageError(f"{path} is empty; expected a header row {','.join(plant.input_names)}")
    header = [h.strip() for h in rows[0]]
    if sorted(header) != sorted(plant.input_names) or len(header) != len(set(header)):
        raise UsageError(f"{path}: header {','.join(header)} does not match the plant's inputs "
                         f"{','.join(plant.input_names)}")
    order = [header.index(n) for n in plant.input_names]
    U = np.empty((len(rows) - 1, plant.nu))
    for k, row in enumerate(rows[1:]):
        if len(row) != len(header):
            raise UsageError(f"{path} line {k + 2}: {len(row)} cells, expected {len(header)}")
        for j, col in enumerate(order):
            cell = row[col].strip()
            try:
                v = float(cell)
            except ValueError:
                raise UsageError(f"{path} line {k + 2}, column {header[col]}: {cell!r} is not a number") from None
            if not math.isfinite(v):
                raise UsageError(f"{path} line {k + 2}, column {header[col]}: {cell!r} is not finite")
            U[k, j] = v
    if U.shape[0] == 0:
        raise UsageError(f"{path} has a header but no input rows")
    return U


def _spec(plant: SymbolicPlant, args: argparse.Namespace) -> DiscretizationSpec:
    if args.scheme == "reference":
        ref = plant.reference()
        if args.dt is None and args.substeps is None:
            return ref
        return DiscretizationSpec(dt=args.dt if args.dt is not None else ref.dt, scheme=ref.scheme,
                                  substeps=args.substeps or ref.substeps, input_map=ref.input_map,
                                  input_map_name=ref.input_map_name, abstol=ref.abstol, reltol=ref.reltol)
    dt = args.dt if args.dt is not None else plant.reference().dt
    try:
        return DiscretizationSpec(dt=dt, scheme=args.scheme, substeps=args.substeps or 1)
    except (ConfigError, UnknownNameError) as exc:
        raise UsageError(str(exc)) from None


def _write_atomic(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write(path, lambda p: Path(p).write_text(text, newline=""))


def cmd_simulate(args: argparse.Namespace) -> int:
    """Simulate an input sequence from x0 and write the states as CSV."""
    plant = _plant(args.plant, args.variant)
    if args.dt is not None and not (math.isfinite(args.dt) and args.dt > 0):
        raise UsageError(f"--dt must be a finite number > 0, got {args.dt}")
    if args.substeps is not None and not 1 <= args.substeps <= MAX_SUBSTEPS:
        raise UsageError(f"--substeps must be in 1..{MAX_SUBSTEPS}, got {args.substeps}")
    if not (math.isfinite(args.action_noise) and args.action_noise >= 0):
        raise UsageError(f"--action-noise must be a finite number >= 0, got {args.action_noise}")
    if args.seed < 0:
        raise UsageError(f"--seed must be >= 0, got {args.seed}")
    out = Path(args.out)
    if out.is_dir():
        raise UsageError(f"--out {out} is a directory; give a file name")
    if out.exists() and not args.force:
        raise UsageError(f"--out {out} exists; pass --force to replace it")
    x0 = _parse_x0(args.x0, plant)
    _warn_outside_bounds(x0, plant)
    U = _read_inputs(args.inputs, plant)
    own_sim = getattr(plant, "make_simulator", None)
    if callable(own_sim):  # a plant stepped by its own integrator (MuJoCo)
        if args.scheme != "reference":
            raise UsageError(f"{args.plant} is stepped by its own integrator; use --scheme reference")
        if args.substeps is not None:
            raise UsageError(f"--substeps does not apply to {args.plant}; --dt sets the physics steps per control step")
        try:
            sim = own_sim(dt=args.dt)
        except ConfigError as exc:
            raise UsageError(f"--dt: {exc}") from None
        X = sim.simulate(x0, U)
        dt = sim.dt
        if args.render:
            plant.save_video(X, args.render, fps=1.0 / dt)
            plant.frame_strip(X, Path(args.render).with_suffix(".png"))
    else:
        if args.render:
            raise UsageError("--render is available for the MuJoCo plants (mujoco-cartpole, ur5)")
        spec = _spec(plant, args)
        from .sim.simulator import Simulator

        sim = Simulator(plant, spec, action_noise_std=args.action_noise)
        rng = np.random.default_rng(args.seed)
        X = sim.simulate(x0, U, rng)
        dt = spec.dt
    t = np.arange(X.shape[0]) * dt
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["t", *plant.state_names])
    for k in range(X.shape[0]):
        w.writerow([repr(float(t[k]))] + [repr(float(v)) for v in X[k]])
    try:
        _write_atomic(out, buf.getvalue())
    except OSError as exc:
        raise UsageError(f"cannot write --out {out}: {exc.strerror or exc}") from None
    return 0


def _warn_outside_bounds(x0: np.ndarray, plant: Any) -> None:
    """One warning line on stderr per state of x0 outside the range the plant declares."""
    for s, v in zip(plant.states, x0):
        if not s.low <= v <= s.high:
            print(f"controlkit: warning: x0 {s.name} = {v:g} is outside its declared range [{_fmt(s.low)}, "
                  f"{_fmt(s.high)}]", file=sys.stderr)


def cmd_demo(args: argparse.Namespace) -> int:
    """LQR balance of every pendulum plant from a small offset; table, CSVs and a plot."""
    from .controllers.lqr import LQR
    from .core.task import FixedState, Task
    from .rollout import rollout
    from .sim.simulator import Simulator

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    results: dict[str, Any] = {}
    trajs = {}
    for name in ("mcpilco-cartpole", "qube", "quanser-cartpole"):
        plant = make_plant(name)
        x_eq, u_eq = plant.equilibria()["up"]
        dt = {"mcpilco-cartpole": 0.05, "qube": 0.01, "quanser-cartpole": 0.01}[name]
        spec = DiscretizationSpec(dt=dt, scheme="rk4", substeps=4)
        Q = np.diag([1.0 if not s.name.endswith("_dot") else 0.1 for s in plant.states])
        ctrl = LQR.from_plant(plant, x_eq, u_eq, Q, np.eye(plant.nu) * 0.1, spec)
        x0 = x_eq.copy()
        x0[plant.states.index("theta" if name != "qube" else "alpha")] += 0.1
        task = Task(name=f"{name}/balance", dt=dt, duration=3.0, initial_state=FixedState(x0))
        traj = rollout(Simulator(plant, spec), ctrl, task)
        err = traj.x[-1] - x_eq
        results[name] = {"x0": x0.tolist(), "final_state_error_norm": float(np.linalg.norm(err)),
                         "max_abs_input": float(np.abs(traj.u).max()),
                         "closed_loop_poles_abs_max": float(np.abs(ctrl.closed_loop_poles).max())}
        traj.save(out / f"{name}_lqr.npz")
        trajs[name] = traj
        print(f"{name:<18} LQR balance from a 0.1 rad offset: final |x - x_eq| = "
              f"{results[name]['final_state_error_norm']:.2e}, max |u| = {results[name]['max_abs_input']:.3g}")
    _write_atomic(out / "summary.json", json.dumps(results, indent=2))
    from .compare.plots import plot_trajectories

    png = plot_trajectories(trajs, out / "lqr_balance.png")
    print(f"wrote {out / 'summary.json'} and {png}")
    return 0


def _preset_list() -> str:
    """The ``mcpilco`` parser's description: every registered preset (imported only for the help)."""
    from .controllers.mcpilco.experiments import PRESETS

    return textwrap.fill("Presets: " + ", ".join(PRESETS) + ".", width=78, break_on_hyphens=False)


def _mcpilco_out(args: argparse.Namespace) -> Path:
    """The checked ``--out`` of ``controlkit mcpilco`` (new, or a run to resume with --resume)."""
    from .controllers.mcpilco.rundir import RunDirError, check_new_run_dir

    if args.trials is not None and args.trials < 1:
        raise UsageError(f"--trials must be >= 1, got {args.trials}")
    if args.seed < 0:
        raise UsageError(f"--seed must be >= 0, got {args.seed}")
    out = Path(args.out)
    if (out / "summary.json").exists() and not args.resume:
        raise UsageError(f"{out} already holds a run; pass --resume to continue it or choose another --out")
    try:
        check_new_run_dir(out)
    except RunDirError as exc:
        raise UsageError(str(exc)) from None
    check_writable(out)
    return out


def _mcpilco_interrupted(out: Path) -> int:
    from .controllers.mcpilco.rundir import RunDirError, read_summary

    try:
        done = len(read_summary(out)["trials"])
    except RunDirError:  # none yet, or damaged
        done = 0
    print(f"controlkit: interrupted; {done} finished trial(s) are in {out}; rerun the same command with "
          "--resume to continue after them", file=sys.stderr)
    return 130


def cmd_mcpilco(args: argparse.Namespace) -> int:
    """Run one MC-PILCO preset; writes DIR/summary.json, per-trial artefacts and plots."""
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    import torch

    torch.set_num_threads(1)
    from .controllers.mcpilco.experiments import PRESETS, build
    from .controllers.mcpilco.rundir import RunDirError, check_resume

    if args.scenario not in PRESETS:
        raise UsageError(f"unknown preset {args.scenario!r}; expected one of {list(PRESETS)}")
    out = _mcpilco_out(args)
    try:
        sim, task, trainer = build(args.scenario, smoke_run=args.smoke, fast_run=args.fast, n_trials=args.trials,
                                   prior=args.prior, exploration=args.exploration, compile=args.compile,
                                   drop_inputs=tuple(args.drop_inputs) if args.drop_inputs else None,
                                   symmetry=args.symmetry, state_scales=parse_state_scales(args.state_scales),
                                   data_limits=parse_data_limits(args.data_limits),
                                   cost_barriers=parse_cost_barriers(args.cost_barriers),
                                   keep_previous=args.keep_previous)
        if args.resume:
            check_resume(out, {"scenario": trainer.name, "seed": args.seed, "config": trainer.config.to_dict(),
                               "task": task.name})
        _, res = trainer.fit(sim, task, seed=args.seed, run_dir=out, resume=args.resume, progress=not args.quiet)
    except (ConfigError, RunDirError) as exc:  # a setting that does not fit the preset, another run, damaged files
        raise UsageError(str(exc)) from None
    except KeyboardInterrupt:
        return _mcpilco_interrupted(out)
    from .compare.plots import plot_mcpilco_run

    plot_mcpilco_run(out, out / "plots")
    for r in res.trials:
        print(f"trial {r['trial']}: particle cost {r['particle_cost']:.3f}, rollout cost {r['rollout_cost']:.3f}, "
              f"success {r['success']}, {r['policy_steps']} steps, fit {r['fit_s']:.1f} s, "
              f"policy {r['policy_s']:.1f} s")
    print(f"wrote {out / 'summary.json'}")
    return 0


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors: ``controlkit: error: ...`` and exit status 2, no usage dump.

    ``describe``: a function that writes the description when the help is asked for (a list read
    from a registry that is costly to import), shown as written (no line breaks inside names).
    """

    def __init__(self, *args: Any, describe: Any = None, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.describe = describe

    def format_help(self) -> str:
        """The help, its description written now if ``describe`` was given."""
        if self.describe is not None:
            self.formatter_class = argparse.RawDescriptionHelpFormatter
            self.description = self.describe()
        return super().format_help()

    def error(self, message: str) -> None:  # type: ignore[override]
        """Print one line and exit 2."""
        print(f"controlkit: error: {message} (see {self.prog} --help)", file=sys.stderr)
        raise SystemExit(2)


#: Options whose value may start with "-" (a negative number such as -1e-3 or a vector -0.5,0,0,0),
#: which argparse would otherwise read as an option.
_SIGNED_OPTIONS = ("--x0", "--dt", "--action-noise", "--seed", "--seeds", "--trials", "--substeps", "--workers")


def _join_signed_values(argv: Sequence[str]) -> list[str]:
    out, it = [], iter(range(len(argv)))
    for i in it:
        a = argv[i]
        if a in _SIGNED_OPTIONS and i + 1 < len(argv) and argv[i + 1].startswith("-") and argv[i + 1][1:2] != "-":
            out.append(f"{a}={argv[i + 1]}")
            next(it, None)
        else:
            out.append(a)
    return out


def _add_describe(sub: Any) -> None:
    d = sub.add_parser("describe", help="print a plant's states, inputs and parameters")
    d.add_argument("plant", help="one of: " + ", ".join(available_plants()))
    d.add_argument("--variant", default=None)
    d.add_argument("--json", action="store_true", help="one JSON object")
    d.set_defaults(func=cmd_describe)


def _add_simulate(sub: Any) -> None:
    s = sub.add_parser("simulate", help="simulate an input sequence (CSV) from x0")
    s.add_argument("plant")
    s.add_argument("--x0", required=True, help="comma-separated initial state in the plant's order")
    s.add_argument("--inputs", required=True, help="CSV: header naming the inputs, one row per step")
    s.add_argument("--out", required=True,
                   help="output CSV: t,<states>, T+1 rows (an existing file needs --force)")
    s.add_argument("--force", action="store_true", help="replace an existing --out file")
    s.add_argument("--dt", type=float, default=None, help="control period [s] (default: the reference's)")
    s.add_argument("--scheme", default="reference", help="reference, " + ", ".join(SCHEMES))
    s.add_argument("--substeps", type=int, default=None)
    s.add_argument("--variant", default=None)
    s.add_argument("--action-noise", type=float, default=0.0,
                   help="std of Gaussian input noise per step (Quanser cart-pole reference: 1e-6)")
    s.add_argument("--seed", type=int, default=0, help="seed of the action noise")
    s.add_argument("--render", default=None, help="MuJoCo plants: write the rollout as OUT.mp4 / OUT.gif "
                   "(and a frame strip OUT.png)")
    s.set_defaults(func=cmd_simulate)


def _add_mcpilco(sub: Any) -> None:
    # its help lists the presets from their registry, read only when asked
    mc = sub.add_parser("mcpilco", help="run an MC-PILCO preset", describe=_preset_list)
    mc.add_argument("scenario", help="the preset (see the list above)")
    mc.add_argument("--seed", type=int, default=0)
    mc.add_argument("--out", required=True)
    mc.add_argument("--trials", type=int, default=None)
    mc.add_argument("--smoke", action="store_true", help="shrink every count (seconds, not hours)")
    mc.add_argument("--fast", action="store_true", help="common random numbers, 100 particles, fewer steps")
    mc.add_argument("--prior", action="store_true", help="GP with the nominal plant as physics prior mean")
    mc.add_argument("--exploration", choices=["uniform", "sinusoids", "pd"], default=None,
                    help="exploration inputs (default: the preset's: uniform random; for ur5 pd, a PD on the "
                         "reference)")
    mc.add_argument("--compile", action=argparse.BooleanOptionalAction, default=None,
                    help="fuse the optimisation's particle step with torch.compile (needs a C++ compiler); "
                         "default: on with --fast, off otherwise")
    mc.add_argument("--drop-inputs", nargs="+", default=None, metavar="STATE",
                    help="states left out of the GP inputs, e.g. p for the cart-pole (default: none)")
    mc.add_argument("--symmetry", choices=["none", "odd"], default=None,
                    help="odd: the GPs learn functions with f(-x, -u) = -f(x, u), the mirror symmetry of "
                         "every scenario's plant (default: the preset's: none, as MC-PILCO, except where its "
                         "--fast schedule sets odd)")
    mc.add_argument("--state-scales", nargs="+", default=None, metavar="STATE=S",
                    help="the policy sees STATE divided by S, e.g. x_dot=1.2 (its bases' centres span ±π); "
                         "'none' for no scaling (default: the preset's)")
    mc.add_argument("--data-limits", nargs="+", default=None, metavar="STATE=L",
                    help="transitions in which STATE reaches ±L are left out of the GP data, e.g. x=4.9 (a "
                         "plant's end stops); 'none' to keep every one (default: the preset's)")
    mc.add_argument("--cost-barriers", nargs="+", default=None, metavar="STATE=B",
                    help="the policy is optimised with a logistic barrier on |STATE| at B added to the cost, "
                         "e.g. theta=1.3 (walls the model does not know); the reported cost is the task's; "
                         "'none' for no barriers (default: the preset's)")
    mc.add_argument("--keep-previous", action=argparse.BooleanOptionalAction, default=None,
                    help="from the second trial on, deploy the previous policy when its particle cost on the new "
                         "model is lower than the newly optimised one's (default: the preset's)")
    mc.add_argument("--resume", action="store_true", help="continue after the last finished trial")
    mc.add_argument("--quiet", action="store_true", help="no progress bars")
    mc.set_defaults(func=cmd_mcpilco)


def build_parser() -> argparse.ArgumentParser:
    """The argument parser (exposed for documentation and tests)."""
    p = _Parser(prog="controlkit", description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="command", required=True)
    _add_describe(sub)
    _add_simulate(sub)
    _add_mcpilco(sub)
    add_compare_parsers(sub)
    m = sub.add_parser("demo", help="LQR balance of every pendulum plant (embedded defaults)")
    m.add_argument("--out", default="demo_out")
    m.set_defaults(func=cmd_demo)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``controlkit`` console script."""
    parser = build_parser()
    argv = _join_signed_values(sys.argv[1:] if argv is None else list(argv))
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # a usage error (one line, printed) or --help
        return int(exc.code or 0)
    if getattr(args, "scheme", "reference") not in ("reference", *SCHEMES):
        print(f"controlkit: error: unknown scheme {args.scheme!r}; expected one of "
              f"{['reference', *SCHEMES]}", file=sys.stderr)
        return 2
    try:
        rc = int(args.func(args))
        sys.stdout.flush()  # a closed pipe shows here, not at interpreter exit
        return rc
    except BrokenPipeError:  # `controlkit describe ... | head`: the reader left; not an error of ours
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return 141
    except KeyboardInterrupt:
        print("controlkit: interrupted", file=sys.stderr)
        return 130
    except (UsageError, UnknownNameError) as exc:  # a name the user typed (e.g. --drop-inputs) is not known
        print(f"controlkit: error: {exc}", file=sys.stderr)
        return 2
    except (DivergenceError, NonFiniteError, ConfigError, ShapeError, SolverError) as exc:
        print(f"controlkit: error: {exc}", file=sys.stderr)
        return 1


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
