"""ModelJacobianExplainer and AccuracyWeighting: the TorchRL transform contract."""

from __future__ import annotations

import copy

import pytest
import torch
from tensordict import TensorDict
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.envs import Compose, StepCounter, TransformedEnv

from ebnn_rl import functional as F
from ebnn_rl import keys
from ebnn_rl.models import ActionModels
from ebnn_rl.transforms import AccuracyWeighting, ModelJacobianExplainer
from envs.torchrl_env import make_env
from envs.transitions import collect_transitions


@pytest.fixture(scope="module")
def theory():
    return ActionModels(4, 5, 12, angle_dims=(1, 3)).fit(collect_transitions(300, seed=0), steps=600)


@pytest.fixture(scope="module")
def episodes():
    collector = Collector(
        lambda: make_env(seed=1), None, frames_per_batch=50, trajs_per_batch=4, traj_format="cat", total_frames=-1
    )
    batch = next(iter(collector))
    collector.shutdown()
    return batch


def explainer(theory, **kw):
    return ModelJacobianExplainer(theory, max_prediction_error=kw.pop("max_prediction_error", 0.5), **kw)


def expected_explanation(theory, td, max_error=0.5):
    pred_obs, pred_rew, jac, rho = theory.explain(td["observation"], td["action"])
    acc = F.one_step_accuracy(
        (pred_obs, pred_rew), (td["next", "observation"], td["next", "reward"]), max_error, angle_dims=(1, 3)
    )
    return pred_obs, pred_rew, jac, rho, acc


def test_direct_call_on_a_trajectory(theory, episodes):
    td = explainer(theory)(episodes.clone())
    for key, value in zip(keys.EXPLANATION, expected_explanation(theory, episodes)):
        torch.testing.assert_close(td[key], value)
        assert td[key].dtype == torch.float32
    assert not td[keys.MODEL_JACOBIAN].requires_grad  # constants for learning
    assert ((td[keys.ACCURACY] >= 0) & (td[keys.ACCURACY] <= 1)).all()


def test_in_an_env_it_is_refused_not_shifted(theory):
    # in an env the root keys at step t would hold the explanation of step t - 1 (TorchRL carries
    # next entries to the root): refused at once, alone or inside a Compose
    for transform in (lambda: explainer(theory), lambda: Compose(StepCounter(), explainer(theory))):
        with pytest.raises(RuntimeError, match="cannot run inside an env"):
            TransformedEnv(make_env(seed=2), transform()).rollout(5)
    env = TransformedEnv(make_env(seed=2))
    with pytest.raises(RuntimeError, match="cannot run inside an env"):
        env.append_transform(explainer(theory))


def test_explainer_and_weighting_in_a_compose_on_a_trajectory(theory, episodes):
    td = Compose(explainer(theory), AccuracyWeighting("lob"))(episodes.clone())
    expected = F.n_step_accuracy(td[keys.ACCURACY], td["next", "done"])
    torch.testing.assert_close(td[keys.SLOPE_WEIGHT], expected)


def test_replay_buffer_explains_on_write(theory, episodes):
    rb = TensorDictReplayBuffer(storage=LazyTensorStorage(1000), batch_size=16)
    rb.append_transform(Compose(explainer(theory), AccuracyWeighting("lob")), invert=True)
    rb.extend(episodes.clone())
    stored = rb[:]
    reference = Compose(explainer(theory), AccuracyWeighting("lob"))(episodes.clone())
    torch.testing.assert_close(stored[keys.SLOPE_WEIGHT], reference[keys.SLOPE_WEIGHT])
    torch.testing.assert_close(stored[keys.MODEL_JACOBIAN], reference[keys.MODEL_JACOBIAN])
    sample = rb.sample()
    assert sample[keys.MODEL_JACOBIAN].shape == (16, 4, 4)


def test_clone_and_deepcopy(theory, episodes):
    t = explainer(theory)
    for other in (t.clone(), copy.deepcopy(t)):
        torch.testing.assert_close(other(episodes.clone())[keys.ACCURACY], t(episodes.clone())[keys.ACCURACY])
    w = AccuracyWeighting("uniform").set_keys(slope_weight=("ebnn", "w"))
    assert copy.deepcopy(w).tensor_keys.slope_weight == ("ebnn", "w")


