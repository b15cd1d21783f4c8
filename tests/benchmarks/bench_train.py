"""Wall time per training episode, EBNN against the purely inductive learner with the same
settings, side by side in one run, and where the time goes (collect, explain, replay, evaluate);
collection against the TorchRL env's own step time; replay's cost as the buffer grows.

    MUJOCO_GL=disable python tests/benchmarks/bench_train.py [--episodes 40] [--replay-sizes 30,120,500] [overrides]

Extra arguments are Hydra overrides of recipes/config/train.yaml. Both runs use the same seed,
theory and settings; only ``weighting`` differs (``lob`` vs ``none``). Evaluation is timed as
one pass over the test starts per ``evaluation.eval_every`` episodes. The env's step time is
measured in the same run (``env.rollout`` of replayed random actions, no policy), and a
collected episode is compared with its own number of steps at that rate.
"""

from __future__ import annotations

import argparse
import collections
import time
from pathlib import Path

import torch
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

from envs.torchrl_env import make_env
from recipes.run.build import build
from recipes.run.episode import collect_episode, train_episode

CONFIG = Path(__file__).resolve().parents[2] / "recipes" / "config"


def run(cfg, episodes: int) -> dict[str, float]:
    c = build(cfg)  # the run's own parts, built as the recipe builds them
    seconds, steps = collections.Counter(), 0
    for episode in range(1, episodes + 1):
        steps += train_episode(c, episode, cfg.replay.sweeps, seconds)[2]
        start = time.perf_counter()
        if episode % cfg.evaluation.eval_every == 0:
            c.evaluator.success_rate(c.action_values)
        seconds["evaluate"] += time.perf_counter() - start
    return {k: v / episodes for k, v in seconds.items()}, steps / episodes


def env_step_seconds(cfg, steps: int = 2000) -> float:
    """The TorchRL env's own time per step: a rollout of precomputed random one-hot actions."""
    env = make_env(seed=cfg.seed, **OmegaConf.to_container(cfg.task))
    actions = iter(torch.nn.functional.one_hot(torch.randint(5, (steps,)), 5))

    def policy(td):
        return td.set("action", next(actions))

    start = time.perf_counter()
    env.rollout(steps, policy=policy, break_when_any_done=False)
    return (time.perf_counter() - start) / steps


def policy_step_seconds(cfg, steps: int = 300) -> float:
    """The trained-for-40-episodes learner's exploration policy on one observation, as collection calls it."""
    c = build(cfg)
    for episode in range(1, 41):
        train_episode(c, episode, cfg.replay.sweeps)
    td = c.env.reset()
    start = time.perf_counter()
    for _ in range(steps):
        c.policy(td.clone())
    return (time.perf_counter() - start) / steps


def replay_scaling(cfg, sizes: list[int]) -> dict[int, float]:
    """Seconds of one replay (targets of every stored transition, then the memory re-targeted)
    with ``sizes`` stored episodes, collected by the untrained learner's ε-greedy policy, as the
    run does it: the replay after the last episode was added, the two before done already (the
    first fills the memory, the second queries it)."""
    c = build(cfg)
    out = {}
    for episode in range(1, max(sizes) + 1):
        c.rb.extend(collect_episode(c.env, c.policy, c.step_limit, episode))
        if episode + 1 in sizes or episode + 2 in sizes:
            c.learner.replay(c.rb, 1)  # the memory (and its kept fits) as the run holds them before the next episode
        if episode in sizes:
            start = time.perf_counter()
            c.learner.replay(c.rb, 1)
            out[episode] = (time.perf_counter() - start, len(c.rb))
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=40)
    parser.add_argument("--replay-sizes", default="30,120,500", help="stored episodes at which replay is timed")
    args, overrides = parser.parse_known_args()
    torch.set_num_threads(2)
    results, steps = {}, {}
    for weighting in ("lob", "none"):
        with initialize_config_dir(config_dir=str(CONFIG), version_base="1.3"):
            cfg = compose("train", overrides=[*overrides, f"weighting={weighting}", "progress=false"])
        results[weighting], steps[weighting] = run(cfg, args.episodes)
    step_s, policy_s = env_step_seconds(cfg), policy_step_seconds(cfg)
    parts = ("collect", "explain", "replay", "evaluate")
    print(f"{args.episodes} episodes, ms per episode ({cfg.learner.name}, theory {cfg.theory_size}/action)")
    print(f"{'':24s}" + "".join(f"{p:>10s}" for p in parts) + f"{'total':>10s}{'steps':>8s}")
    for weighting, label in (("lob", "EBNN (LOB*)"), ("none", "inductive")):
        row = results[weighting]
        cells = "".join(f"{1e3 * row[p]:10.1f}" for p in parts)
        print(f"{label:24s}{cells}{1e3 * sum(row.values()):10.1f}{steps[weighting]:8.1f}")
    ratio = sum(results["lob"].values()) / sum(results["none"].values())
    print(f"EBNN / inductive time per episode: {ratio:.2f}x")
    print(f"TorchRL env step (replayed actions, same run): {1e3 * step_s:.3f} ms; policy on one observation "
          f"({cfg.weighting}, after 40 episodes): {1e3 * policy_s:.3f} ms")  # fmt: skip
    for weighting, label in (("lob", "EBNN (LOB*)"), ("none", "inductive")):
        collect, n = results[weighting]["collect"], steps[weighting]
        print(f"{label}: collect / (steps x env step) = {collect / (n * step_s):.2f}x (target <= 1.5x); "
              f"collect / (steps x (env step + policy)) = {collect / (n * (step_s + policy_s)):.2f}x")  # fmt: skip
    if cfg.learner.name == "local_quadratic" and args.replay_sizes:
        sizes = sorted(int(x) for x in args.replay_sizes.split(","))
        kept = replay_scaling(cfg, sizes)
        with initialize_config_dir(config_dir=str(CONFIG), version_base="1.3"):
            uncached = compose("train", overrides=[*overrides, "learner.cache_size=0", "progress=false"])
        none = replay_scaling(uncached, sizes)
        print(f"replay (one sweep, {cfg.weighting}) against stored episodes: fits kept | none kept (cache_size=0)")
        for episodes, (sec, transitions) in kept.items():
            other = none[episodes][0]
            print(f"  {episodes:5d} episodes ({transitions:6d} transitions): {1e3 * sec:8.1f} ms | "
                  f"{1e3 * other:8.1f} ms  ({other / sec:.2f}x)")  # fmt: skip


if __name__ == "__main__":
    main()
