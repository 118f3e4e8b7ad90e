"""compare() at scale and its throughput: memory and time of many cheap cells; speed-up of the executors.

Scale: ``zero`` and ``lqr`` on ``qube/balance`` and ``mcpilco-cartpole/balance`` over ``--seeds`` seeds
(2500: 10,000 cells), on a process pool of ``--workers``, with a store; reported: wall-clock, cells
per second, the peak resident memory of this process and of the largest worker, and the results'
own size. Overhead: the same cells' bare ``rollout`` (plant, controller and simulator built as
``compare`` builds them) against ``compare`` serially, on the first ``--overhead-cells`` cells.

Throughput: ``--throughput-cells`` cells of NMPC (``gn-rti``, horizon 50) on the Qube's wide
balance (about 0.2 s each) serially, on a process pool and on a Dask LocalCluster, each with
``--workers`` workers of one thread.

Usage: python benchmarks/compare_scale.py [--seeds 2500] [--workers 2] [--json OUT.json]
"""

from __future__ import annotations

import argparse
import os
import resource
import sys
import tempfile
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")

from concurrent.futures import ProcessPoolExecutor

import _result  # the sibling module (this folder is on sys.path when a script runs)

from controlkit.compare import ControllerSpec, compare, plan
from controlkit.compare.cells import cell_rngs
from controlkit.rollout import rollout
from controlkit.scenarios import build

SCALE_SCN = ["qube/balance", "mcpilco-cartpole/balance"]
SCALE_CTL = ["zero", "lqr"]
METRICS = ["success", "total_cost"]


def _rss_mb(who: int) -> float:
    return resource.getrusage(who).ru_maxrss / 1024  # Linux: kilobytes


def scale(seeds: int, workers: int) -> dict:
    with tempfile.TemporaryDirectory() as d, ProcessPoolExecutor(workers) as ex:
        t0 = time.perf_counter()
        res = compare(SCALE_SCN, SCALE_CTL, seeds=seeds, metrics=METRICS, executor=ex, store=os.path.join(d, "s"),
                      progress=True)
        wall = time.perf_counter() - t0
        # the trajectories stay in the store's files (read here, before it is removed)
        traj_mb = sum(tr.t.nbytes + tr.x.nbytes + tr.u.nbytes for tr in res.trajectories.values()) / 2**20
    n = len(res.cells)
    return {"part": "scale", "cells": n, "ok": int((res.cells["status"] == "ok").sum()), "wall_s": wall,
            "cells_per_s": n / wall, "peak_rss_mb": _rss_mb(resource.RUSAGE_SELF),
            "worker_peak_rss_mb": _rss_mb(resource.RUSAGE_CHILDREN), "trajectories_mb": traj_mb,
            "table_mb": float(res.frame.memory_usage(deep=True).sum()) / 2**20}


def overhead(n_cells: int) -> dict:
    cells = plan(SCALE_SCN, SCALE_CTL, seeds=max(1, n_cells // 4), metrics=METRICS)[:n_cells]
    t0 = time.perf_counter()
    for spec in cells:  # what a cell does, without compare's bookkeeping
        built = build(spec.scenario)
        ep_rng, ctl_rng, reset_seed = cell_rngs(spec.scenario.name, spec.controller.name, spec.seed)
        c = spec.controller.make_factory()(built.plant, built.sim, built.task, ctl_rng)
        rollout(built.sim, c, built.task, rng=ep_rng, seed=reset_seed, estimator=built.estimator())
    bare = time.perf_counter() - t0
    t0 = time.perf_counter()
    compare(SCALE_SCN, SCALE_CTL, seeds=max(1, n_cells // 4), metrics=METRICS, progress=False)
    full = time.perf_counter() - t0
    return {"part": "overhead", "cells": len(cells), "bare_ms_per_cell": 1e3 * bare / len(cells),
            "compare_ms_per_cell": 1e3 * full / len(cells)}


THROUGHPUT_CTL = [ControllerSpec(name="nmpc", settings={"solver": "gn-rti", "horizon": 50})]


def _warm_up() -> None:
    """One cell of the throughput's kind in this worker (imports, plugin loading, first builds)."""
    from controlkit.compare.cells import run_cell

    run_cell(plan(["qube/balance"], THROUGHPUT_CTL, seeds=[9999], metrics=METRICS)[0])


def throughput(n_cells: int, workers: int) -> list[dict]:
    ctl, scn = THROUGHPUT_CTL, ["qube/balance"]
    _warm_up()  # the serial run warm too, as the pool's forked workers are
    kw = {"seeds": n_cells, "metrics": METRICS, "progress": False}
    rows = []
    t0 = time.perf_counter()
    serial = compare(scn, ctl, **kw)
    base = time.perf_counter() - t0
    rows.append({"part": "throughput", "executor": "serial", "cells": n_cells, "wall_s": base, "speedup": 1.0,
                 "ms_per_cell": 1e3 * float(serial.cells["wall_s"].median())})
    with ProcessPoolExecutor(workers) as ex:
        t0 = time.perf_counter()
        compare(scn, ctl, executor=ex, **kw)
        w = time.perf_counter() - t0
    rows.append({"part": "throughput", "executor": f"process pool ({workers})", "cells": n_cells, "wall_s": w,
                 "speedup": base / w})
    try:
        import distributed
    except ImportError:
        return rows
    with distributed.LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cl, distributed.Client(cl) as client:
        client.run(_warm_up)  # workers up, with controlkit imported, before the clock starts (a forked pool
        # inherits the imports; Dask's workers are fresh interpreters)
        t0 = time.perf_counter()
        compare(scn, ctl, executor=client, **kw)
        w = time.perf_counter() - t0
    rows.append({"part": "throughput", "executor": f"Dask LocalCluster ({workers})", "cells": n_cells,
                 "wall_s": w, "speedup": base / w})
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", type=int, default=2500)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--overhead-cells", type=int, default=200)
    ap.add_argument("--throughput-cells", type=int, default=40)
    ap.add_argument("--parts", default="overhead,throughput,scale", help="which parts to run (comma-separated)")
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    parts = set(args.parts.split(","))
    rows = ([overhead(args.overhead_cells)] if "overhead" in parts else []) + \
        (throughput(args.throughput_cells, args.workers) if "throughput" in parts else []) + \
        ([scale(args.seeds, args.workers)] if "scale" in parts else [])
    for r in rows:
        print({k: (round(v, 3) if isinstance(v, float) else v) for k, v in r.items()}, file=sys.stderr)
    if args.json:
        _result.save(args.json, rows, seeds=args.seeds, workers=args.workers)


if __name__ == "__main__":
    main()
