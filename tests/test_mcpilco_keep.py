"""MC-PILCO's keep-previous rule: the previous policy is deployed when the new model scores it lower."""

import dataclasses

import pytest
import torch

from controlkit.controllers.mcpilco import MCPilco
from controlkit.controllers.mcpilco.experiments import build
from controlkit.core import ConfigError

torch.set_default_dtype(torch.float64)


def _run(tmp_path, name, *, keep, change):
    """A 2-trial smoke run whose trial-1 optimisation is replaced by ``change(policy)``; (report, trial-0 policy)."""
    sim, task, trainer = build("cartpole-se-p2", smoke_run=True, n_trials=2, keep_previous=keep)
    real = trainer.optimize_policy
    seen = {}

    def optimize(model, policy, task_, opt_cfg, rng, gen, **kw):
        if "trial 0" in kw.get("desc", ""):
            out = real(model, policy, task_, opt_cfg, rng, gen, **kw)
            seen["trial0"] = {k: v.clone() for k, v in policy.state_dict().items()}
            return out
        log = real(model, policy, task_, dataclasses.replace(opt_cfg, max_steps=1, min_steps=0), rng, gen, **kw)
        policy.load_state_dict(seen["trial0"])  # the one optimisation step is undone...
        with torch.no_grad():
            change(policy)  # ...and the policy is set to what the test says
        return log

    trainer.optimize_policy = optimize
    _, rep = trainer.fit(sim, task, seed=5, run_dir=tmp_path / name, progress=False)
    return rep, seen["trial0"]


def _saturate(policy):
    for p in policy.parameters():
        p.add_(torch.full_like(p, 3.0))


def _same(policy, state):
    return all(torch.equal(v, state[k]) for k, v in policy.state_dict().items())


def test_the_previous_policy_is_kept_where_the_new_model_scores_it_lower(tmp_path):
    keep, t0 = _run(tmp_path, "keep", keep=True, change=_saturate)
    plain, t0_plain = _run(tmp_path, "plain", keep=False, change=_saturate)
    assert all(torch.equal(v, t0_plain[k]) for k, v in t0.items())  # the same trial 0 in both runs
    row, new = keep.trials[1], plain.trials[1]
    assert "kept_previous" not in keep.trials[0] and "kept_previous" not in new
    # the previous policy was scored on the draw the new one was (the run without the rule scores the new one)
    assert row["previous_particle_cost"] != new["particle_cost"]
    assert row["kept_previous"] is True and row["previous_particle_cost"] < new["particle_cost"]
    assert row["particle_cost"] == row["previous_particle_cost"] and row["new_particle_cost"] == new["particle_cost"]
    assert _same(keep.policy, t0) and not _same(plain.policy, t0)
    # the rest of the trial draws as without the rule: the same plant rollout's initial state
    assert (keep.rollouts[1].x[0] == plain.rollouts[1].x[0]).all()


def test_an_equal_score_keeps_the_new_policy_and_both_are_scored_on_one_draw(tmp_path):
    def nudge(policy):  # a new policy that differs from the previous one by a sliver
        next(iter(policy.parameters())).view(-1)[0] += 1e-12

    keep, t0 = _run(tmp_path, "keep", keep=True, change=lambda p: None)
    row = keep.trials[1]
    # the same policy on the same draw scores the same: not strictly lower, so the new one stays
    assert row["previous_particle_cost"] == row["particle_cost"] == row["new_particle_cost"]
    assert row["kept_previous"] is False
    keep2, t0_2 = _run(tmp_path, "nudge", keep=True, change=nudge)
    assert keep2.trials[1]["kept_previous"] is False and not _same(keep2.policy, t0_2)  # the nudged one deployed
    assert keep2.trials[1]["previous_particle_cost"] == pytest.approx(keep2.trials[1]["particle_cost"], rel=1e-6)
    assert keep2.trials[1]["previous_particle_cost"] == row["previous_particle_cost"]


def test_keep_previous_is_a_boolean():
    sim, task, trainer = build("cartpole-se-p2", smoke_run=True, n_trials=2)
    with pytest.raises(ConfigError, match="keep_previous must be True or False"):
        MCPilco(dataclasses.replace(trainer.config, keep_previous="yes"))
