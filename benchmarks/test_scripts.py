"""Smoke tests of the benchmark scripts (this folder is on the path when pytest collects it).

The package and its tests never import a benchmark; the scripts are checked here, beside them.
"""

import json
import sys

import numpy as np
import pytest

from controlkit.controllers.mcpilco.experiments import build
from controlkit.core import ConfigError


def _run(tmp, name="cartpole-se-p2", trials=2, seed=3):
    sim, task, trainer = build(name, smoke_run=True, n_trials=trials)
    return trainer.fit(sim, task, seed=seed, run_dir=tmp, progress=False)[1]


def test_replay_benchmark_equals_an_uninterrupted_run(tmp_path, monkeypatch):
    """benchmarks/mcpilco_replay.py: trials re-run from a saved trial equal the original run's."""
    import mcpilco_replay

    sim, task, trainer = build("cartpole-se-p2", smoke_run=True, n_trials=2)
    _, ref = trainer.fit(sim, task, seed=3, run_dir=tmp_path / "src" / "seed_3", progress=False)
    monkeypatch.setattr(sys, "argv", ["replay", str(tmp_path / "src"), "--from-trial", "1", "--smoke", "--trials", "2",
                                      "--out", str(tmp_path / "out")])
    mcpilco_replay.main()
    runs = json.loads((tmp_path / "out" / "results.json").read_text())
    assert [t["rollout_cost"] for t in runs[0]["trials"]] == [t["rollout_cost"] for t in ref.trials]
    assert json.loads((tmp_path / "out" / "replay.json").read_text())["from_trial"] == 1
    # settings that differ from those the reused trials ran with are refused
    monkeypatch.setattr(sys, "argv", ["replay", str(tmp_path / "src"), "--from-trial", "1", "--fast", "--trials", "2",
                                      "--out", str(tmp_path / "out2")])
    with pytest.raises(SystemExit, match="differ"):
        mcpilco_replay.main()
    # --set: unknown names and out-of-range values are refused before anything is copied
    for bad, err in (("stall_anealing=true", "unknown"), ('stall={"steps": 100, "gate_every": 0}', "gate_every")):
        monkeypatch.setattr(sys, "argv", ["replay", str(tmp_path / "src"), "--from-trial", "1", "--smoke",
                                          "--set", bad, "--out", str(tmp_path / "out3")])
        with pytest.raises((SystemExit, ConfigError), match=err):
            mcpilco_replay.main()
        assert not (tmp_path / "out3").exists()
    # chained replays with overrides: trial 1 re-run with an override, then continued from trial 2
    # with the override holding from trial 1 equals one run with the override from trial 1 on; the
    # whole-seed wall-clock chains through the first replay's figure
    (tmp_path / "src" / "results.json").write_text(json.dumps([{"seed": 3, "wall_s": 100.0}]))
    monkeypatch.setattr(sys, "argv", ["replay", str(tmp_path / "src"), "--from-trial", "1", "--smoke", "--trials", "2",
                                      "--set", "lr=0.03", "--out", str(tmp_path / "a")])
    mcpilco_replay.main()
    monkeypatch.setattr(sys, "argv", ["replay", str(tmp_path / "a"), "--from-trial", "2", "--smoke", "--trials", "3",
                                      "--set", "lr=0.03", "--set-from-trial", "1", "--out", str(tmp_path / "b")])
    mcpilco_replay.main()
    monkeypatch.setattr(sys, "argv", ["replay", str(tmp_path / "src"), "--from-trial", "1", "--smoke", "--trials", "3",
                                      "--set", "lr=0.03", "--out", str(tmp_path / "c")])
    mcpilco_replay.main()
    b, c = (json.loads((tmp_path / d / "results.json").read_text())[0] for d in ("b", "c"))
    assert [t["rollout_cost"] for t in b["trials"]] == [t["rollout_cost"] for t in c["trials"]]
    a = json.loads((tmp_path / "a" / "results.json").read_text())[0]
    replaced = sum(t["fit_s"] + t["policy_s"] for t in ref.trials[1:])
    assert a["seed_wall_s"] == pytest.approx(100.0 - replaced + a["wall_s"])
    assert b["seed_wall_s"] == pytest.approx(a["seed_wall_s"] + b["wall_s"])  # a has no trial 2 to replace
    # without --set-from-trial the reused trial 1 (run with lr=0.03) differs from the settings: refused
    monkeypatch.setattr(sys, "argv", ["replay", str(tmp_path / "a"), "--from-trial", "2", "--smoke", "--trials", "3",
                                      "--set", "lr=0.03", "--out", str(tmp_path / "d")])
    with pytest.raises(SystemExit, match="differ"):
        mcpilco_replay.main()
    monkeypatch.setattr(sys, "argv", ["replay", str(tmp_path / "a"), "--from-trial", "2", "--smoke",
                                      "--set-from-trial", "3", "--out", str(tmp_path / "e")])
    with pytest.raises(SystemExit, match="set-from-trial"):
        mcpilco_replay.main()
    assert not (tmp_path / "d").exists() and not (tmp_path / "e").exists()
    # a source run without p in the GP inputs is replayed with --drop-inputs p, and refused without it
    sim, task, trainer = build("cartpole-se-p2", smoke_run=True, n_trials=2, drop_inputs=("p",))
    _, ref = trainer.fit(sim, task, seed=3, run_dir=tmp_path / "nop" / "seed_3", progress=False)
    monkeypatch.setattr(sys, "argv", ["replay", str(tmp_path / "nop"), "--from-trial", "1", "--smoke", "--trials", "2",
                                      "--out", str(tmp_path / "f")])
    with pytest.raises(SystemExit, match="drop_inputs"):
        mcpilco_replay.main()
    monkeypatch.setattr(sys, "argv", ["replay", str(tmp_path / "nop"), "--from-trial", "1", "--smoke", "--trials", "2",
                                      "--drop-inputs", "p", "--out", str(tmp_path / "g")])
    mcpilco_replay.main()
    runs = json.loads((tmp_path / "g" / "results.json").read_text())
    assert [t["rollout_cost"] for t in runs[0]["trials"]] == [t["rollout_cost"] for t in ref.trials]


