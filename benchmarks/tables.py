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

HERE = Path(__file__).resolve().parent
DOC = HERE.parent / "BENCHMARKS.md"
BLOCK = re.compile(r"<!-- table: (?P<name>[\w-]+) -->\n.*?<!-- end table -->", re.S)


def _ms(v: float) -> str:
    return f"{v:.2f}"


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
    "mcpilco_ur5": [("controller", "controller", str), ("joint RMSE rad", "rmse", lambda v: f"{v:.4f}"),
                    ("tracking cost (sum of 201)", "cost", _ms),
                    ("interaction s", "interaction_s", lambda v: "–" if v is None else f"{v:g}"),
                    ("learning s", "learning_s", lambda v: "–" if v is None else f"{v:.0f}")],
    "gp_mpc": [("seed", "seed", str), ("rollouts", "rollouts", str),
               ("interaction s", "interaction_s", lambda v: f"{v:.0f}"),
               ("learning wall s", "wall_s", lambda v: f"{v:.0f}"),
               ("training episodes that succeeded", "episode_success",
                lambda v: f"{int(sum(v))} of {len(v)}"),
               ("deployed success", "success", lambda v: "yes" if v else "no"),
               ("median ms/step", "median_ms", lambda v: f"{v:.0f}")],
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


#: results drawn as a pivot table instead of one row per result row
PIVOTS = {"compare_default": _pivot}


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


def regenerate(text: str, results: Path = HERE / "results") -> str:
    """``text`` with every generated block rebuilt from its result file (a missing file is an error)."""
    def sub(m: re.Match) -> str:
        name = m["name"]
        path = results / f"{name}.json"
        if (_kind(name) not in COLUMNS and _kind(name) not in PIVOTS) or not path.exists():
            raise SystemExit(f"BENCHMARKS.md names table {name!r}, but {path} or its columns are missing")
        return render(name, json.loads(path.read_text()))

    return BLOCK.sub(sub, text)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--check", action="store_true")
    args = ap.parse_args()
    old = DOC.read_text()
    new = regenerate(old)
    if args.check:
        if new != old:
            print("BENCHMARKS.md is out of date: run python benchmarks/tables.py", file=sys.stderr)
            return 1
        return 0
    DOC.write_text(new)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
