"""Evaluation of the greedy policy: success rate from a fixed set of start poses."""

from __future__ import annotations

import functools
import json

import mujoco as mj
import numpy as np
import torch

from envs import navigation

_STATE = mj.mjtState.mjSTATE_INTEGRATION  # everything mj_step reads: the warmstart and controls too
_NODE_BYTES = 800  # a remembered step: its node, observation, reward and physics state (measured: 756)
_RNG_BYTES = 2_200  # a RandomState's state (624 words), remembered on noisy tasks (measured: 2,884 in all)


class Evaluator:
    """Success rate of the greedy policy from a fixed set of start poses (batched over starts).

    On a noisy task (``actuation_noise``, ``observation_noise``) start ``i`` draws its noise from
    ``RandomState(seed + i)``, reseeded at every evaluation: the same policy always gets the same
    score, and successive evaluations see the same noise (common random numbers).

    An episode from a start is a function of its actions alone (the task's noise is reseeded),
    so every step ever simulated is remembered, per start, in a tree of action sequences with
    the outcome and the exact physics state after it (MuJoCo's integration state, the task's
    random state): where a later evaluation's policy repeats actions already taken from that
    start, their outcomes are read back, and the physics runs (from the state restored) only
    where it departs from every earlier episode. The numbers are those of stepping every
    episode afresh (tested). A remembered step takes about 0.8 kB (3 kB on a noisy task); the
    tree is cleared before an evaluation once it holds more than ``memory_bytes`` (the default
    64 MiB: about 84,000 steps, 22,000 noisy; a neural run of the study simulates 57,000; ``0``:
    nothing is remembered from one evaluation to the next).

    Evaluators of the same task in one process share their envs (building 100 dm_control envs
    costs about a second, once per process rather than once per run of a sweep): a step is
    simulated only after restoring its start's state into the env, so nothing carries over."""

    def __init__(self, task: dict, starts: np.ndarray, seed: int = 0, memory_bytes: int = 64 * 2**20):
        if int(memory_bytes) != memory_bytes or memory_bytes < 0:
            raise ValueError(f"memory_bytes must be a non-negative integer, got {memory_bytes!r}")
        self.starts, self.seed = starts, int(seed)
        config = navigation.task_config(**task)  # the task's identity: equal tasks share envs however written
        self.envs = _envs(json.dumps(config), len(starts))
        self.step_limit = config["step_limit"]
        noisy = bool(config["actuation_noise"] or config["observation_noise"])
        self._max_steps = int(memory_bytes) // (_NODE_BYTES + noisy * _RNG_BYTES)
        self._noisy = noisy
        self._roots: list[_Step | None] = [None] * len(starts)
        self._in: list[_Step | None] = [None] * len(starts)
        self.remembered = 0  # steps in the tree now
        self.simulated = 0  # steps simulated so far (the rest were read back)

    def success_rate(self, action_values) -> float:
        if self.remembered > self._max_steps:  # a bounded memory: start afresh
            self._roots, self.remembered = [None] * len(self.envs), 0
        self._in = [None] * len(self.envs)  # the step each env's physics is at (another evaluator may have moved it)
        at = [self._root(i) for i in range(len(self.envs))]  # each start's place in its tree
        obs = np.stack([node.observation for node in at])
        alive = np.ones(len(self.envs), dtype=bool)
        success = np.zeros(len(self.envs), dtype=bool)
        for _ in range(self.step_limit):
            idx = np.flatnonzero(alive)
            if not len(idx):
                break
            actions = action_values(torch.as_tensor(obs[idx])).argmax(-1).tolist()
            new = [(i, a) for i, a in zip(idx, actions) if a not in at[i].children]
            if new:
                self._simulate(new, at)
            for i, a in zip(idx, actions):
                at[i] = node = at[i].children[a]
                obs[i] = node.observation
                if node.last:
                    alive[i] = False
                    success[i] = node.reward > 0
        return float(success.mean())

    def _root(self, i: int) -> _Step:
        """Start ``i``'s reset: simulated the first time, then remembered."""
        if self._roots[i] is None:
            env = self.envs[i]
            observation = self._reset(env, self.starts[i], self.seed + i)
            self._roots[i] = self._in[i] = _Step(observation, 0.0, False, 0, self._state(env))
            self.remembered += 1
        return self._roots[i]

    def _simulate(self, new: list, at: list) -> None:
        """Steps env ``i`` by action ``a`` from the state of ``at[i]`` (restored unless the env is
        there), for every ``(i, a)`` in ``new``, and remembers the outcomes. This is dm_control's
        ``Environment.step``, its parts called directly so that the observations of all these envs
        are computed at once (:func:`~envs.navigation.observe`; tested equal to ``env.step``)."""
        tasks, physics, rewards = [], [], []
        for i, a in new:
            env = self.envs[i]
            if self._in[i] is not at[i]:
                self._restore(env, at[i])
            env.task.before_step(a, env.physics)
            env.physics.step(navigation.N_SUB_STEPS)
            env.task.after_step(env.physics)
            rewards.append(float(env.task.get_reward(env.physics)))
            tasks.append(env.task)
            physics.append(env.physics)
        observations = navigation.observe(tasks, physics)
        for (i, a), task, p, observation, reward in zip(new, tasks, physics, observations, rewards):
            depth = at[i].depth + 1
            # dm_control's time limit (a step count; `reach` sets it half a step short), then the task's ending
            last = depth >= self.step_limit or task.get_termination(p) is not None
            node = _Step(observation, reward, last, depth)
            if not last:  # nothing follows a last step: no state to keep
                node.state = self._state(self.envs[i])
            at[i].children[a] = self._in[i] = node
        self.remembered += len(new)
        self.simulated += len(new)

    def _state(self, env) -> tuple:
        physics = env.physics
        state = np.empty(mj.mj_stateSize(physics.model.ptr, _STATE))
        mj.mj_getState(physics.model.ptr, physics.data.ptr, state, _STATE)
        return state, env.task.random.get_state() if self._noisy else None

    @staticmethod
    def _restore(env, node: _Step) -> None:
        """Puts ``env``'s physics and noise stream in their state after ``node``'s step."""
        state, random = node.state
        physics = env.physics
        mj.mj_setState(physics.model.ptr, physics.data.ptr, state, _STATE)
        if random is not None:
            env.task.random.set_state(random)

    @staticmethod
    def _reset(env, pose, seed: int) -> np.ndarray:
        env.task.random.seed(seed)  # the noise stream starts afresh with every evaluation
        env.task.set_start_pose(pose)
        return env.reset().observation["observation"]


class _Step:
    """A remembered step: what it gave, where it left the physics, and the steps after it."""

    __slots__ = ("children", "depth", "last", "observation", "reward", "state")

    def __init__(self, observation, reward: float, last: bool, depth: int, state=None):
        self.observation, self.reward, self.last, self.depth = observation, reward, last, depth
        self.state, self.children = state, {}


@functools.lru_cache(maxsize=4)
def _envs(task: str, n: int) -> tuple:
    """``n`` envs of the task whose :func:`~envs.navigation.task_config` is ``task`` (as JSON),
    built once per process."""
    return tuple(navigation.reach(**json.loads(task)) for _ in range(n))
