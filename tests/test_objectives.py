"""EBNNLoss: E6 against hand-made targets, finite differences, masks, keys, target nets, training."""

from __future__ import annotations

import copy
import dataclasses

import pytest
import torch
from tensordict import TensorDict
from torchrl.collectors import Collector
from torchrl.modules import QValueActor
from torchrl.objectives import SoftUpdate

from ebnn_rl import keys
from ebnn_rl.estimators import PrecomputedTargets, TDLambdaSlopeEstimator
from ebnn_rl.models import ActionModels
from ebnn_rl.objectives import EBNNLoss
from ebnn_rl.transforms import AccuracyWeighting, ModelJacobianExplainer
from envs.torchrl_env import make_env
from envs.transitions import collect_transitions


def linear_q(weights: torch.Tensor) -> torch.nn.Module:
    """Q(s, a) = W[a]·s, so ∂Q(s, a)/∂s = W[a]."""
    net = torch.nn.Linear(weights.shape[1], weights.shape[0], bias=False)
    with torch.no_grad():
        net.weight.copy_(weights)
    return net


def batch(n=8, d=4, seed=0):
    gen = torch.Generator().manual_seed(seed)
    return TensorDict(
        {
            "observation": torch.randn(n, d, generator=gen),
            "action": torch.nn.functional.one_hot(torch.randint(5, (n,), generator=gen), 5),
            keys.VALUE_TARGET: torch.randn(n, 1, generator=gen),
            keys.SLOPE_TARGET: torch.randn(n, d, generator=gen),
            keys.SLOPE_WEIGHT: torch.rand(n, 1, generator=gen),
        },
        batch_size=[n],
    )


def explained_episode(T=5, observation="observation") -> TensorDict:
    """One terminal episode with its explanation (Jacobians, reward slopes, slope weights)."""
    done = torch.zeros(T, 1, dtype=torch.bool)
    done[-1] = True
    states = torch.randn(T + 1, 4)  # s_0 .. s_T
    return TensorDict(
        {
            observation: states[:-1],
            "action": torch.nn.functional.one_hot(torch.arange(T) % 5, 5),
            keys.MODEL_JACOBIAN: torch.randn(T, 4, 4),
            keys.REWARD_GRADIENT: torch.randn(T, 4),
            keys.SLOPE_WEIGHT: torch.rand(T, 1),
            "next": {observation: states[1:], "reward": torch.randn(T, 1), "done": done, "terminated": done},
        },
        batch_size=[T],
    )


def given_loss(net, **kw) -> EBNNLoss:
    loss = EBNNLoss(net, **{"slope_coef": 1.0, **kw})  # β = 1: the golden values' own
    loss.make_value_estimator(PrecomputedTargets())
    return loss


def test_slope_loss_zero_when_gradient_equals_target():
    W = torch.randn(5, 4)
    td = batch()
    td[keys.SLOPE_TARGET] = W[td["action"].argmax(-1)]
    out = given_loss(linear_q(W), slope_coef=2.0)(td)
    assert out["loss_slope"].item() == pytest.approx(0.0, abs=1e-10)
    td[keys.SLOPE_TARGET] = td[keys.SLOPE_TARGET] + 0.5
    out = given_loss(linear_q(W), slope_coef=2.0)(td)
    # every step's error is ‖0.5·1‖² = 1, weighted by C_t, times β = 2
    assert out["loss_slope"].item() == pytest.approx(2.0 * td[keys.SLOPE_WEIGHT].mean().item(), rel=1e-5)
    assert out["slope_error"].item() == pytest.approx(1.0, rel=1e-5)


def test_value_loss_and_weighting_none_is_the_plain_value_loss():
    torch.manual_seed(0)
    net = torch.nn.Sequential(torch.nn.Linear(4, 8), torch.nn.Tanh(), torch.nn.Linear(8, 5))
    td = batch()
    chosen = (net(td["observation"]) * td["action"]).sum(-1, keepdim=True)
    plain = (chosen - td[keys.VALUE_TARGET]).square().mean()
    out = given_loss(net, weighting="none")(td)
    torch.testing.assert_close(out["loss_value"], plain)
    assert out["loss_slope"].item() == 0.0
    uniform = given_loss(net, weighting="uniform")(td)
    lob = given_loss(net, weighting="lob")(td)
    torch.testing.assert_close(uniform["loss_value"], plain)
    assert uniform["slope_weight"].item() == 1.0
    assert lob["loss_slope"] < uniform["loss_slope"]  # weights C_t < 1 shrink it


