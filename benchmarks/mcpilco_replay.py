"""Continue saved MC-PILCO runs from a given trial with the current code and settings.

Usage: python benchmarks/mcpilco_replay.py SOURCE [SOURCE ...] --from-trial K [--seeds 0 1] [--fast]
                                           [--scenario cartpole-se-p2] [--trials 5] [--jobs 2] [--smoke]
                                           [--drop-inputs STATE ...] [--symmetry none|odd]
                                           [--set KEY=VALUE ...] [--set-from-trial J] [--[no-]keep-previous]
                                           --out DIR

For each seed, the first K trials of SOURCE/seed_N (its exploration, config, trial directories and
summary rows) are copied to DIR/seed_N and the run is resumed (``resume=True``) with the current
scenario settings, so trials K, K+1, ... are run by the current code. Because every trial draws
from its own seed and resuming is exact, this equals a full run of a configuration whose first K
trials are those of the source run (the script refuses when the source's settings of those trials,
or any setting they depend on, differ from the current ones). Per seed it reports the new trials
and a whole-seed wall-clock: the source's wall-clock less the source's fit + policy seconds of the
replaced trials, plus the replay's (an upper bound: the replaced trials' plant rollouts and saving,
about a second each, are counted twice); a source that is itself a replay contributes its own
whole-seed figure.

``--set KEY=VALUE`` overrides policy-optimisation settings of the replayed trials; with
``--set-from-trial J`` (J <= K) the overrides hold from trial J on, and the reused trials J..K-1 must
have run with them (e.g. continue a replay whose trial 2 ran with ``--set sampling=paths``).
The `fast` schedule compiles its particle step; a run saved with an eager step is replayed with
``--fast --set compile=false`` (its saved settings say ``compile: false`` or nothing). The `fast`
schedule of ``cartpole-se-p2`` learns odd GPs; a run saved with plain GPs is replayed with
``--fast --symmetry none``.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import time
from pathlib import Path

from mcpilco_cartpole import map_jobs  # the sibling benchmark (this folder is on sys.path when run)

os.environ.setdefault("OMP_NUM_THREADS", "1")


def _trial_settings(cfg: dict, trial: int, sets: dict | None = None) -> dict:
    """The settings trial ``trial`` runs with under config dict ``cfg`` (and ``--set`` overrides)."""
    from controlkit.controllers.mcpilco.config import MCPilcoConfig

    # normalise through the dataclasses so that settings added since (at their defaults) compare equal
    cfg = MCPilcoConfig.from_dict(cfg).to_dict()
    d = {key: v for key, v in cfg.items() if key not in ("policy_opt", "first_policy_opt", "n_trials")}
    d["policy_opt"] = {**(cfg["first_policy_opt"] if trial == 0 and cfg["first_policy_opt"] else cfg["policy_opt"]),
                       **(sets or {})}
    return d


def _ran_with(src: Path, trial: int) -> dict:
    """The settings trial ``trial`` of run directory ``src`` ran with.

    A run made by this script has DIR/replay.json beside it: its config holds for every trial (the
    reused ones were checked equal to it), its overrides for the trials it replayed.
    """
    replay = src.parent / "replay.json"
    if replay.exists():
        r = json.loads(replay.read_text())
        sets = r.get("set_for_replayed_trials") if trial >= r.get("set_from_trial", r["from_trial"]) else None
        return _trial_settings(r["config"], trial, sets)
    return _trial_settings(json.loads((src / "config.json").read_text())["config"], trial)


def prepare(src: Path, dst: Path, k: int, current: dict, sets: dict | None = None, set_from: int | None = None) -> dict:
    """Copy the first ``k`` trials of ``src`` to ``dst``; return the source's summary rows.

    Reused trials from ``set_from`` on are checked against the current settings with ``sets``.
    """
    set_from = k if set_from is None else set_from
    summary = json.loads((src / "summary.json").read_text())
    rule_changed = False
    for t in range(k):
        old, new = _ran_with(src, t), _trial_settings(current, t, sets if t >= set_from else None)
        if old != new:
            diff = sorted(key for key in set(old) | set(new) if old.get(key) != new.get(key))
            rows = summary["trials"]
            if diff == ["keep_previous"] and (t == 0 or (t < len(rows) and rows[t].get("kept_previous") is False)):
                rule_changed = True
                continue  # the rule did not apply in this trial: it ran as it would have without it
            if "policy_opt" in diff:
                diff += sorted(f"policy_opt.{f}" for f in set(old["policy_opt"]) | set(new["policy_opt"])
                               if old["policy_opt"].get(f) != new["policy_opt"].get(f))
            raise SystemExit(f"{src}: trial {t} ran with settings that differ from the current ones in {diff}")
    if len(summary["trials"]) < k:
        raise SystemExit(f"{src} has {len(summary['trials'])} finished trials, fewer than --from-trial {k}")
    if dst.exists():
        raise SystemExit(f"{dst} exists; choose a fresh --out")
    dst.mkdir(parents=True)
    for name in ("exploration.npz", "config.json"):
        shutil.copy2(src / name, dst / name)
    if rule_changed:  # the replay's run directory says the rule it runs with (its resume checks it)
        cfg = json.loads((dst / "config.json").read_text())
        cfg["config"]["keep_previous"] = current["keep_previous"]
        (dst / "config.json").write_text(json.dumps(cfg, indent=2))
    for t in range(k):
        shutil.copytree(src / f"trial_{t:02d}", dst / f"trial_{t:02d}")
    rows = summary["trials"]
    (dst / "summary.json").write_text(json.dumps({**summary, "trials": rows[:k]}, indent=2))
    return {"source_trials": rows}


def _parse_sets(items: list[str]) -> dict:
    out = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep:
            raise SystemExit(f"--set wants KEY=VALUE, got {item!r}")
        try:
            out[key] = json.loads(value)
        except json.JSONDecodeError:
            out[key] = value
    return out


def run_seed(args: tuple) -> dict:
    seed, scenario, fast, smoke, trials, out, set_from, sets, drop, symmetry, keep = args
    import dataclasses

    import torch

    torch.set_num_threads(1)
    from controlkit.controllers.mcpilco.config import MCPilcoConfig
    from controlkit.controllers.mcpilco.experiments import build

    sim, task, trainer = build(scenario, fast_run=fast, smoke_run=smoke, n_trials=trials, drop_inputs=drop,
                               symmetry=symmetry, keep_previous=keep)
    if sets:
        override = dataclasses.replace(trainer.config.policy_opt, **sets)

        @dataclasses.dataclass(frozen=True, kw_only=True)
        class FromTrial(MCPilcoConfig):
            """Trials >= set_from (the replayed ones by default) optimise with the --set overrides."""

            def policy_opt_for(self, trial: int):
                return override if trial >= set_from else super().policy_opt_for(trial)

        trainer.config = FromTrial(**{f.name: getattr(trainer.config, f.name)
                                      for f in dataclasses.fields(MCPilcoConfig)})
    t0 = time.perf_counter()
    _, res = trainer.fit(sim, task, seed=seed, run_dir=Path(out) / f"seed_{seed}", resume=True, progress=False)
    return {"seed": seed, "trials": res.trials, "wall_s": time.perf_counter() - t0}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("sources", nargs="+", help="benchmark output folders holding seed_N run directories")
    ap.add_argument("--from-trial", type=int, required=True)
    ap.add_argument("--seeds", type=int, nargs="*", help="default: every seed_N found in the sources")
    ap.add_argument("--scenario", default="cartpole-se-p2")
    ap.add_argument("--fast", action="store_true")
    ap.add_argument("--smoke", action="store_true", help="smoke-sized settings (to try the script)")
    ap.add_argument("--trials", type=int, default=5)
    ap.add_argument("--jobs", type=int, default=1)
    ap.add_argument("--out", required=True)
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="policy-optimisation setting for the replayed trials only (an experiment, e.g. "
                         "lr=0.02, or a JSON value such as stall={\"steps\": 100}); recorded in DIR/replay.json")
    ap.add_argument("--set-from-trial", type=int, default=None, metavar="J",
                    help="the --set overrides hold from trial J <= --from-trial on; the reused trials J.. "
                         "must have run with them (default: --from-trial)")
    ap.add_argument("--drop-inputs", nargs="+", default=None, metavar="STATE",
                    help="states left out of the GP inputs in every trial, as the source ran "
                         "(benchmarks/mcpilco_cartpole.py --drop-inputs)")
    ap.add_argument("--symmetry", choices=["none", "odd"], default=None,
                    help="the GPs' symmetry in every trial, as the source ran "
                         "(benchmarks/mcpilco_cartpole.py --symmetry)")
    ap.add_argument("--keep-previous", action=argparse.BooleanOptionalAction, default=None,
                    help="MCPilcoConfig.keep_previous in every trial (default: the preset's); a reused trial that "
                         "ran with the other choice is accepted where the rule did not apply in it")
    args = ap.parse_args()
    from controlkit.controllers.mcpilco.experiments import build

    drop = None if args.drop_inputs is None else tuple(args.drop_inputs)
    current = build(args.scenario, fast_run=args.fast, smoke_run=args.smoke, n_trials=args.trials,
                    drop_inputs=drop, symmetry=args.symmetry, keep_previous=args.keep_previous)[2].config.to_dict()
    sets = _parse_sets(args.set)
    import dataclasses

    from controlkit.controllers.mcpilco.config import PolicyOptConfig

    known = {f.name for f in dataclasses.fields(PolicyOptConfig)}
    if set(sets) - known:
        raise SystemExit(f"--set: unknown policy-optimisation settings {sorted(set(sets) - known)}; "
                         f"known: {sorted(known)}")
    PolicyOptConfig(**{**current["policy_opt"], **sets})  # range checks before any copying
    found: dict[int, tuple[Path, float | None]] = {}
    for s in args.sources:
        res = Path(s) / "results.json"
        # a replay's results carry its whole-seed figure; a plain benchmark's wall_s is the whole seed
        walls = ({r["seed"]: r.get("seed_wall_s", r["wall_s"]) for r in json.loads(res.read_text())}
                 if res.exists() else {})
        for d in sorted(Path(s).glob("seed_*")):
            found[int(d.name.split("_")[1])] = (d, walls.get(int(d.name.split("_")[1])))
    seeds = args.seeds if args.seeds else sorted(found)
    missing = [s for s in seeds if s not in found]
    if missing:
        raise SystemExit(f"seeds {missing} are in none of {args.sources}")
    out = Path(args.out)
    set_from = args.from_trial if args.set_from_trial is None else args.set_from_trial
    if not 0 <= set_from <= args.from_trial:
        raise SystemExit(f"--set-from-trial must be in [0, --from-trial={args.from_trial}], got {set_from}")
    source_rows = {s: prepare(found[s][0], out / f"seed_{s}", args.from_trial, current, sets,
                              set_from)["source_trials"] for s in seeds}
    try:
        commit = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True,
                                cwd=Path(__file__).parent).stdout.strip() or None
    except OSError:  # no git on this machine
        commit = None
    (out / "replay.json").write_text(json.dumps(
        {"sources": {s: str(found[s][0]) for s in seeds}, "from_trial": args.from_trial, "commit": commit,
         "scenario": args.scenario, "fast": args.fast, "config": current,
         "set_for_replayed_trials": sets, "set_from_trial": set_from}, indent=2))
    jobs = [(s, args.scenario, args.fast, args.smoke, args.trials, args.out, set_from, sets, drop, args.symmetry,
             args.keep_previous) for s in seeds]
    runs = map_jobs(run_seed, jobs, args.jobs)
    import numpy as np

    k0 = args.from_trial
    for r in runs:
        src_wall = found[r["seed"]][1]
        replaced = sum(t["fit_s"] + t["policy_s"] for t in source_rows[r["seed"]][k0:])
        r["seed_wall_s"] = None if src_wall is None else src_wall - replaced + r["wall_s"]
        r["source_trials"] = source_rows[r["seed"]]
    print(f"\n{args.scenario} replayed from trial {k0} ({'fast' if args.fast else 'paper'} schedule), seeds {seeds}")
    print("| trial | success (replay) | success (source) | median policy s (replay / source) | "
          "steps per seed (replay) |\n|---|---|---|---|---|")
    for k in range(args.trials):
        rows = [r["trials"][k] for r in runs if len(r["trials"]) > k]
        src = [r["source_trials"][k] for r in runs if len(r["source_trials"]) > k]
        ok = sum(bool(t["success"]) for t in rows)
        ok_src = sum(bool(t["success"]) for t in src)
        print(f"| {k} | {ok}/{len(rows)} | {ok_src}/{len(src)} | {np.median([t['policy_s'] for t in rows]):.1f} / "
              f"{np.median([t['policy_s'] for t in src]) if src else float('nan'):.1f} | "
              f"{' '.join(str(t['policy_steps']) for t in rows)} |")
    walls = [r["seed_wall_s"] for r in runs if r["seed_wall_s"] is not None]
    print("whole-seed wall-clock [s]:", [None if r["seed_wall_s"] is None else round(r["seed_wall_s"], 1)
                                         for r in runs])
    if walls:
        print(f"median {np.median(walls):.1f} s")
    (out / "results.json").write_text(json.dumps(runs, indent=2))
    from controlkit.compare.plots import plot_success_over_trials

    plot_success_over_trials([{"trials": r["trials"]} for r in runs], out / "success_over_trials.png")


if __name__ == "__main__":
    main()
