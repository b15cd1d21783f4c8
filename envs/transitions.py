"""Transitions of the real task, for training a domain theory."""

from __future__ import annotations

import numpy as np
import torch
from tensordict import TensorDict

from envs import navigation

_STREAMS = {"train": 0, "held_out": 1}


def collect_transitions(n_per_action: int, seed: int = 0, *, stream: str = "train", **task_kwargs) -> TensorDict:
    """``n_per_action`` start poses, uniform over the free arena outside the goal (any heading),
    and each of the five actions executed once from each through the MuJoCo task.

    Returns a flat TensorDict ``[5 * n_per_action]`` in TorchRL's transition layout:
    ``observation [N, 4]``, ``action [N, 5]`` one-hot, ``("next", "observation")``,
    ``("next", "reward") [N, 1]`` and ``("next", "terminated") [N, 1]``. Pose ``i``'s five
    transitions are rows ``5 i .. 5 i + 4``, so the first ``5 k`` rows hold ``k`` per action.
    ``stream`` (``"train"`` or ``"held_out"``) picks one of two independent random streams for
    the same ``seed``, so training and held-out poses never share draws.
    """
    if n_per_action <= 0:
        raise ValueError(f"n_per_action must be positive, got {n_per_action}")
    if stream not in _STREAMS:
        raise ValueError(f"stream must be one of {sorted(_STREAMS)}, got {stream!r}")
    random = np.random.RandomState(np.random.SeedSequence([seed, _STREAMS[stream]]).generate_state(1))
    env = navigation.reach(random=random, **task_kwargs)
    task, num_actions = env.task, len(env.task.turns)
    n = n_per_action * num_actions
    obs, nxt = np.empty((n, navigation.OBS_DIM), np.float32), np.empty((n, navigation.OBS_DIM), np.float32)
    reward, terminated = np.empty((n, 1), np.float32), np.empty((n, 1), bool)
    actions = np.tile(np.arange(num_actions), n_per_action)
    for i in range(n_per_action):
        pose = task.arena.sample_start(task.random)
        for a in range(num_actions):
            row = i * num_actions + a
            task.set_start_pose(pose)
            obs[row] = env.reset().observation["observation"]
            step = env.step(a)
            nxt[row], reward[row] = step.observation["observation"], step.reward
            terminated[row] = step.last() and step.discount == 0
    return TensorDict(
        {
            "observation": torch.from_numpy(obs),
            "action": torch.nn.functional.one_hot(torch.from_numpy(actions), num_actions),
            "next": {
                "observation": torch.from_numpy(nxt),
                "reward": torch.from_numpy(reward),
                "terminated": torch.from_numpy(terminated),
            },
        },
        batch_size=[n],
    )
