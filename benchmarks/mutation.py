"""Mutation testing of the algorithm modules: does the test suite fail when the code is broken?

mutmut (a dev dependency) changes one thing at a time in the modules listed under
``[tool.mutmut] only_mutate`` in pyproject.toml (an operator, a constant, a comparison, a returned
value), runs the tests that cover the changed function, and records whether they failed ("killed")
or passed ("survived"). This script runs it and writes the score per module.

Usage:
  python benchmarks/mutation.py [--only controlkit.compare.stats] [--max-children 2]
                                [--json benchmarks/results/mutation.json]

``--only`` takes module names (comma-separated) and mutates just those; the default mutates every
configured module (hours on 2 cores: run it module by module). mutmut keeps its state in
``mutants/`` (git-ignored), so a second call continues where the first stopped and only reruns
mutants whose code or tests changed.
"""

from __future__ import annotations

import argparse
import collections
import datetime
import json
import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
MUTMUT = [sys.executable, "-m", "mutmut"]
LINE = re.compile(r"^\s+(?P<name>\S+): (?P<status>.+)$")
#: statuses that count as caught: the tests failed, crashed the test process (a mutant that hands a C
#: library a wrong size), or ran past mutmut's time limit (an endless loop)
CAUGHT = ("killed", "segfault", "timeout")
#: statuses that count against the score: the tests passed, or no test runs the changed code at all
UNCAUGHT = ("survived", "no tests")


def module_of(mutant: str) -> str:
    """``controlkit.compare.stats.x_iqm__mutmut_3`` -> ``controlkit.compare.stats`` (methods: ``xǁClassǁm``)."""
    return re.split(r"\.x[_ǁ]", mutant, maxsplit=1)[0]


def scores(results_text: str) -> dict[str, dict]:
    """Per module: counts by status, the score (caught / (caught + survived + untested)) and the uncaught names."""
    by: dict[str, collections.Counter] = collections.defaultdict(collections.Counter)
    survivors: dict[str, list[str]] = collections.defaultdict(list)
    for line in results_text.splitlines():
        m = LINE.match(line)
        if not m:
            continue
        mod, status = module_of(m["name"]), m["status"].strip()
        by[mod][status] += 1
        if status in UNCAUGHT:
            survivors[mod].append(m["name"])
    out = {}
    for mod, c in sorted(by.items()):
        caught = sum(c[s] for s in CAUGHT)
        judged = caught + sum(c[s] for s in UNCAUGHT)
        out[mod] = {"counts": dict(c), "caught": caught, "judged": judged,
                    "score": caught / judged if judged else None, "survivors": survivors[mod]}
    return out


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--only", default=None, help="module names to mutate, comma-separated (default: all configured)")
    ap.add_argument("--max-children", type=int, default=2)
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    patterns = [f"{m.strip()}.*" for m in args.only.split(",")] if args.only else []
    run = subprocess.run([*MUTMUT, "run", "--max-children", str(args.max_children), *patterns], cwd=ROOT)
    if run.returncode not in (0, 1):
        raise SystemExit(f"mutmut run failed (exit {run.returncode})")
    res = subprocess.run([*MUTMUT, "results", "--all", "true"], cwd=ROOT, capture_output=True, text=True, check=True)
    table = scores(res.stdout)
    if args.only:
        wanted = {m.strip() for m in args.only.split(",")}
        table = {k: v for k, v in table.items() if k in wanted}
    unjudged = [k for k, v in table.items() if not v["judged"]]
    if unjudged:  # mutmut stopped before testing (its first, unmutated test run failed): nothing to record
        raise SystemExit(f"no mutant of {unjudged} was tested (did the unmutated tests pass in mutants/?); "
                         "nothing written")
    print("| module | mutants judged | caught | score | survived | other |\n|---|---|---|---|---|---|")
    for mod, r in table.items():
        other = {k: v for k, v in r["counts"].items() if k not in (*CAUGHT, *UNCAUGHT)}
        score = "–" if r["score"] is None else f"{100 * r['score']:.0f} %"
        print(f"| {mod} | {r['judged']} | {r['caught']} | {score} | {len(r['survivors'])} | {other} |")
    if args.json:
        sys.path.insert(0, str(Path(__file__).parent))
        import _result

        path = Path(args.json)
        old = json.loads(path.read_text()) if path.exists() else {"rows": []}
        # each row keeps the commit and date it was measured at (a run of some modules keeps the others' rows)
        kept = [{"measured": f"{old.get('date', '?')}, {old.get('commit', '?')}", **r} if "measured" not in r else r
                for r in old["rows"] if r["module"] not in table]
        now = f"{datetime.date.today().isoformat()}, {_result._commit()}"
        rows = kept + [{"module": k, "measured": now, **v} for k, v in table.items()]
        _result.save(path, sorted(rows, key=lambda r: r["module"]), max_children=args.max_children)
    return table


if __name__ == "__main__":
    main()