def test_replay_without_keep_previous_reuses_only_trials_the_rule_did_not_change(tmp_path, monkeypatch):
    """A keep-previous run replayed without the rule: trials in which it did not apply are reused, others refused."""
    import mcpilco_replay

    sim, task, trainer = build("cartpole-se-p2", smoke_run=True, n_trials=3, keep_previous=True)
    _, src = trainer.fit(sim, task, seed=3, run_dir=tmp_path / "src" / "seed_3", progress=False)
    sim, task, trainer = build("cartpole-se-p2", smoke_run=True, n_trials=3)
    _, ref = trainer.fit(sim, task, seed=3, run_dir=tmp_path / "ref" / "seed_3", progress=False)
    assert src.trials[1]["kept_previous"] is False  # this seed's trial 1 runs as without the rule
    argv = ["replay", str(tmp_path / "src"), "--smoke", "--trials", "3", "--no-keep-previous"]
    monkeypatch.setattr(sys, "argv", argv + ["--from-trial", "2", "--out", str(tmp_path / "a")])
    mcpilco_replay.main()
    runs = json.loads((tmp_path / "a" / "results.json").read_text())
    assert [t["rollout_cost"] for t in runs[0]["trials"]] == [t["rollout_cost"] for t in ref.trials]
    # a trial in which the rule put the previous policy back is not what a run without it gives
    summary = tmp_path / "src" / "seed_3" / "summary.json"
    rows = json.loads(summary.read_text())
    rows["trials"][1]["kept_previous"] = True
    summary.write_text(json.dumps(rows))
    monkeypatch.setattr(sys, "argv", argv + ["--from-trial", "2", "--out", str(tmp_path / "b")])
    with pytest.raises(SystemExit, match=r"trial 1 .*keep_previous"):
        mcpilco_replay.main()
    assert not (tmp_path / "b").exists()


