"""Regenerate BENCHMARKS.md's tables from the result files in benchmarks/results/.

Each generated block sits between ``<!-- table: NAME -->`` and ``<!-- end table -->``; its text (the
command, date, machine and commit, then the table) is made from ``results/NAME.json`` alone, so a
figure cannot outlive the run that produced it.

Usage: python benchmarks/tables.py [--check]   (--check: exit 1 when BENCHMARKS.md is out of date)
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from pathlib import Path

import learners_table  # the sibling module (this folder is on sys.path when a script runs)
import numpy as np

HERE = Path(__file__).resolve().parent
DOC = HERE.parent / "BENCHMARKS.md"
BLOCK = re.compile(r"<!-- table: (?P<name>[\w-]+) -->\n.*?<!-- end table -->", re.S)


def _ms(v: float) -> str:
    return f"{v:.2f}"


def _opt3(v: float | None) -> str:
    return "–" if v is None else f"{v:.3f}"


def _opt_ratio(v: float | None) -> str:
    return "–" if v is None else f"{v:.2f}×"


#: per result file: the table's columns as (header, row key or function of the row, formatter)
COLUMNS = {
    "mpc_cartpole": [("solver", "solver", str), ("swing-up and hold", "success", str),
                     ("median ms/step", "median_ms", _ms), ("p95 ms/step", "p95_ms", _ms),
                     ("failed steps", "failed_steps", str), ("mean cost", "mean_cost", _ms)],
    "nmpc_pendulums": [("scenario", "scenario", str), ("solver", "solver", str), ("success", "success", str),
                       ("median ms/step", "median_ms", _ms), ("p95 ms/step", "p95_ms", _ms),
                       ("failed steps", "failed_steps", str), ("mean cost", "mean_cost", _ms)],
    "sampling_mpc": [("problem", lambda r: f"{r['problem']} (H = {r['horizon']})", str),
                     ("optimiser", "optimizer", str), ("success", "success", str),
                     ("median ms/step", "median_ms", _ms), ("p95 ms/step", "p95_ms", _ms),
                     ("mean cost", "mean_cost", _ms)],
    "mbrl_anchor": [("optimiser", "optimizer", str), ("swing-up and hold", "success", str),
                    ("median ms/step", "median_ms", _ms), ("p95 ms/step", "p95_ms", _ms),
                    ("mean cost", "mean_cost", _ms)],
    "acados_anchor": [("solver", "solver", str), ("median ms/step (wall)", "median_ms", _ms),
                      ("p95 ms/step", "p95_ms", _ms),
                      ("wall / acados' wall", "ratio_to_acados_wall", _ms),
                      ("acados' own solve, median ms", "own_median_ms", lambda v: "–" if v is None else _ms(v)),
                      ("acados' shift, not counted, ms", "shift_median_ms", lambda v: "–" if v is None else _ms(v)),
                      ("swung up and held", "held", lambda v: "yes" if v else "no"),
                      ("max abs(p) m", "max_abs_p", _ms)],
    "merl_anchor": [("N", "N", str), ("MERL s/step", "merl_step_s", lambda v: f"{v:.3f}"),
                    ("controlkit compiled s/step", "compiled_step_s", lambda v: f"{v:.3f}"),
                    ("MERL / compiled", "compiled_ratio", lambda v: f"{v:.2f}×"),
                    ("controlkit eager s/step", "eager_step_s", lambda v: f"{v:.3f}"),
                    ("MERL / eager", "eager_ratio", lambda v: f"{v:.2f}×"),
                    ("controlkit compiled on MERL's subsets s/step", lambda r: r.get("subset_compiled_step_s"), _opt3),
                    ("MERL / compiled on its subsets", lambda r: r.get("subset_compiled_ratio"), _opt_ratio),
                    ("MERL fit, 1501 Adam epochs, s", "merl_fit_adam_s", lambda v: f"{v:.1f}"),
                    ("controlkit fit, 1501 Adam epochs, s", "fit_adam_s", lambda v: f"{v:.1f}"),
                    ("controlkit fit, L-BFGS, s", "fit_lbfgs_s", lambda v: f"{v:.1f}"),
                    ("MERL's SOD points per GP", "merl_sod_sizes", lambda v: " / ".join(map(str, v)))],
    "mutation": [("module", "module", str), ("mutants judged", "judged", str), ("caught", "caught", str),
                 ("score", "score", lambda v: "–" if v is None else f"{100 * v:.0f} %"),
                 ("not caught (survived or untested)", "survivors", lambda v: str(len(v))),
                 ("measured (date, commit)", "measured", str)],
    "mcpilco_ur5": [("controller", "controller", str), ("joint RMSE rad", "rmse", lambda v: f"{v:.4f}"),
                    ("tracking cost (sum of 201)", "cost", _ms),
                    ("interaction s", "interaction_s", lambda v: "–" if v is None else f"{v:g}"),
                    ("learning s", "learning_s", lambda v: "–" if v is None else f"{v:.0f}")],
}


def _pivot(rows: list[dict]) -> list[str]:
    """Scenario rows x controller columns: success over the seeds and the median ms per call."""
    scenarios = list(dict.fromkeys(r["scenario"] for r in rows))
    controllers = list(dict.fromkeys(r["controller"] for r in rows))
    cell = {(r["scenario"], r["controller"]): f"{r['success']} · {r['median_ms']:.2g} ms" for r in rows}
    lines = ["| scenario | " + " | ".join(controllers) + " |", "|" + "---|" * (len(controllers) + 1)]
    for s in scenarios:
        lines.append(f"| {s} | " + " | ".join(cell.get((s, c), "–") for c in controllers) + " |")
    return lines


def _scale(rows: list[dict]) -> list[str]:
    """compare_scale: the overhead, the executors' throughput and the 10,000-cell run, one line each."""
    out = ["| measurement | figure |", "|---|---|"]
    for r in rows:
        if r["part"] == "overhead":
            out.append(f"| per cell, {r['cells']} cheap cells serially | bare rollout {r['bare_ms_per_cell']:.1f} ms, "
                       f"through compare() {r['compare_ms_per_cell']:.1f} ms |")
        elif r["part"] == "throughput":
            out.append(f"| {r['cells']} NMPC cells, {r['executor']} | {r['wall_s']:.1f} s, "
                       f"{r['speedup']:.2f}× serial |")
        else:
            out.append(f"| {r['cells']} cells ({r['ok']} ok), process pool, with a store | {r['wall_s']:.0f} s, "
                       f"{r['cells_per_s']:.0f} cells/s; peak memory {r['peak_rss_mb']:.0f} MB (largest worker "
                       f"{r['worker_peak_rss_mb']:.0f} MB); trajectories {r['trajectories_mb']:.0f} MB (in the store's "
                       f"files), table {r['table_mb']:.0f} MB in memory |")
    return out


