"""``controlkit compare`` and ``controlkit report``: comparisons from the command line."""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
from concurrent.futures import Executor
from pathlib import Path
from typing import Any

from .cli_common import UsageError, check_writable
from .core.errors import ConfigError, UnknownNameError
from .core.rundir import LOCK_NAME, RunDirError, RunLock

__all__ = ["add_parsers", "cmd_compare", "cmd_report"]


def cli_seeds(text: str) -> list[int]:
    """``--seeds``: a bare count (``"5"`` -> 0..4, as ``seeds = 5`` in a config) or ``"A..B"`` (inclusive)."""
    from .compare.config import parse_seeds

    if text.strip().isdigit():
        return parse_seeds(int(text))
    return parse_seeds(text)


def available_cores() -> int:
    """The cores this process may run on (its CPU affinity), at least 1."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):  # no affinity on this platform
        return os.cpu_count() or 1


def _executor(args: argparse.Namespace) -> tuple[Any, Any]:
    """(executor, closer) for --executor serial|process|dask."""
    if args.workers is not None and args.workers < 1:
        raise UsageError(f"--workers must be >= 1, got {args.workers}")
    if args.scheduler and args.executor != "dask":
        raise UsageError("--scheduler needs --executor dask")
    workers = args.workers or available_cores()
    if args.executor == "serial" or (args.executor == "auto" and workers < 2):
        return None, None
    if args.executor == "auto":
        args.executor = "process"
    if args.executor == "process":
        from concurrent.futures import ProcessPoolExecutor

        ex = ProcessPoolExecutor(max_workers=workers)
        return ex, ex.shutdown
    try:
        from distributed import Client, LocalCluster
    except ImportError:
        raise UsageError("--executor dask needs dask.distributed: pip install 'controlkit[dist]'") from None
    if args.scheduler:
        try:
            client = Client(args.scheduler, timeout="10s")
        except OSError as exc:
            raise UsageError(f"cannot reach the Dask scheduler at {args.scheduler}: {exc}") from None
        return client, client.close
    cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None)
    client = Client(cluster)

    def close() -> None:
        client.close()
        cluster.close()
    return client, close


def cmd_compare(args: argparse.Namespace) -> int:
    """Run a comparison (a TOML config, or the embedded default); write the results and the report."""
    from .compare.config import load_config

    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise UsageError(f"--out {out} is a file; give a directory")
    _check_out(out)
    if (out / "results.csv").exists() and not args.resume:
        raise UsageError(f"{out} already holds a comparison; pass --resume to finish or extend it, or choose "
                         "another --out")
    try:  # every problem of the config is bad input: exit 2, before a cell runs
        cfg = load_config(args.config)
        seeds = cli_seeds(args.seeds) if args.seeds is not None else cfg.seeds
        if args.seeds is not None:  # --seeds stands for every controller, those with seeds of their own too
            cfg = dataclasses.replace(cfg, controllers=[dataclasses.replace(c, seeds=None) for c in cfg.controllers])
    except (ConfigError, UnknownNameError) as exc:
        raise UsageError(str(exc)) from None
    created = not out.exists()
    store = out / "store"
    if store.exists() and not args.resume and any((store / "cells").glob("*.json")):
        raise UsageError(f"{out} holds cells of an interrupted comparison; pass --resume to continue it")
    check_writable(out)
    try:
        lock = RunLock(out, what="comparison").acquire()  # the results directory's writer, beside its store's
    except RunDirError as exc:
        raise UsageError(str(exc)) from None
    try:
        return _run_compare(args, cfg, seeds, out, store, created)
    finally:
        lock.release()
        if created and out.is_dir() and not any(out.iterdir()):
            out.rmdir()  # refused before anything was written: leave no trace


def _check_out(out: Path) -> None:
    """Refuse an --out that holds files other than a comparison's (the user's would be mixed in)."""
    from .compare.results import results_dir
    from .compare.run import store_dir

    try:
        if (out / "config.json").exists() or not (out / "store").is_dir():
            results_dir(out).holds_run()
        else:  # an interrupted comparison: only its store so far
            extra = [p.name for p in out.iterdir() if p.name not in ("store", LOCK_NAME)]
            if extra:
                raise RunDirError(f"{out} holds {extra[:3]} beside an interrupted comparison's store; choose "
                                  "another --out")
            store_dir(out / "store").holds_run()
    except RunDirError as exc:
        raise UsageError(str(exc)) from None


def _run_compare(args: argparse.Namespace, cfg: Any, seeds: list[int], out: Path, store: Path, created: bool) -> int:
    from .compare import compare
    from .compare.plots import start_figures
    from .compare.report import format_table, write_report

    executor, close = _executor(args)
    try:
        try:
            res = compare(cfg.scenarios, cfg.controllers, seeds, metrics=cfg.metrics, executor=executor, store=store,
                          progress=not args.quiet, order=cfg.order)
        except (ConfigError, UnknownNameError) as exc:  # checked before any cell runs (or the store is another's)
            raise UsageError(str(exc)) from None
        except KeyboardInterrupt:
            n = len(list((store / "cells").glob("*.json"))) if store.exists() else 0
            print(f"controlkit: interrupted; {n} finished cells are kept in {store}; rerun the same command with "
                  "--resume to continue", file=sys.stderr)
            return 130
        res.config["title"] = cfg.title
        # the figures are drawn on the cells' process pool while the results are saved here (a Dask
        # cluster's workers may not see this disk: drawn here then)
        figures = False if args.no_figures else start_figures(
            res, out / "figures", executor=executor if isinstance(executor, Executor) else None)
        res.save(out, overwrite=True)
        md, page = write_report(res, out, title=cfg.title, figures=figures)
    finally:
        if close is not None:
            close()
    import pandas as pd

    with pd.option_context("display.width", 200, "display.max_columns", 20, "display.max_colwidth", 40):
        have = set(res.frame.loc[res.frame["value"].notna(), "metric"])
        for m in ("success", "total_cost", "tracking_rmse"):
            if m in have:
                print(f"\n{m} (mean over {len(seeds)} seeds [95 % bootstrap interval]):")
                t = format_table(res, m)
                t = t.loc[(t != "").any(axis=1), (t != "").any(axis=0)]
                print(t.replace("", "–").to_string())
        if "compute_median_s" in have:
            print("\nmedian milliseconds per controller call (mean over seeds):")
            ms = (1e3 * res.table("compute_median_s")).dropna(how="all").dropna(axis=1, how="all")
            print(ms.map(lambda v: "–" if v != v else f"{v:.3g}").to_string())
    if len(res.timed_out):
        print(f"\n{len(res.timed_out)} cells stopped at their wall budget (their controller then was evaluated):")
        for r in res.timed_out.itertuples(index=False):
            print(f"  {r.scenario} · {r.controller} · seed {r.seed}: after {r.wall_s:.0f} s")
    if len(res.failed):
        print(f"\n{len(res.failed)} cells failed:")
        for r in res.failed.itertuples(index=False):
            print(f"  {r.scenario} · {r.controller} · seed {r.seed}: {r.error}")
    print(f"\nwrote {out / 'results.csv'}, {md} and {page}")
    return 0


def cmd_report(args: argparse.Namespace) -> int:
    """Write the Markdown + HTML report of a saved comparison."""
    from .compare import Results
    from .compare.report import write_report

    try:
        res = Results.load(args.dir)
    except (FileNotFoundError, ConfigError) as exc:  # missing or damaged files: one line naming the file
        raise UsageError(str(exc)) from None
    md, page = write_report(res, args.dir, figures=not args.no_figures)
    print(f"wrote {md} and {page}")
    return 0


def add_parsers(sub: Any) -> None:
    """Add the ``compare`` and ``report`` subcommands to ``sub`` (argparse sub-parsers)."""
    c = sub.add_parser("compare", help="compare controllers on scenarios over seeds (default: the embedded comparison)",
                       description="Run every controller on every scenario for every seed; write results.csv (tidy), "
                                   "summary.csv, cells.csv, trajectories/, report.md and report.html into --out.")
    c.add_argument("config", nargs="?", default=None, help="TOML config (default: the embedded default comparison)")
    c.add_argument("--out", default="compare_out", help="output directory (default: compare_out)")
    c.add_argument("--seeds", default=None,
                   help="override the config's seeds: a count (5 runs 0..4) or 'A..B' (inclusive; '3..3' runs seed 3 "
                        "alone)")
    c.add_argument("--executor", choices=["auto", "serial", "process", "dask"], default="auto",
                   help="auto (default): a process pool with one worker per core this process may use (one BLAS "
                        "and torch thread each), serial on one core; serial: in this process")
    c.add_argument("--workers", type=int, default=None,
                   help="process or local Dask workers (default: the cores this process may use)")
    c.add_argument("--scheduler", default=None, help="address of a running Dask scheduler (with --executor dask)")
    c.add_argument("--resume", action="store_true", help="skip the cells already finished in --out")
    c.add_argument("--no-figures", action="store_true", help="tables only")
    c.add_argument("--quiet", action="store_true", help="no progress bar")
    c.set_defaults(func=cmd_compare)

    r = sub.add_parser("report", help="write report.md and report.html of a saved comparison")
    r.add_argument("dir", help="directory written by controlkit compare (or Results.save)")
    r.add_argument("--no-figures", action="store_true")
    r.set_defaults(func=cmd_report)
