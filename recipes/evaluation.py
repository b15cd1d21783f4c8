"""Evaluation of the greedy policy: success rate from a fixed set of start poses."""

from __future__ import annotations

import functools
import json

import numpy as np
import torch

from envs import navigation


class Evaluator:
    """Success rate of the greedy policy from a fixed set of start poses (batched over starts).

    On a noisy task (``actuation_noise``, ``observation_noise``) start ``i`` draws its noise from
    ``RandomState(seed + i)``, reseeded at every evaluation: the same policy always gets the same
    score, and successive evaluations see the same noise (common random numbers).

    Evaluators of the same task in one process share their envs (building 100 dm_control envs
    costs about a second, once per process rather than once per run of a sweep): every
    evaluation resets and reseeds each env before its first step, so nothing carries over."""

    def __init__(self, task: dict, starts: np.ndarray, seed: int = 0):
        self.starts, self.seed = starts, int(seed)
        config = navigation.task_config(**task)  # the task's identity: equal tasks share envs however written
        self.envs = _envs(json.dumps(config), len(starts))
        self.step_limit = config["step_limit"]

    def success_rate(self, action_values) -> float:
        obs = np.stack(
            [self._reset(env, pose, self.seed + i) for i, (env, pose) in enumerate(zip(self.envs, self.starts))]
        )
        alive = np.ones(len(self.envs), dtype=bool)
        success = np.zeros(len(self.envs), dtype=bool)
        for _ in range(self.step_limit):
            idx = np.flatnonzero(alive)
            if not len(idx):
                break
            actions = action_values(torch.as_tensor(obs[idx])).argmax(-1).tolist()
            for i, a in zip(idx, actions):
                step = self.envs[i].step(a)
                obs[i] = step.observation["observation"]
                if step.last():
                    alive[i] = False
                    success[i] = step.reward > 0
        return float(success.mean())

    @staticmethod
    def _reset(env, pose, seed: int) -> np.ndarray:
        env.task.random.seed(seed)  # the noise stream starts afresh with every evaluation
        env.task.set_start_pose(pose)
        return env.reset().observation["observation"]


@functools.lru_cache(maxsize=4)
def _envs(task: str, n: int) -> tuple:
    """``n`` envs of the task whose :func:`~envs.navigation.task_config` is ``task`` (as JSON),
    built once per process."""
    return tuple(navigation.reach(**json.loads(task)) for _ in range(n))