def test_paths_figure_script(tmp_path, monkeypatch, capsys):
    """benchmarks/mcpilco_paths_figure.py draws a saved trial's particles both ways and reports fractions."""
    import mcpilco_paths_figure

    _run(tmp_path / "r", trials=1)
    png = tmp_path / "fig.png"
    monkeypatch.setattr(sys, "argv", ["fig", str(tmp_path / "r"), "--trial", "0", "--smoke", "--particles", "8",
                                      "--out", str(png)])
    mcpilco_paths_figure.main()
    out = capsys.readouterr().out
    assert png.stat().st_size > 10_000
    assert "per-step draws: model success" in out and "function samples: model success" in out


def test_true_model_script_runs_the_stages_on_the_plant_map():
    """benchmarks/mcpilco_true_model.py: the staged optimisation on the simulator's own map, then the plant."""
    import mcpilco_true_model

    out = mcpilco_true_model.main(["qube-saturating", "--steps", "2", "--duration", "0.2", "--stages", "0.1",
                                   "--upright"])
    assert out["steps"] == 4 and out["stages"] == [0.1] and out["scales"] == [["theta_dot", 3.0], ["alpha_dot", 3.0]]
    assert len(out["plant_costs"]) == 5 and all(np.isfinite(out["plant_costs"]))
    # the Qube-saturating cost lies in [0, 1] per step: 10 steps of 0.02 s from upright sum to at most 10
    assert 0.0 <= out["first_full_cost"] <= 10.0 and 0.0 <= out["best_full_cost"] <= 10.0


def test_benchmarks_tables_are_generated_from_the_result_files(tmp_path):
    """Every generated table in BENCHMARKS.md equals what its result file gives; a changed figure shows."""
    import tables

    text = tables.DOC.read_text()
    names = [n for n in tables.BLOCK.findall(text) if n != "learners"]  # the learners' store: the test below
    assert names and {tables._kind(n) for n in names} <= set(tables.COLUMNS) | set(tables.PIVOTS)
    assert tables.regenerate(text) == text, "run python benchmarks/tables.py"
    assert tables.LEARNERS_DOC.read_text() == tables.learners_doc(), "run python benchmarks/tables.py"
    res = tmp_path / "results"
    res.mkdir()
    for n in names:
        r = json.loads((tables.HERE / "results" / f"{n}.json").read_text())
        r["rows"][0] = {**r["rows"][0], **{k: 0.0 for k, v in r["rows"][0].items() if isinstance(v, float)}}
        (res / f"{n}.json").write_text(json.dumps(r))
    (res / "learners" / "cells").mkdir(parents=True)
    assert tables.regenerate(text, res) != text


def test_the_learners_tables_count_what_the_cell_records_say(tmp_path):
    """Success k/n, timed-out cells, the IQM and the first success come from the records alone."""
    import learners_table

    cells = tmp_path / "cells"
    cells.mkdir()
    rec = [("qube/swing-up-saturating", "ppo", s, st, {"success": float(s % 2), "task_reward": float(s),
                                                       "total_cost": 1.0, "interaction_s": 100.0,
                                                       "train_wall_s": 60.0 * s, "compute_median_s": 1e-3})
           for s, st in zip(range(100, 106), ["ok"] * 5 + ["timed-out"])]
    for scn, ctl, s, st, v in rec:
        trials = [{"interaction_s": 10.0, "success": False}, {"interaction_s": 20.0 + s, "success": True}]
        (cells / f"{s}.json").write_text(json.dumps({"key": [scn, ctl, s], "status": st, "values": v, "wall_s": 1.0,
                                                     "learn": {"trials": trials}, "fingerprint": "x"}))
    table = learners_table.render(tmp_path)
    assert "| ppo | 3/6 (1 t/o) |" in table
    row = next(r for r in learners_table.detail(tmp_path) if "| ppo |" in r).split(" | ")
    assert row[2] == "6" and row[3] == "3/6 (1 t/o)"
    assert row[4].startswith("102 [")  # the IQM of 100..105 is the mean of 101.5..103.5
    assert row[6] == "122 (6 seeds)" and row[7] == "102.5"  # first success at 20 + s; s minutes of training


