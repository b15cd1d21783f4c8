"""Evaluation of the greedy policy: success rate from a fixed set of start poses."""

from __future__ import annotations

import numpy as np
import torch

from envs import navigation


class Evaluator:
    """Success rate of the greedy policy from a fixed set of start poses (batched over starts)."""

    def __init__(self, task: dict, starts: np.ndarray):
        self.starts = starts
        self.envs = [navigation.reach(**task) for _ in starts]
        self.step_limit = navigation.task_config(**task)["step_limit"]

    def success_rate(self, action_values) -> float:
        obs = np.stack([self._reset(env, pose) for env, pose in zip(self.envs, self.starts)])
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
    def _reset(env, pose) -> np.ndarray:
        env.task.set_start_pose(pose)
        return env.reset().observation["observation"]
