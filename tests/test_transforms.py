"""ModelJacobianExplainer and AccuracyWeighting: the TorchRL transform contract."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.envs import Compose, StepCounter, TransformedEnv

from ebnn_rl import functional as F
from ebnn_rl import keys
from ebnn_rl.models import ActionModels
from ebnn_rl.state_action_model import StateActionModel
from ebnn_rl.transforms import AccuracyWeighting, ModelJacobianExplainer, StateActionExplainer, WholeEpisodes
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
    acc, done = td[keys.ACCURACY].reshape(-1).tolist(), td["next", "done"].reshape(-1).tolist()
    expected, product = [0.0] * len(acc), 1.0
    for t in reversed(range(len(acc))):  # C_t = c_t · C_{t+1}, restarted at each episode's last step
        product = acc[t] * (1.0 if done[t] else product)
        expected[t] = product
    torch.testing.assert_close(td[keys.SLOPE_WEIGHT].reshape(-1), torch.tensor(expected, dtype=torch.float32))


def test_replay_buffer_explains_on_write(theory, episodes):
    rb = TensorDictReplayBuffer(storage=LazyTensorStorage(1000), batch_size=16)
    rb.append_transform(Compose(explainer(theory), AccuracyWeighting("lob")), invert=True)
    rb.extend(episodes.clone())
    stored = rb[:]
    reference = Compose(explainer(theory), AccuracyWeighting("lob"))(episodes.clone())
    torch.testing.assert_close(stored[keys.SLOPE_WEIGHT], reference[keys.SLOPE_WEIGHT])
    torch.testing.assert_close(stored[keys.MODEL_JACOBIAN], reference[keys.MODEL_JACOBIAN])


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
    with pytest.raises(RuntimeError, match="whole episodes"):
        TransformedEnv(make_env(seed=0), AccuracyWeighting()).rollout(3)
    env = TransformedEnv(make_env(seed=0))
    with pytest.raises(RuntimeError, match="whole episodes"):
        env.append_transform(Compose(AccuracyWeighting()))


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
    with pytest.raises(TypeError, match="ActionModels or a model"):
        ModelJacobianExplainer("theory.pt", max_prediction_error=1.0)
    with pytest.raises(ValueError, match="last dim 4"):
        explainer(theory)(
            TensorDict(observation=torch.zeros(2, 3), action=torch.zeros(2, 5), batch_size=[2]).set(
                "next", TensorDict(observation=torch.zeros(2, 3), reward=torch.zeros(2, 1), batch_size=[2])
            )
        )


def test_an_empty_batch_gives_empty_explanations_and_weights(theory, episodes):
    td = Compose(explainer(theory), AccuracyWeighting("lob"))(episodes[:0].clone())
    assert td[keys.MODEL_JACOBIAN].shape == (0, 4, 4) and td[keys.SLOPE_WEIGHT].shape == (0, 1)


# ------------------------------------------------------ any model, constant weights, WholeEpisodes


def test_any_model_is_explained_by_torch_func_as_the_closed_form(theory, episodes):
    # the planners' interface, model(observation, action) -> (next_observation, reward)
    generic = ModelJacobianExplainer(lambda s, a: theory(s, a), max_prediction_error=0.5, angle_dims=(1, 3))
    got, want = generic(episodes.clone()), explainer(theory)(episodes.clone())
    for key in keys.EXPLANATION:
        torch.testing.assert_close(got[key], want[key], atol=1e-5, rtol=1e-4)
    # a model with a known Jacobian: s' = A s, r̂ = w·s
    A, w = torch.randn(4, 4), torch.randn(4)
    linear = ModelJacobianExplainer(lambda s, a: (s @ A.T, (s @ w)[..., None]), max_prediction_error=1.0)
    out = linear(episodes.clone())
    torch.testing.assert_close(out[keys.MODEL_JACOBIAN], A.expand(len(episodes), 4, 4))
    torch.testing.assert_close(out[keys.REWARD_GRADIENT], w.expand(len(episodes), 4))


@pytest.mark.parametrize("mode, value", [("uniform", 1.0), ("none", 0.0)])
def test_constant_weights_need_no_explanation(episodes, mode, value):
    out = AccuracyWeighting(mode)(episodes.clone())  # main: KeyError ('ebnn', 'accuracy')
    assert out[keys.SLOPE_WEIGHT].shape == (len(episodes), 1) and (out[keys.SLOPE_WEIGHT] == value).all()


def test_every_transform_is_refused_in_a_serial_and_a_parallel_env(theory):
    from torchrl.envs import ParallelEnv, SerialEnv

    for transform in (lambda: explainer(theory), AccuracyWeighting, WholeEpisodes):
        for batched in (SerialEnv, ParallelEnv):
            env = batched(2, lambda: make_env(seed=0))
            with pytest.raises(RuntimeError, match="env"):
                TransformedEnv(env, transform()).rollout(3)
            if not env.is_closed:
                env.close()


def flat_stream(batches):
    return torch.cat([b.reshape(-1) for b in batches])


def test_whole_episodes_holds_each_trajectory_until_it_ends():
    torch.manual_seed(0)  # the random policy's actions: data whose last episode has not ended
    collector = Collector(lambda: make_env(seed=7), None, frames_per_batch=25, total_frames=100)
    batches = list(collector)
    collector.shutdown()
    hold, out = WholeEpisodes(), []
    for batch in batches:
        released = hold(batch)
        if released is not None:
            out.append(released)
            assert released["next", "done"][-1].item()  # whole episodes only
    stored = torch.cat(out)
    ids = stored[keys.TRAJ_IDS]
    flat = flat_stream(batches)
    for i in ids.unique().tolist():  # each ended trajectory whole, in time order
        assert (stored[ids == i] == flat[flat[keys.TRAJ_IDS] == i]).all()
    unfinished = flat[~torch.isin(flat[keys.TRAJ_IDS], ids)]
    assert hold.pending == len(unfinished) > 0 and not unfinished["next", "done"].any()
    # the held steps are part of the state dict: a restored holder releases the same episode
    restored = WholeEpisodes()
    restored.load_state_dict(hold.state_dict())
    assert restored.pending == hold.pending
    done = unfinished[-1:].clone()
    done["next", "done"][:] = True
    torch.testing.assert_close(restored(done.clone())["observation"], hold(done.clone())["observation"])


def test_whole_episodes_of_a_padded_batch_and_bad_input():
    collector = Collector(lambda: make_env(seed=8), None, frames_per_batch=60, trajs_per_batch=3, total_frames=-1)
    padded = next(iter(collector))  # [3, T] padded, ("collector", "mask")
    collector.shutdown()
    mask = padded[keys.COLLECTOR_MASK]
    out = WholeEpisodes()(padded)
    assert len(out) == mask.sum() and keys.COLLECTOR_MASK not in out.keys(True)
    with pytest.raises(KeyError, match="traj_ids"):
        WholeEpisodes()(padded.exclude(keys.TRAJ_IDS))
    with pytest.raises(TypeError, match="Transform or callable"):
        WholeEpisodes("explain")


def test_explainer_state_dict_round_trip(theory, episodes):
    other = explainer(ActionModels(4, 5, 12, angle_dims=(1, 3)), state_scale=2.0)
    other.load_state_dict(explainer(theory).state_dict())
    for key in keys.EXPLANATION:
        torch.testing.assert_close(other(episodes.clone())[key], explainer(theory)(episodes.clone())[key])
    with pytest.raises(KeyError, match="no keys"):
        explainer(theory).set_keys(no_such_key=("ebnn", "x"))


# --------------------------------------------------------- real-valued actions
def test_state_action_explainer_on_a_padded_continuous_rollout():
    from ebnn_rl.state_action_model import StateActionModel
    from ebnn_rl.transforms import StateActionExplainer

    torch.manual_seed(0)
    model = StateActionModel(4, 2, hidden=8, angle_dims=(1, 3))
    collector = Collector(lambda: make_env(seed=2, continuous=True), None, frames_per_batch=60, total_frames=60,
                          split_trajs=True)  # fmt: skip  # [trajectories, T], padded, masked
    batch = next(iter(collector))
    collector.shutdown()
    mask = batch[keys.COLLECTOR_MASK]
    assert not mask.all(), "the test needs padded steps"
    explain = StateActionExplainer(model, max_prediction_error=0.5)
    assert explain.angle_dims == (1, 3)  # the model's own
    td = explain(batch.clone())
    valid = batch[mask]
    obs, act = valid["observation"], valid["action"].float()
    want = F.state_action_explanation(model, obs, act)
    for key, value in zip((*keys.EXPLANATION[:4], keys.MODEL_ACTION_JACOBIAN, keys.REWARD_ACTION_GRADIENT),
                          (*want[:4], want[4], want[5])):  # fmt: skip
        torch.testing.assert_close(td[key][mask], value)
        assert td[key][~mask].abs().sum() == 0 or key == keys.PREDICTED_OBSERVATION
    acc = F.one_step_accuracy((want[0], want[1]), (valid["next", "observation"], valid["next", "reward"]), 0.5,
                              angle_dims=(1, 3))  # fmt: skip
    torch.testing.assert_close(td[keys.ACCURACY][mask], acc)
    assert (td[keys.ACCURACY][~mask] == 0).all()
    with pytest.raises(ValueError, match="real-valued"):
        explain(batch.clone().set("action", batch["action"].long()))
    with pytest.raises(TypeError, match="discrete actions"):
        StateActionExplainer(ActionModels(4, 5), max_prediction_error=0.5)


# --------------------------------------------------------------------------------- curvature


def test_explainer_with_curvature_writes_the_models_second_derivatives():
    torch.manual_seed(0)
    models = ActionModels(4, 5, angle_dims=(1, 3))
    td = TensorDict({"observation": torch.randn(2, 6, 4), "action": torch.randint(0, 5, (2, 6)),
                     "next": {"observation": torch.randn(2, 6, 4), "reward": torch.randn(2, 6, 1)}},
                    batch_size=[2, 6])  # fmt: skip
    out = ModelJacobianExplainer(models, max_prediction_error=1.0, curvature=True)(td.clone())
    plain = ModelJacobianExplainer(models, max_prediction_error=1.0)(td.clone())
    *_, hess, rho2 = models.explain_curvature(td["observation"], td["action"])
    torch.testing.assert_close(out[keys.MODEL_HESSIAN], hess)
    torch.testing.assert_close(out[keys.REWARD_HESSIAN], rho2)
    for key in keys.EXPLANATION:  # the first-order explanation is unchanged
        torch.testing.assert_close(out[key], plain[key])
    assert keys.MODEL_HESSIAN not in plain.keys(True)
    # any model: by torch.func, the same numbers
    generic = ModelJacobianExplainer(lambda s, a: models(s, a), max_prediction_error=1.0, angle_dims=(1, 3),
                                     curvature=True)(td.clone())  # fmt: skip
    torch.testing.assert_close(generic[keys.MODEL_HESSIAN], hess, atol=1e-5, rtol=1e-4)
    torch.testing.assert_close(F.model_curvature_explanation(models, td["observation"], td["action"])[5], rho2,
                               atol=1e-5, rtol=1e-4)  # fmt: skip


def test_curvature_weight_is_the_slope_weight_squared():
    td = TensorDict({keys.ACCURACY: torch.tensor([[0.9], [0.5], [1.0]]),
                     "next": {"done": torch.tensor([[False], [False], [True]])}}, batch_size=[3])  # fmt: skip
    out = AccuracyWeighting("lob", curvature=True)(td.clone())
    torch.testing.assert_close(out[keys.SLOPE_WEIGHT], torch.tensor([[0.45], [0.5], [1.0]]))
    torch.testing.assert_close(out[keys.CURVATURE_WEIGHT], torch.tensor([[0.45**2], [0.25], [1.0]]))
    torch.testing.assert_close(AccuracyWeighting("lob", curvature=True, curvature_power=1)(td.clone())[
        keys.CURVATURE_WEIGHT], out[keys.SLOPE_WEIGHT])  # fmt: skip
    for mode, value in (("uniform", 1.0), ("none", 0.0)):
        assert (AccuracyWeighting(mode, curvature=True)(td.clone())[keys.CURVATURE_WEIGHT] == value).all()
    assert keys.CURVATURE_WEIGHT not in AccuracyWeighting("lob")(td.clone()).keys(True)
    for bad in (0, -1.0, float("inf"), "2"):
        with pytest.raises(ValueError, match="curvature_power"):
            AccuracyWeighting("lob", curvature=True, curvature_power=bad)


def test_state_action_explainer_refuses_curvature():
    with pytest.raises(NotImplementedError, match="discrete actions"):
        StateActionExplainer(StateActionModel(3, 2), max_prediction_error=1.0, curvature=True)
