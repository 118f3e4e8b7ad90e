"""Model-free baselines on the reference environments: PPO / TRPO returns against environment steps.

Trains on the reference gymnasium environments (the course report's observation, reward and
episode length: ``controlkit/Qube-v0``, ``controlkit/BallBalancer-v0``,
``controlkit/CartpoleSwingShort-v0``), actions rescaled to [-1, 1], ``--envs`` environments in one
process; then runs the deterministic policy for ``--eval-episodes`` episodes and reports the mean
return and, for the cart-pole, whether it balances or spins (the fraction of the last second
within 10 degrees of upright and the number of full pole turns, read off the trajectory).

With ``--scenario NAME`` it trains through the Learner contract instead (`ScenarioEnv`: reward =
minus the scenario's stage cost) and reports the scenario's success rule on ``--eval-episodes``
new initial states, as `controlkit compare` would.

Needs the ``rl`` extra. Usage:
  python benchmarks/rl_baselines.py --env qube --algo ppo --steps 1000000 [--normalize] [--eval-every 50000]
                                    [--action-repeat K] [--algo-kwargs JSON] [--json OUT.json]
  python benchmarks/rl_baselines.py --scenario quanser-cartpole/swing-up-saturating --algo ppo --normalize
"""

from __future__ import annotations

import argparse
import json
import os
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")

import gymnasium as gym
import numpy as np
import torch
from gymnasium.wrappers import RescaleAction

import plants
from controlkit.controllers.rl import ActionRepeat, SB3Learner
from controlkit.controllers.rl.learner import ObsNormalizer

torch.set_num_threads(1)

ENVS = {"qube": "controlkit/Qube-v0", "ball-balancer": "controlkit/BallBalancer-v0",
        "cartpole": "controlkit/CartpoleSwingShort-v0"}


def make(env_id: str, repeat: int = 1):
    env = RescaleAction(gym.make(env_id), -1.0, 1.0)
    return ActionRepeat(env, repeat) if repeat > 1 else env


def evaluate(model, env_id: str, episodes: int, seed: int, norm=None, repeat: int = 1) -> dict:
    env = make(env_id, repeat)
    rets, upright, turns = [], [], []
    for e in range(episodes):
        obs, info = env.reset(seed=seed + e)
        done, ret, states = False, 0.0, [info.get("state")]
        while not done:
            a, _ = model.predict(norm(obs) if norm is not None else obs, deterministic=True)
            obs, r, term, trunc, info = env.step(a)
            ret += float(r)
            states.extend(info["states"] if "states" in info else [info.get("state")])
            done = term or trunc
        rets.append(ret)
        if env_id.startswith("controlkit/Cartpole") and states[0] is not None:
            X = np.array(states)
            th = X[:, 1]  # θ = ±π upright, 0 hanging (reward 1 - cos θ)
            n_last = max(1, round(1.0 / env.unwrapped.task.dt))
            err = np.abs(np.arctan2(np.sin(th[-n_last:] - np.pi), np.cos(th[-n_last:] - np.pi)))
            upright.append(float(np.mean(err < np.deg2rad(10))))
            turns.append(float(np.abs(np.unwrap(th)[-1] - np.unwrap(th)[0]) / (2 * np.pi)))
    out = {"return_mean": float(np.mean(rets)), "return_std": float(np.std(rets))}
    if upright:
        out |= {"upright_last_second": float(np.mean(upright)), "pole_turns": float(np.mean(turns))}
    return out


