"""The recipe's learners: replay keeps the memory equal to the stored transitions, in order, and
refuses a replay buffer whose storage has wrapped around."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir
from tensordict import TensorDict
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer

from ebnn_rl import keys
from ebnn_rl.models import ActionModels
from recipes.run.learners import LocalQuadraticLearner, stored

CONFIG = Path(__file__).resolve().parents[1] / "recipes" / "config"


def episode(traj_id: int, T: int = 4) -> TensorDict:
    gen = torch.Generator().manual_seed(traj_id)
    done = torch.zeros(T, 1, dtype=torch.bool)
    done[-1] = True
    return TensorDict(
        {
            "observation": torch.randn(T, 4, generator=gen),
            "action": torch.nn.functional.one_hot(torch.randint(5, (T,), generator=gen), 5),
            keys.MODEL_JACOBIAN: torch.eye(4).expand(T, 4, 4).clone(),
            keys.REWARD_GRADIENT: torch.zeros(T, 4),
            keys.SLOPE_WEIGHT: torch.rand(T, 1, generator=gen),
            ("collector", "traj_ids"): torch.full((T,), traj_id),
            "next": {"observation": torch.randn(T, 4, generator=gen), "reward": torch.randn(T, 1, generator=gen),
                     "done": done, "terminated": done},
        },
        [T],
    )  # fmt: skip


def test_replay_keeps_the_memory_equal_to_the_stored_transitions():
    with initialize_config_dir(config_dir=str(CONFIG), version_base="1.3"):
        cfg = compose("train")
    learner = LocalQuadraticLearner(cfg, None)
    rb = TensorDictReplayBuffer(storage=LazyTensorStorage(100))
    for traj in range(1, 4):
        rb.extend(episode(traj))
        data = learner.replay(rb, sweeps=2)
        q = learner.q
        torch.testing.assert_close(q.states, data["observation"])
        torch.testing.assert_close(q.values, data[keys.VALUE_TARGET].squeeze(-1))
        torch.testing.assert_close(q.slopes, data[keys.SLOPE_TARGET])


def test_a_wrapped_storage_is_refused_not_misordered():
    rb = TensorDictReplayBuffer(storage=LazyTensorStorage(10))
    for traj in range(1, 4):  # 12 transitions into 10 slots: the third episode overwrites the first
        rb.extend(episode(traj))
    with pytest.raises(RuntimeError, match="wrapped around"):
        stored(rb)  # main: rb[:len(rb)] silently puts episode 3's start before episode 2


def test_the_neural_q_is_continuous_across_the_bearing_cut():
    with initialize_config_dir(config_dir=str(CONFIG), version_base="1.3"):
        cfg = compose("train", overrides=["learner=mlp"])
    from envs.torchrl_env import make_env
    from recipes.run.learners import MLPLearner

    learner = MLPLearner(cfg, make_env(seed=0).action_spec)
    below = torch.tensor([[0.5, math.pi - 1e-4, 0.4, 0.3], [0.5, 0.3, 0.4, math.pi - 1e-4]])
    above = below.clone()
    above[0, 1], above[1, 3] = -math.pi + 1e-4, -math.pi + 1e-4
    torch.testing.assert_close(learner.action_values(below), learner.action_values(above), atol=1e-3, rtol=0)
    # ∂Q/∂θ by autograd through the encoding equals a finite difference
    action = torch.nn.functional.one_hot(torch.tensor([2, 4]), 5)
    value, slope = learner.value_and_slope(below, action)
    h = 1e-3
    shifted = below.clone()
    shifted[0, 1] -= h
    shifted[1, 3] -= h
    fd = (value - learner.value_and_slope(shifted, action)[0]) / h
    torch.testing.assert_close(torch.stack([slope[0, 1], slope[1, 3]]), fd, atol=1e-2, rtol=1e-2)


@pytest.mark.parametrize("act_with", ["online", "target"])
def test_the_neural_policy_reads_the_network_it_is_told_to(act_with):
    with initialize_config_dir(config_dir=str(CONFIG), version_base="1.3"):
        cfg = compose("train", overrides=["learner=mlp", f"learner.act_with={act_with}"])
    from envs.torchrl_env import make_env
    from recipes.run.learners import MLPLearner

    env = make_env(seed=0)
    learner = MLPLearner(cfg, env.action_spec)
    with torch.no_grad():  # the target network drifts from the online one
        for p in learner.loss.target_value_network_params.values(True, True):
            if p.dtype.is_floating_point:
                p.mul_(1.5)
    obs = torch.randn(6, 4)
    online = learner.net(obs)
    chosen = learner.action_values(obs)
    if act_with == "online":
        torch.testing.assert_close(chosen, online)
    else:
        assert (chosen - online).abs().max() > 1e-3
    td = env.reset()
    torch.testing.assert_close(learner.greedy(td)["action_value"], learner.action_values(td["observation"]))
    # the policy's tensors are the loss's own, not copies: trained by the optimiser (online) or
    # written in place by SoftUpdate and load_state_dict (target)
    policy = list(learner.greedy.parameters())
    if act_with == "online":
        assert policy and {id(p) for p in policy} <= {id(p) for p in learner.loss.parameters()}
    else:
        target = {p.data_ptr() for p in learner.loss.target_value_network_params.values(True, True)}
        assert policy and all(p.data_ptr() in target and not p.requires_grad for p in policy)
        with torch.no_grad():
            for p in learner.net.parameters():
                p.add_(0.5)
        before = learner.action_values(obs)
        learner.updater.step()  # the target moves toward the online network
        assert (learner.action_values(obs) - before).abs().max() > 1e-3
        other = MLPLearner(cfg, env.action_spec)
        learner.load_state_dict(other.state_dict())
        torch.testing.assert_close(learner.action_values(obs), other.action_values(obs))


@pytest.mark.parametrize("learner", ["local_quadratic", "mlp"])
def test_the_curvature_options_reach_the_explainer_the_weighting_and_the_learner(learner):
    # learner=<name>_curvature: the explanation carries the models' Hessians, the weighting C_t²,
    # and the learner fits curvature targets with the kept weight; <name> alone has none of it
    from envs.torchrl_env import make_env
    from recipes.run.build import make_explain, make_learner

    action_spec = make_env(seed=0).action_spec
    for name, on in ((learner, False), (f"{learner}_curvature", True)):
        with initialize_config_dir(config_dir=str(CONFIG), version_base="1.3"):
            cfg = compose("train", overrides=[f"learner={name}"])
        explainer, weighting = make_explain(cfg, theory=ActionModels(4, 5))
        assert explainer.curvature == on and weighting.curvature == on
        built = make_learner(cfg, action_spec)
        if learner == "mlp":
            assert built.loss.curvature == on
            assert built.loss.curvature_coef.item() == pytest.approx(cfg.learner.curvature_coef)
            assert built.loss.value_estimator.curvature == on
        else:
            assert built.q.curvature == on and built.trainer.estimator.curvature == on
            assert built.trainer.curvature_coef == cfg.learner.curvature_coef
        assert (cfg.learner.curvature_coef > 0) == on
