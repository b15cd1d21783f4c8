"""Evaluation with remembered steps against every episode stepped afresh, and against stepping
each env by dm_control's ``env.step``, side by side in one training run: at every evaluation
all three score the same greedy policy.

    MUJOCO_GL=disable python tests/benchmarks/bench_evaluation.py [--episodes 60] [overrides]

Extra arguments are Hydra overrides of recipes/config/train.yaml (e.g. ``learner=mlp``). The
evaluator that remembers (the recipe's) reads back the steps a policy repeats from earlier
evaluations; the next (``memory_bytes=0``) simulates all of them; the last is the evaluator's
loop before either change, one ``env.step`` per live start. Their scores must agree exactly;
the times, the ratios and the share of steps read back are printed.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch
from bench_train import CONFIG
from hydra import compose, initialize_config_dir

from envs.evaluation import Evaluator
from recipes.run.build import build
from recipes.run.episode import train_episode


def stepped_by_dm_control(evaluator: Evaluator, action_values) -> float:
    """The success rate as the evaluator computed it before (each live env reset, then stepped
    by ``env.step``): the reference both others are timed against."""
    envs, starts, seed = evaluator.envs, evaluator.starts, evaluator.seed
    obs = np.stack([evaluator._reset(env, pose, seed + i) for i, (env, pose) in enumerate(zip(envs, starts))])
    alive, success = np.ones(len(envs), dtype=bool), np.zeros(len(envs), dtype=bool)
    for _ in range(evaluator.step_limit):
        idx = np.flatnonzero(alive)
        if not len(idx):
            break
        for i, a in zip(idx, action_values(torch.as_tensor(obs[idx])).argmax(-1).tolist()):
            step = envs[i].step(a)
            obs[i] = step.observation["observation"]
            if step.last():
                alive[i], success[i] = False, step.reward > 0
    return float(success.mean())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=60)
    args, overrides = parser.parse_known_args()
    torch.set_num_threads(1)  # as a sweep's job runs
    with initialize_config_dir(config_dir=str(CONFIG), version_base="1.3"):
        cfg = compose("train", overrides=[*overrides, "progress=false"])
    c = build(cfg)
    starts = c.evaluator.starts
    evaluators = {"remembered": c.evaluator, "afresh": Evaluator(c.task, starts, memory_bytes=0)}
    score = {name: evaluator.success_rate for name, evaluator in evaluators.items()}
    score["env.step"] = lambda q: stepped_by_dm_control(evaluators["afresh"], q)
    seconds = dict.fromkeys(score, 0.0)
    for episode in range(0, args.episodes + 1):
        if episode:
            train_episode(c, episode, cfg.replay.sweeps)
        if episode % cfg.evaluation.eval_every:
            continue
        scores = {}
        for name, success_rate in score.items():
            start = time.perf_counter()
            scores[name] = success_rate(c.learner.action_values)
            seconds[name] += time.perf_counter() - start
        if len(set(scores.values())) != 1:
            raise AssertionError(f"episode {episode}: the evaluators disagree: {scores}")
    fresh, kept = evaluators["afresh"], evaluators["remembered"]
    evaluations = args.episodes // cfg.evaluation.eval_every + 1
    print(f"{cfg.learner.name}, weighting={cfg.weighting}, theory {cfg.theory_size}/action: {evaluations} "
          f"evaluations of {len(starts)} starts over {args.episodes} episodes, scores identical")  # fmt: skip
    print(f"  steps afresh {fresh.simulated}, with remembered steps {kept.simulated} simulated "
          f"({1 - kept.simulated / fresh.simulated:.1%} read back)")  # fmt: skip
    print(f"  seconds: env.step {seconds['env.step']:.2f}, afresh {seconds['afresh']:.2f}, remembered "
          f"{seconds['remembered']:.2f}; env.step / afresh {seconds['env.step'] / seconds['afresh']:.2f}x, "
          f"afresh / remembered {seconds['afresh'] / seconds['remembered']:.2f}x, "
          f"env.step / remembered {seconds['env.step'] / seconds['remembered']:.2f}x")  # fmt: skip


if __name__ == "__main__":
    main()