def test_slope_loss_gradient_matches_finite_differences():
    torch.manual_seed(1)
    net = torch.nn.Sequential(torch.nn.Linear(4, 6), torch.nn.Tanh(), torch.nn.Linear(6, 5)).double()
    td = batch().apply(lambda x: x.double() if x.is_floating_point() else x)
    loss = given_loss(net, delay_value=False)
    param = loss.value_network_params["module", "0", "weight"]
    (grad,) = torch.autograd.grad(loss(td)["loss_slope"], param)
    eps, numeric = 1e-6, torch.zeros_like(param)
    for i in range(param.shape[0]):
        for j in range(param.shape[1]):
            with torch.no_grad():
                param[i, j] += eps
                up = loss(td.clone())["loss_slope"].item()
                param[i, j] -= 2 * eps
                down = loss(td.clone())["loss_slope"].item()
                param[i, j] += eps
            numeric[i, j] = (up - down) / (2 * eps)
    torch.testing.assert_close(grad, numeric, rtol=1e-5, atol=1e-7)


def test_masked_steps_are_ignored():
    W = torch.randn(5, 4)
    td = batch()
    td["collector", "mask"] = torch.tensor([True] * 5 + [False] * 3)
    garbage = td.clone()
    garbage[keys.SLOPE_TARGET][5:] = 1e6
    garbage[keys.VALUE_TARGET][5:] = -1e6
    a, b = given_loss(linear_q(W))(td), given_loss(linear_q(W))(garbage)
    for name in ("loss_value", "loss_slope"):
        torch.testing.assert_close(a[name], b[name])
    plain = given_loss(linear_q(W))(td[:5].exclude("collector"))
    torch.testing.assert_close(a["loss_value"], plain["loss_value"])


def test_set_keys_end_to_end():
    W = torch.randn(5, 4)
    td = batch()
    td.rename_key_(keys.SLOPE_WEIGHT, ("mine", "C"))
    td.rename_key_("observation", "obs")
    td.rename_key_(keys.SLOPE_TARGET, ("mine", "slope"))
    loss = EBNNLoss(QValueActor(linear_q(W), in_keys=["obs"], action_space="one_hot"), slope_coef=1.0)
    loss.set_keys(slope_weight=("mine", "C"), observation="obs", slope_target=("mine", "slope"))
    loss.make_value_estimator(PrecomputedTargets())
    reference = given_loss(linear_q(W))(batch())
    torch.testing.assert_close(loss(td)["loss_slope"], reference["loss_slope"])
    assert ("mine", "C") in loss.in_keys


def test_default_estimator_and_make_value_estimator():
    loss = EBNNLoss(torch.nn.Linear(4, 5))
    est = loss.value_estimator
    assert isinstance(est, TDLambdaSlopeEstimator)
    assert est.gamma.item() == pytest.approx(0.8) and est.lmbda.item() == pytest.approx(0.7)
    loss.make_value_estimator(gamma=0.5, lmbda=0.1)
    assert loss.value_estimator.gamma.item() == pytest.approx(0.5)


def test_slope_coef_is_a_schedulable_buffer():
    loss = EBNNLoss(torch.nn.Linear(4, 5), slope_coef=1.0)
    loss.slope_coef = 0.25
    assert isinstance(loss.slope_coef, torch.Tensor) and loss.slope_coef.item() == 0.25
    assert "slope_coef" in dict(loss.named_buffers())


def test_targets_come_from_the_target_network():
    # with delay_value, Q̂ and ∇̂ bootstrap from the target parameters, which only SoftUpdate moves
    td = explained_episode()
    net = torch.nn.Sequential(torch.nn.Linear(4, 8), torch.nn.Tanh(), torch.nn.Linear(8, 5))
    loss = EBNNLoss(net, delay_value=True, slope_coef=1.0)
    target_net = copy.deepcopy(net)
    with torch.no_grad():
        for p in loss.value_network_params.values(True, True):
            p.add_(0.5)  # the online network moves; the targets must not
    expected = TDLambdaSlopeEstimator(gamma=0.8, lmbda=0.7, value_network=target_net)(td.clone())
    online = copy.deepcopy(loss.value_network)
    loss.value_network_params.data.to_module(online)  # the moved parameters, as a plain network
    want = given_loss(online, delay_value=False)(expected)
    got = loss(td)
    torch.testing.assert_close(got["loss_value"], want["loss_value"])
    torch.testing.assert_close(got["loss_slope"], want["loss_slope"])
    SoftUpdate(loss, tau=1.0).step()  # now the target network is the online one
    assert not torch.allclose(loss(td)["loss_value"], want["loss_value"])


