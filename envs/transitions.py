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


CONTINUOUS_TASKS = ("navigation", "point_mass")  # the real-valued-action tasks


def collect_continuous_transitions(
    n: int, seed: int = 0, *, stream: str = "train", task: str = "navigation", frame_skip: int = 1, **task_kwargs
) -> TensorDict:
    """``n`` transitions of a real-valued-action task, each from an independent random state
    with an action drawn uniformly from ``[−1, 1]²``, for training a
    :class:`~ebnn_rl.state_action_model.StateActionModel`.

    ``task="navigation"``: :func:`envs.navigation.reach_continuous` (``task_kwargs`` go to it),
    starts uniform over the free arena outside the goal; ``task="point_mass"``: dm_control's
    ``point_mass`` ``easy``, positions uniform in ``[−0.29, 0.29]²`` and velocities in
    ``[−0.5, 0.5]²``, observation ``(position, velocity)`` as TorchRL's ``DMControlEnv`` gives it
    (its two entries concatenated); ``frame_skip`` repeats each action that many control steps
    and sums their rewards, as TorchRL's ``DMControlEnv(frame_skip=...)`` does. Returns a flat
    TensorDict ``[n]``: ``observation [n, 4]``, ``action [n, 2]``, ``("next", "observation" /
    "reward" / "terminated")``; ``stream`` as in :func:`collect_transitions`.
    """
    if n <= 0:
        raise ValueError(f"n must be positive, got {n}")
    if stream not in _STREAMS:
        raise ValueError(f"stream must be one of {sorted(_STREAMS)}, got {stream!r}")
    if task not in CONTINUOUS_TASKS:
        raise ValueError(f"task must be one of {CONTINUOUS_TASKS}, got {task!r}")
    if int(frame_skip) != frame_skip or frame_skip < 1 or (task == "navigation" and frame_skip != 1):
        raise ValueError(f"frame_skip must be a positive integer (1 on navigation), got {frame_skip!r}")
    random = np.random.RandomState(np.random.SeedSequence([seed, _STREAMS[stream], 28]).generate_state(1))
    if task == "navigation":
        env = navigation.reach_continuous(random=random, **task_kwargs)
    else:
        if task_kwargs:
            raise TypeError(f"point_mass takes no task arguments, got {sorted(task_kwargs)}")
        from dm_control import suite

        env = suite.load("point_mass", "easy", task_kwargs={"random": random})
    rows = {k: [] for k in ("observation", "action", "next_observation", "reward", "terminated")}
    for _ in range(n):
        if task == "navigation":
            env.task.set_start_pose(env.task.arena.sample_start(random))
            first = env.reset()
        else:
            env.reset()
            with env.physics.reset_context():
                env.physics.data.qpos[:] = random.uniform(-0.29, 0.29, size=2)
                env.physics.data.qvel[:] = random.uniform(-0.5, 0.5, size=2)
            first = env._task.get_observation(env.physics), None
        action = random.uniform(-1.0, 1.0, size=2)
        step, reward = _repeat(env, action, int(frame_skip))
        obs = first.observation if task == "navigation" else first[0]
        rows["observation"].append(_flat_observation(obs))
        rows["action"].append(action)
        rows["next_observation"].append(_flat_observation(step.observation))
        rows["reward"].append([reward])
        rows["terminated"].append([step.last() and step.discount == 0])
    as_tensor = {k: torch.as_tensor(np.asarray(v), dtype=torch.bool if k == "terminated" else torch.float32)
                 for k, v in rows.items()}  # fmt: skip
    return TensorDict(
        {"observation": as_tensor["observation"], "action": as_tensor["action"],
         "next": {"observation": as_tensor["next_observation"], "reward": as_tensor["reward"],
                  "terminated": as_tensor["terminated"]}},
        batch_size=[n],
    )  # fmt: skip


def _repeat(env, action, frame_skip: int):
    """``action`` for ``frame_skip`` control steps (fewer where the episode ends): the last step
    and the summed reward."""
    reward = 0.0
    for _ in range(frame_skip):
        step = env.step(action)
        reward += step.reward
        if step.last():
            break
    return step, reward


def _flat_observation(observation) -> np.ndarray:
    """A dm_env observation dict as one vector, its entries in order (``CatTensors``'s)."""
    return np.concatenate([np.asarray(v, dtype=np.float64).reshape(-1) for v in observation.values()])