def test_float64_input_gives_float32_output(theory, episodes):
    td = episodes.clone()
    for key in ("observation", ("next", "observation"), ("next", "reward")):
        td[key] = td[key].double()
    out = explainer(theory)(td)
    assert out[keys.MODEL_JACOBIAN].dtype == torch.float32
    torch.testing.assert_close(out[keys.ACCURACY], explainer(theory)(episodes.clone())[keys.ACCURACY])


def test_set_keys(theory, episodes):
    td = episodes.clone().rename_key_("observation", "obs")
    td["next"].rename_key_("observation", "obs")
    t = explainer(theory).set_keys(observation="obs", accuracy=("mine", "c"))
    out = t(td)
    assert ("mine", "c") in out.keys(True) and keys.ACCURACY not in out.keys(True)
    w = AccuracyWeighting().set_keys(accuracy=("mine", "c"), slope_weight=("mine", "C"))
    torch.testing.assert_close(w(out)["mine", "C"], F.n_step_accuracy(out["mine", "c"], out["next", "done"]))
    with pytest.raises(KeyError, match="no keys"):
        t.set_keys(observations="x")


@pytest.mark.parametrize("mode, value", [("uniform", 1.0), ("none", 0.0)])
def test_weighting_modes(theory, episodes, mode, value):
    td = AccuracyWeighting(mode)(explainer(theory)(episodes.clone()))
    assert (td[keys.SLOPE_WEIGHT] == value).all()


def test_weighting_on_a_time_batch(theory, episodes):
    # [B, T] batches (time last) give the same weights as each row alone
    td = explainer(theory)(episodes.clone())
    rows = [td[:5], td[5:10]]
    for row in rows:
        row["next", "done"][-1] = True
    stacked = torch.stack(rows)
    weights = AccuracyWeighting()(stacked)[keys.SLOPE_WEIGHT]
    for i, row in enumerate(rows):
        torch.testing.assert_close(weights[i], AccuracyWeighting()(row.clone())[keys.SLOPE_WEIGHT])


def test_weighting_refuses_an_env():
    env = TransformedEnv(make_env(seed=0), AccuracyWeighting())
    with pytest.raises(RuntimeError, match="whole episodes"):
        env.rollout(3)


def test_bad_input(theory, episodes):
    with pytest.raises(KeyError, match="'action'"):
        explainer(theory)(episodes.exclude("action"))
    with pytest.raises(KeyError, match=r"\('next', 'reward'\)"):
        explainer(theory)(episodes.exclude(("next", "reward")))
    bad = episodes.clone()
    bad["next", "observation"][3, 1] = float("nan")
    with pytest.raises(ValueError, match="next_observation has NaN"):
        explainer(theory)(bad)
    with pytest.raises(ValueError, match="mode"):
        AccuracyWeighting("lob*")
    with pytest.raises(ValueError, match="max_prediction_error"):
        explainer(theory, max_prediction_error=-1.0)
    with pytest.raises(ValueError, match="state_scale"):
        explainer(theory, state_scale=torch.tensor([1.0, 0.0, 1.0, 1.0]))
    with pytest.raises(TypeError, match="ActionModels"):
        ModelJacobianExplainer(torch.nn.Linear(4, 4), max_prediction_error=1.0)
    with pytest.raises(ValueError, match="last dim 4"):
        explainer(theory)(
            TensorDict(observation=torch.zeros(2, 3), action=torch.zeros(2, 5), batch_size=[2]).set(
                "next", TensorDict(observation=torch.zeros(2, 3), reward=torch.zeros(2, 1), batch_size=[2])
            )
        )


def test_an_empty_batch_gives_empty_explanations_and_weights(theory, episodes):
    td = Compose(explainer(theory), AccuracyWeighting("lob"))(episodes[:0].clone())
    assert td[keys.MODEL_JACOBIAN].shape == (0, 4, 4) and td[keys.SLOPE_WEIGHT].shape == (0, 1)