def test_bad_input():
    with pytest.raises(ValueError, match="weighting"):
        EBNNLoss(torch.nn.Linear(4, 5), weighting="lob*")
    with pytest.raises(ValueError, match="slope_coef"):
        EBNNLoss(torch.nn.Linear(4, 5), slope_coef=-1.0)
    loss = given_loss(torch.nn.Linear(4, 5))
    with pytest.raises(KeyError, match="slope_weight"):
        loss(batch().exclude(keys.SLOPE_WEIGHT))
    with pytest.raises(KeyError, match="'action'"):
        loss(batch().exclude("action"))
    bad = batch()
    bad["action"] = torch.zeros(8, 3)
    with pytest.raises(ValueError, match="one-hot"):
        loss(bad)


def test_training_an_mlp_on_explained_episodes_lowers_both_losses():
    torch.manual_seed(0)
    theory = ActionModels(4, 5, 12, angle_dims=(1, 3)).fit(collect_transitions(1000, seed=0), steps=1500)
    collector = Collector(
        lambda: make_env(seed=0), None, frames_per_batch=50, trajs_per_batch=20, traj_format="cat", total_frames=-1
    )
    episodes = next(iter(collector))
    collector.shutdown()
    explained = AccuracyWeighting("lob")(ModelJacobianExplainer(theory, max_prediction_error=1.0)(episodes))
    net = torch.nn.Sequential(torch.nn.Linear(4, 32), torch.nn.Tanh(), torch.nn.Linear(32, 5))
    loss = EBNNLoss(QValueActor(net, in_keys=["observation"], action_space="one_hot"), slope_coef=1.0)
    updater = SoftUpdate(loss, tau=0.05)
    opt = torch.optim.Adam(loss.parameters(), lr=3e-3)
    first = loss(explained.clone())
    for _ in range(300):
        out = loss(explained.clone())
        opt.zero_grad()
        (out["loss_value"] + out["loss_slope"]).backward()
        opt.step()
        updater.step()
    last = loss(explained.clone())
    assert last["loss_value"] < 0.5 * first["loss_value"]
    assert last["loss_slope"] < 0.5 * first["loss_slope"]


def test_set_keys_renames_the_observation_of_a_plain_module():
    # a plain module is wrapped by the loss; renaming the data's keys must reach it and the estimator
    torch.manual_seed(0)
    net = torch.nn.Sequential(torch.nn.Linear(4, 8), torch.nn.Tanh(), torch.nn.Linear(8, 5))
    td = explained_episode(T=6, observation="obs")
    renamed = EBNNLoss(net, delay_value=False)
    renamed.set_keys(observation="obs")
    out = renamed(td.clone())
    plain = td.clone().rename_key_("obs", "observation")
    plain["next"].rename_key_("obs", "observation")
    expected = EBNNLoss(net, delay_value=False)(plain)
    torch.testing.assert_close(out["loss_value"], expected["loss_value"])
    torch.testing.assert_close(out["loss_slope"], expected["loss_slope"])


def test_reduction_sum_is_the_mean_times_the_batch():
    W = torch.randn(5, 4)
    td = batch()
    mean, total = given_loss(linear_q(W))(td.clone()), given_loss(linear_q(W), reduction="sum")(td.clone())
    torch.testing.assert_close(total["loss_value"], mean["loss_value"] * len(td))
    torch.testing.assert_close(total["loss_slope"], mean["loss_slope"] * len(td))


def test_an_empty_batch_is_refused_not_a_nan():
    with pytest.raises(ValueError, match="empty batch"):
        given_loss(linear_q(torch.randn(5, 4)))(batch()[:0])


# --------------------------------------- TorchRL's loss checklist (pytorch/rl test/objectives)


