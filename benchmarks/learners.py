"""The learners' comparison (configs/learners.toml), run part by part into a store kept in git.

The store is ``benchmarks/results/learners``: each finished cell's record (metrics, status, the
learner's per-trial and per-evaluation log) lands in ``cells/`` as it finishes and is committed;
the trajectories and the learners' run directories beside them are not (.gitignore). A rerun
skips the finished cells, so the matrix can be run in as many parts as it needs; ``--only`` runs
some controllers (cheap ones first). ``python benchmarks/tables.py`` builds BENCHMARKS' tables and
figures from the records.

The same cells as ``controlkit compare configs/learners.toml --out DIR --resume`` (same settings,
same seeds, same numbers); this script only puts the store where git keeps it.

Usage: python benchmarks/learners.py [--only NAME ...] [--workers 2] [--seeds A..B] [--list] [--drop-stale]
"""

from __future__ import annotations

import argparse
import collections
import dataclasses
import json
import os
import sys
from pathlib import Path

for _v in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
    os.environ.setdefault(_v, "1")
os.environ.setdefault("MUJOCO_GL", "egl")

from controlkit.compare import compare  # noqa: E402
from controlkit.compare.config import load_config, parse_seeds  # noqa: E402
from controlkit.compare.run import plan  # noqa: E402

ROOT = Path(__file__).resolve().parent
CONFIG = ROOT.parent / "configs" / "learners.toml"
STORE = ROOT / "results" / "learners"


def _state(cell) -> str:
    """``done``, ``to do`` or ``stale`` (a record whose fingerprint is not the cell's: other settings)."""
    f = STORE / "cells" / f"{cell.slug}.json"
    if not f.is_file():
        return "to do"
    try:
        fp = json.loads(f.read_text()).get("fingerprint")
    except (json.JSONDecodeError, OSError):
        return "to do"  # a damaged record runs again
    return "done" if fp in (cell.fingerprint(), cell.legacy_fingerprint()) else "stale"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", nargs="*", default=None, help="controller names to run (default: all, in order)")
    ap.add_argument("--seeds", default=None, help="only these of each controller's seeds, 'A..B'")
    ap.add_argument("--scenarios", nargs="*", default=None, help="only these of the config's scenarios")
    ap.add_argument("--workers", type=int, default=2, help="process-pool workers (1: serial, in this process)")
    ap.add_argument("--list", action="store_true", help="list the cells, done, to do and stale, and exit")
    ap.add_argument("--drop-stale", action="store_true",
                    help="remove the records of cells computed with other settings (a changed default), and exit")
    args = ap.parse_args()
    cfg = load_config(CONFIG)
    ctls = cfg.controllers
    if args.only:
        names = {c.name for c in ctls}
        bad = sorted(set(args.only) - names)
        if bad:
            print(f"learners.py: unknown controller(s) {bad}; the config has {sorted(names)}", file=sys.stderr)
            return 2
        ctls = [c for c in ctls if c.name in args.only]
    scns = cfg.scenarios
    if args.scenarios:
        bad = sorted(set(args.scenarios) - {s.name for s in scns})
        if bad:
            print(f"learners.py: unknown scenario(s) {bad}; the config has {[s.name for s in scns]}", file=sys.stderr)
            return 2
        scns = [s for s in scns if s.name in args.scenarios]
        ctls = [c if c.scenarios is None else
                dataclasses.replace(c, scenarios=tuple(x for x in c.scenarios if x in args.scenarios))
                for c in ctls if c.scenarios is None or set(c.scenarios) & set(args.scenarios)]
    cells = plan(scns, ctls, cfg.seeds, metrics=cfg.metrics, order=cfg.order)
    keep = set(parse_seeds(args.seeds)) if args.seeds else None
    state = {c.slug: _state(c) for c in cells}
    stale = [c for c in cells if state[c.slug] == "stale"]
    if args.drop_stale:
        for c in stale:  # the history keeps them (git); the store can then run them again
            for ext in (".json", ".npz"):
                (STORE / "cells" / f"{c.slug}{ext}").unlink(missing_ok=True)
            print(f"dropped {c.slug} (computed with other settings)")
        return 0
    if args.list:
        tally = collections.Counter((c.controller.name, state[c.slug]) for c in cells)
        for name in dict.fromkeys(c.controller.name for c in cells):
            print(f"{name:18s} {tally[(name, 'done')]:4d} done  {tally[(name, 'to do')]:4d} to do"
                  + (f"  {tally[(name, 'stale')]:4d} stale" if tally[(name, "stale")] else ""))
        if stale:
            print(f"{len(stale)} cells were computed with other settings (stale): --drop-stale removes them")
        return 0
    seeds = [s for s in cfg.seeds if keep is None or s in keep] or cfg.seeds[:1]
    ctls = [c if c.seeds is None or keep is None else
            type(c)(**{**vars(c), "seeds": tuple(s for s in c.seeds if s in keep) or None}) for c in ctls]
    if keep is not None:
        ctls = [c for c in ctls if c.seeds is None or set(c.seeds) & keep]
    from concurrent.futures import ProcessPoolExecutor

    ex = ProcessPoolExecutor(args.workers) if args.workers > 1 else None
    try:
        res = compare(scns, ctls, seeds, metrics=cfg.metrics, executor=ex, store=STORE, order=cfg.order)
    finally:
        if ex is not None:
            ex.shutdown()
    print(res)
    for r in res.failed.itertuples(index=False):
        print(f"failed: {r.scenario} · {r.controller} · seed {r.seed}: {r.error}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
