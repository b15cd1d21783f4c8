"""The evaluator: success rates of a fixed policy are reproducible, on noisy tasks too."""

from __future__ import annotations

import numpy as np
import torch

from envs import navigation
from recipes.evaluation import Evaluator

TURNS = torch.deg2rad(torch.tensor(navigation.DEFAULT_TURN_ANGLES))


def policy(obs: torch.Tensor) -> torch.Tensor:  # head for the goal: the turn nearest its bearing
    return -(obs[..., 1:2] - TURNS).abs()


def scores(task: dict, seed: int = 0) -> list[float]:
    evaluator = Evaluator(task, navigation.test_starts(30, 0), seed=seed)
    return [evaluator.success_rate(policy) for _ in range(2)]


def test_a_noisy_evaluation_is_the_same_every_time_and_for_every_evaluator():
    noisy = {"actuation_noise": 0.3, "observation_noise": 0.05}
    first = scores(noisy)
    assert first[0] == first[1] == scores(noisy)[0]  # reseeded per evaluation; seeded per start


def test_the_seed_only_matters_where_there_is_noise():
    assert scores({}, seed=0) == scores({}, seed=7)
    noisy = {"actuation_noise": 0.3, "observation_noise": 0.05}
    ev0, ev7 = (Evaluator(noisy, navigation.test_starts(30, 0), seed=s) for s in (0, 7))
    obs = [
        np.stack([e._reset(env, p, e.seed + i) for i, (env, p) in enumerate(zip(e.envs, e.starts))]) for e in (ev0, ev7)
    ]
    assert not np.array_equal(obs[0], obs[1])  # other seeds, other observation noise


def test_evaluators_of_one_task_share_envs_and_leave_no_trace_in_each_other():
    noisy = {"actuation_noise": 0.3, "observation_noise": 0.05}
    test, validation = (Evaluator(noisy, navigation.start_poses(30, 0, split=s)) for s in ("test", "validation"))
    assert test.envs is validation.envs  # built once per process
    assert Evaluator({**noisy, "step_limit": 50}, navigation.test_starts(30, 0)).envs is test.envs  # defaults spelt out
    first = test.success_rate(policy)
    validation.success_rate(policy)
    assert test.success_rate(policy) == first
    assert Evaluator({}, navigation.test_starts(30, 0)).envs is not test.envs  # another task, other envs