def actor(action_space="one_hot", seed=0):
    torch.manual_seed(seed)
    net = torch.nn.Sequential(torch.nn.Linear(4, 16), torch.nn.Tanh(), torch.nn.Linear(16, 5))
    return QValueActor(net, in_keys=["observation"], action_space=action_space)


def test_every_value_estimator_works_or_raises():
    from torchrl.objectives import ValueEstimators
    from torchrl.objectives.value import TDLambdaEstimator

    td = explained_episode(T=6)
    for value_type, lmbda in ((ValueEstimators.TD0, 0.0), (ValueEstimators.TD1, 1.0), (ValueEstimators.TDLambda, 0.3)):
        loss = EBNNLoss(actor(), delay_value=False, slope_coef=1.0)
        extra = {"lmbda": lmbda} if value_type is ValueEstimators.TDLambda else {}
        loss.make_value_estimator(value_type, gamma=0.9, **extra)  # DQNLoss's call (main: refused the enum)
        est = loss.value_estimator
        assert isinstance(est, TDLambdaSlopeEstimator) and est.lmbda.item() == pytest.approx(lmbda)
        want = TDLambdaSlopeEstimator(gamma=0.9, lmbda=lmbda, value_network=actor())(td.clone())
        given = given_loss(actor(), delay_value=False)(want)
        got = loss(td.clone())
        torch.testing.assert_close(got["loss_value"], given["loss_value"])
        torch.testing.assert_close(got["loss_slope"], given["loss_slope"])
    loss = EBNNLoss(actor())
    for value_type in (ValueEstimators.GAE, ValueEstimators.VTrace):
        with pytest.raises(NotImplementedError, match="TD0"):
            loss.make_value_estimator(value_type)
    with pytest.raises(ValueError, match="fixes λ"):
        loss.make_value_estimator(ValueEstimators.TD0, lmbda=0.5)
    torchrl_td = TDLambdaEstimator(gamma=0.9, lmbda=0.7, value_network=actor())
    with pytest.raises(TypeError, match="value and slope targets"):  # main: failed later, inside the loss
        loss.make_value_estimator(torchrl_td)


def test_categorical_and_one_hot_actions_give_the_same_loss():
    td = explained_episode(T=6)
    one_hot = EBNNLoss(actor("one_hot"), delay_value=False)(td.clone())
    categorical = td.clone()
    categorical["action"] = td["action"].argmax(-1)  # TorchRL's Categorical: indices [*B]
    for space in ("categorical", None):  # declared by the actor, or read from the shape
        loss = EBNNLoss(actor("categorical"), delay_value=False, action_space=space)
        assert loss.action_space == "categorical"
        out = loss(categorical.clone())  # main: "'action' must be one-hot like the action values"
        torch.testing.assert_close(out["loss_value"], one_hot["loss_value"])
        torch.testing.assert_close(out["loss_slope"], one_hot["loss_slope"])
    plain = EBNNLoss(torch.nn.Linear(4, 5), delay_value=False)  # no action space known: by shape
    assert plain.action_space is None
    plain(categorical.clone())
    with pytest.raises(ValueError, match="categorical actions must be integer indices"):
        EBNNLoss(actor("categorical"), delay_value=False)(td.clone())


def test_unknown_keys_raise_and_the_input_is_not_mutated():
    loss = EBNNLoss(actor(), delay_value=False)
    with pytest.raises(ValueError, match="not an accepted tensordict key"):
        loss.set_keys(no_such_key="x")
    td = explained_episode(T=6)
    before = td.clone()
    loss(td)
    assert set(td.keys(True, True)) == set(before.keys(True, True)) | {"td_error"}  # the priority, as DQNLoss
    assert (td.exclude("td_error") == before).all()


def test_gradients_reach_the_network_and_the_target_stays_frozen():
    loss = EBNNLoss(actor(), slope_coef=1.0, delay_value=True)
    target_before = loss.target_value_network_params.clone()
    out = loss(explained_episode(T=6))
    (out["loss_value"] + out["loss_slope"]).backward()
    for name, p in loss.value_network_params.items(True, True):
        assert p.grad is not None and p.grad.abs().sum() > 0, name
    assert not any(p.requires_grad for p in loss.target_value_network_params.values(True, True))
    torch.optim.SGD(loss.parameters(), lr=0.1).step()
    assert (loss.target_value_network_params == target_before).all()


