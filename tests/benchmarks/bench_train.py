"""Wall time per training episode, EBNN against the purely inductive learner with the same
settings, side by side in one run, and where the time goes (collect, explain, replay, evaluate).

    MUJOCO_GL=disable python tests/benchmarks/bench_train.py [--episodes 40] [learner=mlp ...]

Extra arguments are Hydra overrides of recipes/config/train.yaml. Both runs use the same seed,
theory and settings; only ``weighting`` differs (``lob`` vs ``none``). Evaluation is timed as
one pass over the test starts per ``evaluation.eval_every`` episodes.
"""

from __future__ import annotations

import argparse
import collections
import time
from pathlib import Path

import torch
from hydra import compose, initialize_config_dir

from envs import navigation
from recipes import training as T

CONFIG = Path(__file__).resolve().parents[2] / "recipes" / "config"


def run(cfg, episodes: int) -> dict[str, float]:
    task, env, theory = T.make_env_and_theory(cfg)
    torch.manual_seed(cfg.seed)
    explain = T.make_explain(cfg, theory)
    rb = T.make_replay_buffer(cfg, explain)
    learner = T.make_learner(cfg, env.action_spec)
    policy, egreedy = T.make_exploration(cfg, learner, env.action_spec)
    starts = navigation.test_starts(cfg.evaluation.test_starts, cfg.evaluation.test_seed)
    evaluator = T.Evaluator(task, starts)
    step_limit = navigation.task_config(**task)["step_limit"]
    seconds = collections.Counter()
    for episode in range(1, episodes + 1):
        T.train_episode(env, policy, rb, learner, egreedy, episode, step_limit, cfg.replay.sweeps, seconds)
        start = time.perf_counter()
        if episode % cfg.evaluation.eval_every == 0:
            evaluator.success_rate(learner.action_values)
        seconds["evaluate"] += time.perf_counter() - start
    return {k: v / episodes for k, v in seconds.items()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=40)
    args, overrides = parser.parse_known_args()
    torch.set_num_threads(2)
    results = {}
    for weighting in ("lob", "none"):
        with initialize_config_dir(config_dir=str(CONFIG), version_base="1.3"):
            cfg = compose("train", overrides=[*overrides, f"weighting={weighting}", "progress=false"])
        results[weighting] = run(cfg, args.episodes)
    parts = ("collect", "explain", "replay", "evaluate")
    print(f"{args.episodes} episodes, ms per episode ({cfg.learner.name}, theory {cfg.theory_size}/action)")
    print(f"{'':24s}" + "".join(f"{p:>10s}" for p in parts) + f"{'total':>10s}")
    for weighting, label in (("lob", "EBNN (LOB*)"), ("none", "inductive")):
        row = results[weighting]
        print(f"{label:24s}" + "".join(f"{1e3 * row[p]:10.1f}" for p in parts) + f"{1e3 * sum(row.values()):10.1f}")
    ratio = sum(results["lob"].values()) / sum(results["none"].values())
    print(f"EBNN / inductive time per episode: {ratio:.2f}x")


if __name__ == "__main__":
    main()
