"""The evaluator: success rates of a fixed policy are reproducible, on noisy tasks too, and its
remembered steps give exactly the episodes stepped afresh."""

from __future__ import annotations

import functools

import numpy as np
import pytest
import torch

from envs import navigation
from envs.evaluation import Evaluator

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


def fresh_episodes(task: dict, starts, seed: int, q) -> tuple[list, float]:
    """The reference: every episode stepped afresh in a new env, start by start. Returns the
    calls the evaluator makes of ``q`` (at each step, the observations of the starts still
    running, in order) and the success rate."""
    paths, success = [], []
    for i, pose in enumerate(starts):
        env = navigation.reach(**task)
        env.task.random.seed(seed + i)
        env.task.set_start_pose(pose)
        step, path = env.reset(), []
        while not step.last():
            path.append(step.observation["observation"])
            step = env.step(int(q(torch.as_tensor(path[-1][None]))[0].argmax()))
        paths.append(path)
        success.append(step.reward > 0)
    calls = [np.stack([p[t] for p in paths if len(p) > t]) for t in range(max(map(len, paths)))]
    return calls, float(np.mean(success))


def drifting_policies(n: int, seed: int) -> list:
    """Greedy policies that change a little from one evaluation to the next, as a learner's
    do: the goal's bearing plus a smooth random preference that drifts."""
    g = torch.Generator().manual_seed(seed)
    weights, out = torch.randn(4, 5, generator=g), []
    for _ in range(n):
        weights = weights + 0.3 * torch.randn(4, 5, generator=g)
        out.append(functools.partial(drifted, weights=weights))
    return out


def drifted(obs: torch.Tensor, weights: torch.Tensor) -> torch.Tensor:
    return policy(obs) + 0.5 * torch.tanh(obs @ weights)


@pytest.mark.parametrize(
    "task", [{}, {"actuation_noise": 0.3, "observation_noise": 0.05, "step_limit": 12}], ids=["plain", "noisy"]
)
def test_remembered_steps_give_exactly_the_episodes_stepped_afresh(task):
    starts, policies = navigation.test_starts(12, 3), drifting_policies(6, seed=1)
    evaluator = Evaluator(task, starts, seed=5)
    other = Evaluator(task, navigation.validation_starts(12, 3))  # moves the shared envs in between
    assert other.envs is evaluator.envs
    steps = 0
    for q in policies:
        want_calls, want_score = fresh_episodes(task, starts, 5, q)
        calls = []
        score = evaluator.success_rate(lambda obs, q=q, calls=calls: calls.append(obs.numpy().copy()) or q(obs))
        assert score == want_score
        assert len(calls) == len(want_calls) and all(np.array_equal(a, b) for a, b in zip(calls, want_calls))
        steps += sum(len(c) for c in want_calls)
        other.success_rate(drifting_policies(1, seed=len(calls))[0])
    assert 0 < evaluator.simulated < steps  # the policies share prefixes: some steps were read back
    assert evaluator.remembered == evaluator.simulated + len(starts)  # every step once, and the resets


def test_a_memory_past_its_bound_is_cleared_and_scores_the_same():
    starts, policies = navigation.test_starts(12, 3), drifting_policies(3, seed=2)
    bounded, unbounded = Evaluator({}, starts, memory_bytes=0), Evaluator({}, starts)
    assert [bounded.success_rate(q) for q in policies] == [unbounded.success_rate(q) for q in policies]
    assert bounded.simulated > unbounded.simulated  # nothing carried from one evaluation to the next
    with pytest.raises(ValueError, match="memory_bytes"):
        Evaluator({}, starts, memory_bytes=-1)


def test_a_memory_bound_above_zero_keeps_steps_until_it_is_passed():
    from envs.evaluation import _NODE_BYTES

    starts, policies = navigation.test_starts(12, 3), drifting_policies(3, seed=2)
    first = Evaluator({}, starts)
    first.success_rate(policies[0])
    held = first.remembered  # what one evaluation leaves in memory
    bounded, afresh = Evaluator({}, starts, memory_bytes=held * _NODE_BYTES), Evaluator({}, starts, memory_bytes=0)
    simulated = []
    for q in policies:
        before = bounded.simulated, afresh.simulated
        assert bounded.success_rate(q) == afresh.success_rate(q)
        simulated.append((bounded.simulated - before[0], afresh.simulated - before[1]))
    assert simulated[0][0] == simulated[0][1]  # the first evaluation: nothing to read back
    assert 0 < simulated[1][0] < simulated[1][1]  # within the bound: the first one's steps read back
    assert bounded.remembered <= held + simulated[2][0] + len(starts)  # past it: cleared before the third
    assert simulated[2][0] == simulated[2][1]