def test_the_learners_cost_table_counts_planned_cells_from_the_config(tmp_path):
    """docs/learners.md's cost table: cells planned per controller from the config, done and left from the records."""
    import learners_table

    plan = learners_table.planned()
    assert plan["mcpilco"] == 3 * 10 + 2 * 5  # three plants on ten seeds, two on five
    assert plan["nmpc-ipopt"] == 4 * 10 and plan["zero"] == 5 * 10 and sum(plan.values()) == 620
    cells = tmp_path / "cells"
    cells.mkdir()
    for s in (100, 101):
        (cells / f"{s}.json").write_text(json.dumps({"key": ["qube/swing-up-saturating", "ppo-1e5", s],
                                                     "status": "ok", "values": {}, "wall_s": 360.0 * (s - 99)}))
    row = next(r for r in learners_table.cost(tmp_path) if r.startswith("| ppo-1e5 |")).split(" | ")
    assert row[1] == "2 of 50" and row[2] == "540" and row[3] == "0.30"
    assert row[4].rstrip(" |") == "7.2"  # 48 cells left at 540 s


def test_the_learners_headline_names_who_succeeded_and_who_never_did(tmp_path):
    import learners_table

    cells = tmp_path / "cells"
    cells.mkdir()
    assert learners_table.headline(tmp_path) is None
    for ctl, ok in (("gp-mpc", 1.0), ("ppo-1e5", 0.0)):
        for s in (100, 101):
            (cells / f"{ctl}{s}.json").write_text(json.dumps({
                "key": ["qube/swing-up-saturating", ctl, s], "status": "ok", "wall_s": 1.0,
                "values": {"success": ok if s == 100 else 0.0, "interaction_s": 15.0}}))
    (cells / "ref.json").write_text(json.dumps({  # a controller that learns nothing records no interaction
        "key": ["qube/swing-up-saturating", "nmpc", 100], "status": "ok", "wall_s": 1.0, "values": {"success": 1.0}}))
    answer, n = learners_table.headline(tmp_path)
    assert answer.startswith("Qube: gp-mpc 1/2 (15 s)") and "no success anywhere: ppo-1e5 (0/2)" in answer
    assert "nmpc" not in answer
    assert n == "2"


def test_the_learners_script_runs_a_part_of_the_matrix_by_scenario(monkeypatch, capsys):
    import learners

    monkeypatch.setattr(sys, "argv", ["learners.py", "--only", "mcpilco", "nmpc-ipopt", "--scenarios",
                                      "qube/swing-up-saturating", "--list"])
    assert learners.main() == 0
    rows = [line.split() for line in capsys.readouterr().out.splitlines() if line.strip()]
    counts = {r[0]: int(r[1]) + int(r[3]) for r in rows}
    assert counts == {"nmpc-ipopt": 10, "mcpilco": 10}  # one scenario's cells of each, its preset's entry alone
    monkeypatch.setattr(sys, "argv", ["learners.py", "--scenarios", "qube/nope", "--list"])
    assert learners.main() == 2 and "unknown scenario(s) ['qube/nope']" in capsys.readouterr().err


def test_mutation_scores_count_untested_mutants_against_the_module():
    import mutation

    text = ("    controlkit.m.x_f__mutmut_1: killed\n    controlkit.m.x_f__mutmut_2: survived\n"
            "    controlkit.m.x_f__mutmut_3: no tests\n    controlkit.m.xǁCǁg__mutmut_1: timeout\n"
            "    controlkit.n.x_h__mutmut_1: suspicious\n")
    s = mutation.scores(text)
    assert s["controlkit.m"]["caught"] == 2 and s["controlkit.m"]["judged"] == 4
    assert s["controlkit.m"]["score"] == 0.5  # a mutant no test runs is not caught
    assert s["controlkit.m"]["survivors"] == ["controlkit.m.x_f__mutmut_2", "controlkit.m.x_f__mutmut_3"]
    assert s["controlkit.n"]["score"] is None  # nothing judged
    crashed = mutation.scores("    controlkit.c.x_f__mutmut_1: segfault\n    controlkit.c.x_f__mutmut_2: survived\n")
    assert crashed["controlkit.c"]["caught"] == 1 and crashed["controlkit.c"]["score"] == 0.5  # a crash is caught