def _gp_mpc(rows: list[dict]) -> list[str]:
    """One row per NMPC variant: deployed success, training episodes, learning time and time per step over seeds."""
    out = ["| NMPC on the GP mean | seeds | deployed success | training episodes that succeeded | interaction s | "
           "learning wall s (median) | failed steps of the deployed episode (median, range) | "
           "median ms/step (median, range) |", "|---|---|---|---|---|---|---|---|"]
    for solver in dict.fromkeys(r.get("solver", "ipopt") for r in rows):
        g = [r for r in rows if r.get("solver", "ipopt") == solver]
        ms = [r["median_ms"] for r in g]
        seeds = ", ".join(str(r["seed"]) for r in g)
        fs = [r["failed_steps"] for r in g if "failed_steps" in r]
        failed = f"{np.median(fs):.0f} ({min(fs):.0f}-{max(fs):.0f})" if len(fs) == len(g) else "–"
        out.append(f"| {solver} | {seeds} | {sum(bool(r['success']) for r in g)}/{len(g)} | "
                   f"{sum(int(sum(r['episode_success'])) for r in g)} of {sum(len(r['episode_success']) for r in g)} | "
                   f"{g[0]['interaction_s']:.0f} | {np.median([r['wall_s'] for r in g]):.0f} | {failed} | "
                   f"{np.median(ms):.0f} ({min(ms):.0f}-{max(ms):.0f}) |")
    return out


#: results drawn as a pivot table instead of one row per result row
PIVOTS = {"compare_default": _pivot, "compare_scale": _scale, "gp_mpc": _gp_mpc, "gp_mpc_qube": _gp_mpc}


def _kind(name: str) -> str:
    """The table kind of a result name: ``acados_anchor__q10`` is an ``acados_anchor`` table."""
    return name.split("__")[0]