def scenario_run(args) -> None:
    from controlkit.metrics import evaluate as metrics
    from controlkit.rollout import rollout
    from controlkit.scenarios import build

    b = build(args.scenario)
    learner = SB3Learner(args.algo, total_steps=args.steps, n_envs=args.envs, normalize=args.normalize,
                         eval_every=args.eval_every)
    t0 = time.perf_counter()
    ctl, rep = learner.fit(b.sim, b.task, seed=args.seed)
    wall = time.perf_counter() - t0
    ms = [metrics(rollout(b.sim, ctl, b.task, rng=np.random.default_rng(10_000 + e), estimator=b.estimator()),
                  b.task, ["success", "total_cost"]) for e in range(args.eval_episodes)]
    succ = sum(m["success"] for m in ms)
    last10 = float(np.mean([r["return"] for r in rep.trials[-10:]]))
    print(f"{args.algo} on {args.scenario} (reward = -cost): {rep.plant_steps} steps in {wall:.0f} s; last 10 "
          f"training returns {last10:.2f}; deterministic policy: success {succ:.0f}/{len(ms)}, mean cost "
          f"{np.mean([m['total_cost'] for m in ms]):.2f}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"scenario": args.scenario, "algo": args.algo, "steps": rep.plant_steps, "wall_s": wall,
                       "normalize": args.normalize, "eval": ms, "log": rep.trials}, f)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--env", choices=sorted(ENVS), default="qube")
    ap.add_argument("--algo", choices=["ppo", "trpo", "sac"], default="ppo")
    ap.add_argument("--steps", type=int, default=1_000_000)
    ap.add_argument("--envs", type=int, default=8)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--eval-episodes", type=int, default=10)
    ap.add_argument("--normalize", action="store_true", help="VecNormalize (observations and rewards)")
    ap.add_argument("--eval-every", type=int, default=None,
                    help="evaluate the deterministic policy every N training steps and keep the best one")
    ap.add_argument("--action-repeat", type=int, default=1,
                    help="hold each action for K reference steps (rewards summed); --steps counts reference steps")
    ap.add_argument("--algo-kwargs", default="{}", help='JSON passed to the algorithm, e.g. \'{"gamma": 0.995}\'')
    ap.add_argument("--scenario", default=None, help="train on a registered scenario through the Learner")
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    plants.register_envs()
    if args.scenario:
        return scenario_run(args)
    env_id, k = ENVS[args.env], args.action_repeat
    # --steps and --eval-every count plant steps; the learner counts decisions, k plant steps each
    learner = SB3Learner(args.algo, total_steps=args.steps // k, n_envs=args.envs, normalize=args.normalize,
                         eval_every=None if args.eval_every is None else max(1, args.eval_every // k),
                         algo_kwargs=json.loads(args.algo_kwargs))
    t0 = time.perf_counter()
    model, log, norm = learner.learn_env(lambda: make(env_id, k), seed=args.seed, progress=False)
    wall = time.perf_counter() - t0
    for row in log:  # decisions -> plant steps (an episode's last decision may repeat fewer than k)
        row["plant_steps"] *= k
        row["length"] *= k
    for e in learner.evaluations:
        for key in ("plant_steps", "eval_steps", "chosen_steps"):
            if key in e:
                e[key] *= k
    ev = evaluate(model, env_id, args.eval_episodes, seed=10_000,
                  norm=None if norm is None else ObsNormalizer(**norm), repeat=k)
    last10 = float(np.mean([r["return"] for r in log[-10:]])) if log else float("nan")
    print(f"{args.algo} on {env_id}: {args.steps} steps in {wall:.0f} s; mean of the last 10 training episodes "
          f"{last10:.3f}; deterministic policy over {args.eval_episodes} episodes: {ev}")
    if learner.evaluations:
        ev_steps = sum(e["eval_steps"] for e in learner.evaluations)
        print(f"kept the policy evaluated best (5 episodes) after {learner.evaluations[-1]['chosen_steps']} steps; "
              f"{ev_steps} further steps spent evaluating; evaluations: "
              + ", ".join(f"{e['plant_steps']}: {e['return']:.3f}" for e in learner.evaluations))
    marks = np.linspace(0, args.steps, 11)[1:]
    print("| env steps | mean return of the episodes ending there |")
    print("|---|---|")
    for lo, hi in zip(np.r_[0, marks[:-1]], marks):
        rs = [r["return"] for r in log if lo < r["plant_steps"] <= hi]
        if rs:
            print(f"| {int(hi)} | {np.mean(rs):.3f} |")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"env": env_id, "algo": args.algo, "steps": args.steps, "normalize": args.normalize,
                       "action_repeat": k, "algo_kwargs": json.loads(args.algo_kwargs),
                       "wall_s": wall, "last10_train_return": last10, "eval": ev, "log": log,
                       "evaluations": learner.evaluations}, f)


if __name__ == "__main__":
    main()