def test_state_dict_round_trip():
    a, b = EBNNLoss(actor(seed=0), slope_coef=0.3), EBNNLoss(actor(seed=1), slope_coef=2.0)
    b.load_state_dict(a.state_dict())
    td = explained_episode(T=6)
    for key in ("loss_value", "loss_slope"):
        torch.testing.assert_close(a(td.clone())[key], b(td.clone())[key])
    assert b.slope_coef.item() == pytest.approx(0.3)


def test_reduction_modes():
    td = explained_episode(T=6)
    per_step = EBNNLoss(actor(), delay_value=False, reduction="none")(td.clone())
    assert per_step["loss_value"].shape == per_step["loss_slope"].shape == (6,)
    for reduction, reduce in (("mean", torch.mean), ("sum", torch.sum)):
        out = EBNNLoss(actor(), delay_value=False, reduction=reduction)(td.clone())
        torch.testing.assert_close(out["loss_value"], reduce(per_step["loss_value"]))
        torch.testing.assert_close(out["loss_slope"], reduce(per_step["loss_slope"]))


def test_weighting_none_needs_no_theory():
    td = explained_episode(T=6).exclude(keys.MODEL_JACOBIAN, keys.REWARD_GRADIENT, keys.SLOPE_WEIGHT)
    loss = EBNNLoss(actor(), weighting="none", delay_value=False)  # main: KeyError model_jacobian
    out = loss(td)
    assert keys.MODEL_JACOBIAN not in loss.in_keys and out["loss_slope"].item() == 0
    values_only = TDLambdaSlopeEstimator(gamma=0.8, lmbda=0.7, value_network=actor(), slopes=False)(td.clone())
    assert keys.SLOPE_TARGET not in values_only.keys(True)
    torch.testing.assert_close(out["value_error"], (actor()(td.clone())["action_value"].gather(
        -1, td["action"].argmax(-1, keepdim=True)) - values_only[keys.VALUE_TARGET]).square().mean())  # fmt: skip


def test_forward_mode_input_gradient_gives_the_same_loss_and_gradients():
    td = explained_episode(T=6)
    grads = {}
    for mode in ("backward", "forward"):
        loss = EBNNLoss(actor(), slope_coef=1.0, delay_value=False, input_gradient=mode)
        out = loss(td.clone())
        (out["loss_value"] + out["loss_slope"]).backward()
        grads[mode] = (out["loss_slope"].detach(), [p.grad for p in loss.value_network_params.values(True, True)])
    torch.testing.assert_close(grads["forward"][0], grads["backward"][0])
    for a, b in zip(grads["forward"][1], grads["backward"][1]):
        torch.testing.assert_close(a, b)


def test_tensordict_keys_as_torchrl_checks_them():
    # LossModuleTestBase.tensordict_keys_test: defaults, set_keys one by one and all at once,
    # and the names reach the value estimator
    loss = EBNNLoss(actor())
    defaults = dataclasses.asdict(EBNNLoss.default_keys())
    assert dataclasses.asdict(loss.tensor_keys) == defaults
    for key in defaults:
        one = copy.deepcopy(loss)
        one.set_keys(**{key: "test1"})
        assert getattr(one.tensor_keys, key) == "test1"
    loss.set_keys(reward="r", done="d", terminated="t", model_jacobian=("mine", "J"))
    est = loss.value_estimator.tensor_keys
    assert (est.reward, est.done, est.terminated, est.model_jacobian) == ("r", "d", "t", ("mine", "J"))


def test_reset_parameters_recursive():
    loss = EBNNLoss(actor(), delay_value=True)
    before = loss.value_network_params.clone()
    loss.reset_parameters_recursive()
    after = loss.value_network_params
    assert not torch.allclose(
        before["module", "0", "module", "0", "weight"], after["module", "0", "module", "0", "weight"]
    )


# --------------------------------------------------------------------------------- curvature