def _acados_identity(result: dict) -> list[str]:
    i = result["settings"]["identity"]
    loop = ("agree to 1e-4 (max state difference " + f"{i['loop_max_state_diff']:.1e})" if i["loop_parts_at"] is None
            else f"part at step {i['loop_parts_at']} ({i['loop_diff_at_part']:.1e})")
    return [f"Identity check: one step from the same state and guess, the QP solved exactly on both sides, differs "
            f"by {i['step_exact_plan_diff']:.1e} over the whole plan ({i['step_exact_first_input_diff']:.1e} in the "
            f"first input); by the timed HPIPMs by {i['step_hpipm_plan_diff']:.1e}; the two HPIPM closed loops "
            f"{loop}.", ""]


#: sentences drawn from a result file's settings, above its table
NOTES = {"acados_anchor": _acados_identity}


def render(name: str, result: dict) -> str:
    settings = ", ".join(f"{k} {v}" for k, v in result["settings"].items() if not isinstance(v, dict))
    lines = [f"<!-- table: {name} -->",
             f"`{result['command']}` ({result['date']}, {result['machine']}, commit {result['commit']}; "
             f"{settings})", ""]
    if _kind(name) in NOTES:
        lines += NOTES[_kind(name)](result)
    if _kind(name) in PIVOTS:
        lines += PIVOTS[_kind(name)](result["rows"])
    else:
        cols = COLUMNS[_kind(name)]
        lines += ["| " + " | ".join(h for h, _, _ in cols) + " |", "|" + "---|" * len(cols)]
        for r in result["rows"]:
            cells = [fmt(key(r) if callable(key) else r[key]) for _, key, fmt in cols]
            lines.append("| " + " | ".join(c.replace("|", "\\|") for c in cells) + " |")
    return "\n".join(lines + ["<!-- end table -->"])


# ------------------------------------------------------------------------------------------ the headline
HEADLINE_BLOCK = re.compile(r"<!-- headline -->\n.*?<!-- end headline -->", re.S)


def _seeds(result: dict) -> tuple[str, str]:
    """(n, held out?) from a result's ``seeds`` setting: "N report seeds (A-B)" is held out, anything else not."""
    s = str(result["settings"].get("seeds", "?"))
    n = s.split()[0]
    return n, ("yes" if "report seeds" in s else "no (tuning seeds)")


def _ms2(v: float) -> str:
    return f"{v:.2f}" if v < 10 else f"{v:.0f}"


def _h_default(r: dict) -> str:
    rows = [x for x in r["rows"] if x["scenario"] == "mcpilco-cartpole/swing-up-5s" and x["controller"] != "zero"]
    return "; ".join(f"{x['controller']} {x['success']} at {_ms2(x['median_ms'])} ms per step" for x in rows)


def _h_acados(r: dict) -> str:
    rows = {x["solver"]: x for x in r["rows"]}
    a = rows["acados SQP-RTI (GN, HPIPM)"]
    c, p = rows["controlkit NMPC gn-rti (hpipm-direct), compiled"], rows["controlkit NMPC gn-rti (hpipm-direct)"]
    i = r["settings"]["identity"]
    return (f"the same OCP (exact first steps agree to {i['step_exact_plan_diff']:.0e}): controlkit's compiled "
            f"`gn-rti` {c['ratio_to_acados_wall']:.2f}× acados' wall per step ({c['median_ms']:.2f} against "
            f"{a['median_ms']:.2f} ms; p95 {c['p95_ms']:.2f} against {a['p95_ms']:.2f}), uncompiled "
            f"{p['ratio_to_acados_wall']:.2f}×; both swing up: {'yes' if a['held'] and c['held'] else 'no'}")


def _h_mbrl(r: dict) -> str:
    return "; ".join(f"{x['optimizer']} {x['success']} at {_ms2(x['median_ms'])} ms" for x in r["rows"])


def _h_merl(r: dict) -> str:
    rows = r["rows"]

    def each(key: str, fmt: str = "{:.2f}") -> str:
        return " / ".join(fmt.format(x[key]) for x in rows)

    sub = (f"; compiled on MERL's own subsets {each('subset_compiled_ratio')}×"
           if all(x.get("subset_compiled_ratio") is not None for x in rows) else "")
    return (f"N = {each('N', '{}')}: compiled {each('compiled_ratio')}× faster ({each('compiled_step_s')} against "
            f"{each('merl_step_s')} s per step), eager {each('eager_ratio')}×{sub}; GP fit, 1501 Adam epochs at "
            f"N = {rows[-1]['N']}: {rows[-1]['fit_adam_s']:.1f} s against {rows[-1]['merl_fit_adam_s']:.1f} s")


