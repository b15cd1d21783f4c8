"""Wall time per training episode of the four ways to use a theory, side by side in one run:
EBNN (LOB*), the purely inductive learner, Dyna (inductive + imagined episodes) and model-based
lookahead (inductive Q at the leaves), where the time goes (collect, explain, imagine, replay,
evaluate), and the test success they reach; the same seed, theory and settings for all four.

    MUJOCO_GL=disable python tests/benchmarks/bench_planners.py [--episodes 40] [overrides]

Extra arguments are Hydra overrides of recipes/config/train.yaml (e.g. planner.rollouts=8 applies
to the Dyna run, planner.depth=1 to the lookahead run). Evaluation is one pass over the test
starts per ``evaluation.eval_every`` episodes with each method's own greedy policy. The Dyna
and lookahead settings are the planner configs' defaults, not tuned: this measures cost, not
which method wins (that is the model-based study's job).
"""

from __future__ import annotations

import argparse
import collections
import time
from pathlib import Path

import torch
from hydra import compose, initialize_config_dir

from recipes.run.build import build
from recipes.run.episode import train_episode

CONFIG = Path(__file__).resolve().parents[2] / "recipes" / "config"
METHODS = {
    "EBNN (LOB*)": ["weighting=lob"],
    "inductive": ["weighting=none"],
    "Dyna": ["weighting=none", "planner=dyna"],
    "lookahead": ["weighting=none", "planner=lookahead"],
}
PHASES = ("collect", "explain", "imagine", "replay", "evaluate")


def run(cfg, episodes: int) -> tuple[dict[str, float], float]:
    c = build(cfg)  # the run's own parts, built as the recipe builds them
    seconds, success = collections.Counter(), 0.0
    for episode in range(1, episodes + 1):
        train_episode(c, episode, cfg.replay.sweeps, seconds)
        if episode % cfg.evaluation.eval_every == 0:
            start = time.perf_counter()
            success = c.evaluator.success_rate(c.action_values)
            seconds["evaluate"] += time.perf_counter() - start
    return {k: v / episodes for k, v in seconds.items()}, success


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=40)
    args, overrides = parser.parse_known_args()
    torch.set_num_threads(1)
    rows = {}
    for label, method in METHODS.items():
        with initialize_config_dir(config_dir=str(CONFIG), version_base="1.3"):
            cfg = compose("train", overrides=[*method, *overrides, "progress=false"])
        rows[label] = run(cfg, args.episodes)
    print(f"{args.episodes} episodes, ms per episode ({cfg.learner.name}, theory {cfg.theory_size}/action, 1 thread)")
    print(f"{'':14s}" + "".join(f"{p:>10s}" for p in PHASES) + f"{'total':>10s}{'x EBNN':>8s}{'success':>9s}")
    base = sum(rows["EBNN (LOB*)"][0].values())
    for label, (row, success) in rows.items():
        total = sum(row.values())
        cells = "".join(f"{1e3 * row.get(p, 0.0):10.1f}" for p in PHASES)
        print(f"{label:14s}{cells}{1e3 * total:10.1f}{total / base:7.2f}x{success:9.2f}")


if __name__ == "__main__":
    main()
