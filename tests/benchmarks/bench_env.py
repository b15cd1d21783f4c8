"""Steps per second of the raw dm_control task and of the TorchRL env, side by side.

    MUJOCO_GL=disable python tests/benchmarks/bench_env.py [--steps 5000] [--repeats 5]

One core (torch and BLAS threads set to 1). Each repeat times the same number of random-action
steps in both; the medians and their ratio are printed.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
import torch

from envs import navigation
from envs.torchrl_env import make_env


def raw_steps_per_s(steps: int, seed: int) -> float:
    env = navigation.reach(random=seed)
    actions = np.random.default_rng(seed).integers(0, 5, size=steps)
    env.reset()
    start = time.perf_counter()
    for a in actions:
        if env.step(a).last():
            env.reset()
    return steps / (time.perf_counter() - start)


def torchrl_steps_per_s(steps: int, seed: int, random_policy: bool) -> float:
    env = make_env(seed=seed)
    policy = None
    if not random_policy:  # precomputed one-hot actions: only the env is timed
        actions = iter(torch.nn.functional.one_hot(torch.randint(5, (steps,)), 5))

        def policy(td):
            return td.set("action", next(actions))

    start = time.perf_counter()
    env.rollout(steps, policy=policy, break_when_any_done=False)
    return steps / (time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=5000)
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    torch.set_num_threads(1)
    runs = {"raw dm_control": [], "TorchRL env (replayed actions)": [], "TorchRL env (env.rand_action)": []}
    for r in range(args.repeats):
        runs["raw dm_control"].append(raw_steps_per_s(args.steps, r))
        runs["TorchRL env (replayed actions)"].append(torchrl_steps_per_s(args.steps, r, random_policy=False))
        runs["TorchRL env (env.rand_action)"].append(torchrl_steps_per_s(args.steps, r, random_policy=True))
    raw = statistics.median(runs["raw dm_control"])
    print(f"{'':32s} {'steps/s (median)':>18s} {'raw / this':>11s}")
    for name, values in runs.items():
        median = statistics.median(values)
        print(f"{name:32s} {median:18,.0f} {raw / median:11.2f}x")


if __name__ == "__main__":
    main()