def _h_sampling(r: dict) -> str:
    out = []
    for problem in dict.fromkeys(x["problem"] for x in r["rows"]):
        rows = [x for x in r["rows"] if x["problem"] == problem and x["optimizer"] in ("cem", "mppi")]
        out.append(f"{problem}: " + ", ".join(f"{x['optimizer']} {x['success']} ({_ms2(x['median_ms'])} ms)"
                                              for x in rows))
    return "; ".join(out)


def _h_nmpc(r: dict) -> str:
    rows = [x for x in r["rows"] if x["solver"] in ("gn-rti", "ipopt")]
    return "; ".join(f"{s}: " + ", ".join(f"{x['solver']} {x['success']} ({_ms2(x['median_ms'])} ms)"
                                          for x in rows if x["scenario"] == s)
                     for s in dict.fromkeys(x["scenario"] for x in rows))


def _h_gpmpc(r: dict) -> str:
    out = []
    for solver in dict.fromkeys(x.get("solver", "ipopt") for x in r["rows"]):
        if solver.endswith("[casadi]"):
            continue  # the second implementation of the default: its section's table has it
        rows = [x for x in r["rows"] if x.get("solver", "ipopt") == solver]
        ok = sum(bool(x["success"]) for x in rows)
        out.append(f"{solver} {ok}/{len(rows)} at {np.median([x['median_ms'] for x in rows]):.0f} ms per step")
    return f"deployed after {r['rows'][0]['interaction_s']:.0f} s of interaction: " + "; ".join(out)


def _h_ur5(r: dict) -> str:
    last = [x for x in r["rows"] if x["controller"].startswith("MC-PILCO") and x["controller"].endswith("trial 1")]
    ct = next(x for x in r["rows"] if x["controller"].startswith("computed torque"))
    return (f"after the second trial ({last[0]['interaction_s']:g} s of interaction) {len(last)} seeds track to "
            f"{min(x['rmse'] for x in last):.4f}-{max(x['rmse'] for x in last):.4f} rad joint RMSE; computed torque "
            f"on MuJoCo's exact model {ct['rmse']:.4f} rad")


#: (question, result file, answer from it, anchor, section): the headline, every figure from a result file
HEADLINE = [
    ("Which controllers swing up the MC-PILCO cart-pole, at what cost per step?", "compare_default", _h_default,
     "–", "comparisons-the-default-controlkit-compare"),
    ("How does the NMPC compare with acados on the same problem?", "acados_anchor", _h_acados,
     "acados, side by side", "nonlinear-mpc-mc-pilco-cart-pole-swing-up"),
    ("How fast is the MC-PILCO particle step and GP fit against MERL's implementation?", "merl_anchor", _h_merl,
     "MERL's MC-PILCO, side by side", "mc-pilco-against-merls-implementation"),
    ("How do controlkit's CEM and MPPI compare with mbrl-lib's?", "mbrl_anchor", _h_mbrl,
     "mbrl-lib, side by side", "mbrl-libs-cem-and-mppi-side-by-side"),
    ("Which sampling optimisers swing up the pendulums on the true model?", "sampling_mpc", _h_sampling, "–",
     "sampling-mpc-on-the-true-model"),
    ("Does the NMPC swing up the other pendulums and centre the Ball Balancer?", "nmpc_pendulums", _h_nmpc, "–",
     "nonlinear-mpc-mc-pilco-cart-pole-swing-up"),
    ("How much data does GP-MPC need for the cart-pole swing-up?", "gp_mpc", _h_gpmpc, "–",
     "gp-mpc-on-the-cart-pole-and-qube-swing-ups"),
    ("Does MC-PILCO learn the UR5 tracking controller (Scenario 6)?", "mcpilco_ur5", _h_ur5, "–",
     "mc-pilco-on-the-ur5-scenario-6"),
]