def curvature_batch(n=16, d=3, seed=0):
    """Targets of the known quadratic value ``V(s) = sᵀ A s`` for one action: values, slopes and Hessians."""
    gen = torch.Generator().manual_seed(seed)
    A = torch.randn(d, d, generator=gen)
    A = A + A.T
    s = torch.randn(n, d, generator=gen)
    return A, TensorDict({
        "observation": s, "action": torch.zeros(n, dtype=torch.long),
        keys.VALUE_TARGET: ((s @ A) * s).sum(-1, keepdim=True), keys.SLOPE_TARGET: 2 * s @ A,
        keys.CURVATURE_TARGET: (2 * A).expand(n, d, d), keys.SLOPE_WEIGHT: torch.ones(n, 1),
        keys.CURVATURE_WEIGHT: torch.rand(n, 1, generator=gen),
    }, batch_size=[n])  # fmt: skip


def mlp(d=3, seed=0):
    torch.manual_seed(seed)
    return torch.nn.Sequential(torch.nn.Linear(d, 32), torch.nn.Tanh(), torch.nn.Linear(32, 1))


@pytest.mark.parametrize("input_gradient", ["backward", "forward"])
def test_curvature_loss_is_the_weighted_hessian_vector_error(input_gradient):
    _, td = curvature_batch()
    net = mlp()
    loss = given_loss(net, curvature_coef=0.5, input_gradient=input_gradient)
    torch.manual_seed(7)
    out = loss(td.clone())
    torch.manual_seed(7)
    v = torch.randn_like(td["observation"])
    hv = torch.stack([torch.autograd.functional.hessian(lambda x: net(x)[0], x) @ u
                      for x, u in zip(td["observation"], v)])  # fmt: skip
    err = (hv - (td[keys.CURVATURE_TARGET] @ v[..., None]).squeeze(-1)).square().sum(-1)
    torch.testing.assert_close(out["loss_curvature"], 0.5 * (td[keys.CURVATURE_WEIGHT].squeeze(-1) * err).mean())
    torch.testing.assert_close(out["curvature_error"], err.mean())
    out["loss_curvature"].backward()  # differentiable in the network's parameters
    assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in net.parameters() if p.ndim == 2)
    assert {"loss_curvature", "curvature_error"} <= set(loss.out_keys)
    assert "loss_curvature" not in given_loss(mlp()).out_keys


def test_a_curvature_loss_teaches_the_hessian_values_and_slopes_leave_open():
    # Trained on values and slopes of V(s) = sᵀAs at a few states, a network's Hessian there is
    # far from 2A; with the curvature loss it is close (the same steps, seed and data).
    A, td = curvature_batch(n=6)
    td[keys.CURVATURE_WEIGHT] = torch.ones(6, 1)
    errors = {}
    for coef in (0.0, 1.0):
        net = mlp(seed=1)
        loss = given_loss(net, curvature_coef=coef) if coef else given_loss(net)
        opt = torch.optim.Adam(net.parameters(), lr=1e-2)
        torch.manual_seed(0)
        for _ in range(400):
            out = loss(td.clone())
            opt.zero_grad()
            sum(v for k, v in out.items() if k.startswith("loss_")).backward()
            opt.step()
        H = torch.stack([torch.autograd.functional.hessian(lambda x, f=net: f(x)[0], x) for x in td["observation"]])
        errors[coef] = (H - 2 * A).norm(dim=(-2, -1)).mean().item() / (2 * A).norm().item()
    assert errors[1.0] < 0.25 < errors[0.0], errors


def test_curvature_loss_with_the_default_estimator_and_bad_settings():
    with pytest.raises(ValueError, match="curvature_coef needs slopes"):
        EBNNLoss(mlp(), weighting="none", curvature_coef=1.0)
    with pytest.raises(ValueError, match="curvature_coef"):
        EBNNLoss(mlp(), curvature_coef=-1.0)
    loss = EBNNLoss(mlp(4), curvature_coef=1.0, action_space="categorical")
    assert loss.value_estimator.curvature  # the default estimator writes curvature targets
    episode = explained_episode()
    episode["action"] = torch.zeros(len(episode), dtype=torch.long)
    with pytest.raises(KeyError, match="model_hessian"):
        loss(episode)
    episode[keys.MODEL_HESSIAN] = torch.zeros(len(episode), 4, 4, 4)
    episode[keys.REWARD_HESSIAN] = torch.zeros(len(episode), 4, 4)
    episode[keys.CURVATURE_WEIGHT] = episode[keys.SLOPE_WEIGHT].square()
    assert torch.isfinite(loss(episode)["loss_curvature"])