def render_headline(results: Path) -> str:
    lines = ["<!-- headline -->", "| question | answer | n | held-out seeds | anchor | result file, date | section |",
             "|---|---|---|---|---|---|---|"]
    for question, name, answer, anchor, section in HEADLINE:
        path = results / f"{name}.json"
        if not path.exists():
            continue  # not measured yet: no row rather than a free-text one
        r = json.loads(path.read_text())
        if name == "acados_anchor":
            n, held = f"{r['settings']['steps'] * r['settings'].get('repeats', 1)} steps", "– (one problem)"
        elif name == "merl_anchor":
            n, held = f"{r['rows'][0]['n_steps']} steps per N", "– (the same data)"
        elif name in ("gp_mpc", "mcpilco_ur5") and "report seeds" not in str(r["settings"].get("seeds")):
            k = len({x["seed"] for x in r["rows"]}) if name != "mcpilco_ur5" else r["settings"]["runs"]
            n, held = str(k), f"no (seeds 0-{k - 1})"
        else:
            n, held = _seeds(r)
        lines.append(f"| {question} | {answer(r)} | {n} | {held} | {anchor} | `{name}.json`, {r['date']} | "
                     f"[section](#{section}) |")
    row = learners_table.headline(results / "learners")
    if row is not None:
        answer, n = row
        lines.append(f"| Which learners learn each plant, from how much interaction (the learners' comparison so "
                     f"far)? | {answer} | {n} | yes | – | "
                     f"`learners/cells/`, docs/learners.md | [section](#the-learners-comparison) |")
    return "\n".join(lines + ["<!-- end headline -->"])


def regenerate(text: str, results: Path = HERE / "results") -> str:
    """``text`` with every generated block rebuilt from its result file (a missing file is an error)."""
    def sub(m: re.Match) -> str:
        name = m["name"]
        if name == "learners":  # the learners' comparison: a store of cell records, not one result file
            return "\n".join(["<!-- table: learners -->", *learners_table.render(results / "learners"),
                              "<!-- end table -->"])
        path = results / f"{name}.json"
        if (_kind(name) not in COLUMNS and _kind(name) not in PIVOTS) or not path.exists():
            raise SystemExit(f"BENCHMARKS.md names table {name!r}, but {path} or its columns are missing")
        return render(name, json.loads(path.read_text()))

    text = HEADLINE_BLOCK.sub(lambda m: render_headline(results), text)
    return BLOCK.sub(sub, text)


LEARNERS_DOC = HERE.parent / "docs" / "learners.md"


def learners_doc(results: Path = HERE / "results") -> str:
    """docs/learners.md: the learners' comparison per scenario and controller, generated."""
    return "\n".join([
        "# The learners' comparison, per scenario and controller", "",
        "Generated by `python benchmarks/tables.py` from the cell records in `benchmarks/results/learners/` "
        "(`configs/learners.toml`, report seeds 100-109; run by `python benchmarks/learners.py`). Return: the "
        "scenario's reference reward over the evaluation episode (minus the cost where the plant has no reward), "
        "its interquartile mean over the finished seeds with a 95 % percentile-bootstrap interval. First success: "
        "the interaction seconds at a learner's first successful learning episode, median over the seeds that had "
        "one. Late calls: controller calls longer than the control period. ms per step and late calls are "
        "measured inside the cells, two one-thread workers on two shared cores, beside other work: upper "
        "bounds (the speed figures on a quiet machine are the dedicated benchmarks', e.g. "
        "`benchmarks/gp_mpc.py`). t/o: cells stopped at their wall budget (their controller at that moment is "
        "the one evaluated).", "",
        *learners_table.detail(results / "learners"), "",
        "## What it costs", "",
        "Cell seconds as measured here (2 shared cores, one thread per cell, beside other work); the cells "
        "of a controller not yet run are not estimated.", "",
        *learners_table.cost(results / "learners"), "",
        "![success against interaction, per scenario](figures/learners_data_efficiency.png)", "",
        "![the normalised cost score against interaction, per scenario](figures/learners_score_efficiency.png)", "",
        "![across scenarios: success rate, probability of improvement and performance profiles on the normalised "
        "cost](figures/learners_aggregate.png)", ""])


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--check", action="store_true")
    args = ap.parse_args()
    old = DOC.read_text()
    new = regenerate(old)
    doc = learners_doc()
    if args.check:
        stale = [p.name for p, text in ((DOC, new), (LEARNERS_DOC, doc)) if not p.exists() or p.read_text() != text]
        if stale:
            print(f"{', '.join(stale)} out of date: run python benchmarks/tables.py", file=sys.stderr)
            return 1
        return 0
    DOC.write_text(new)
    LEARNERS_DOC.write_text(doc)
    learners_table.figure(HERE.parent / "docs" / "figures" / "learners_data_efficiency.png")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
