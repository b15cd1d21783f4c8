"""TDLambdaSlopeEstimator: the TorchRL wrapper around E4 and E5."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torchrl.modules import QValueActor

from ebnn_rl import functional as F
from ebnn_rl import keys
from ebnn_rl.estimators import TDLambdaSlopeEstimator


def q_net(seed=0):
    torch.manual_seed(seed)
    return torch.nn.Sequential(torch.nn.Linear(4, 16), torch.nn.Tanh(), torch.nn.Linear(16, 5))


def trajectories(B=3, T=6, seed=0):
    """Explained [B, T] trajectories; row 0 ends terminal, the others are cut (truncated)."""
    gen = torch.Generator().manual_seed(seed)
    done = torch.zeros(B, T, 1, dtype=torch.bool)
    done[:, -1] = True
    terminated = torch.zeros_like(done)
    terminated[0, -1] = True
    states = torch.randn(B, T + 1, 4, generator=gen)  # s_0 .. s_T of each row: a trajectory
    return TensorDict(
        {
            "observation": states[:, :-1],
            keys.MODEL_JACOBIAN: torch.randn(B, T, 4, 4, generator=gen) * 0.5,
            keys.REWARD_GRADIENT: torch.randn(B, T, 4, generator=gen),
            "next": {
                "observation": states[:, 1:],
                "reward": torch.randn(B, T, 1, generator=gen),
                "done": done,
                "terminated": terminated,
            },
        },
        batch_size=[B, T],
    )


def reference(td, net, gamma=0.8, lmbda=0.7):
    s = td["next", "observation"].clone().requires_grad_(True)
    value, _ = net(s).max(-1, keepdim=True)
    (g,) = torch.autograd.grad(value.sum(), s)
    nxt = td["next"]
    values = F.td_lambda_value_estimate(gamma, lmbda, value.detach(), nxt["reward"], nxt["done"], nxt["terminated"])
    slopes = F.td_lambda_slope_estimate(
        gamma, lmbda, g, td[keys.REWARD_GRADIENT], td[keys.MODEL_JACOBIAN], nxt["done"], nxt["terminated"]
    )
    return values, slopes


@pytest.mark.parametrize("wrap", ["plain", "qvalue_actor"])
def test_targets_match_the_math(wrap):
    net = q_net()
    if wrap == "qvalue_actor":
        value_network = QValueActor(net, in_keys=["observation"], action_space="one_hot")
    else:
        value_network = net
    est = TDLambdaSlopeEstimator(gamma=0.8, lmbda=0.7, value_network=value_network)
    td = est(trajectories())
    values, slopes = reference(trajectories(), net)
    torch.testing.assert_close(td[keys.VALUE_TARGET], values)
    torch.testing.assert_close(td[keys.SLOPE_TARGET], slopes)
    assert not td[keys.SLOPE_TARGET].requires_grad and not td[keys.VALUE_TARGET].requires_grad
    torch.testing.assert_close(est.value_estimate(trajectories()), values)


def test_terminal_rows_end_with_the_reward_slope():
    td = TDLambdaSlopeEstimator(gamma=0.8, lmbda=0.7, value_network=q_net())(trajectories())
    torch.testing.assert_close(td[keys.SLOPE_TARGET][0, -1], td[keys.REWARD_GRADIENT][0, -1])
    torch.testing.assert_close(td[keys.VALUE_TARGET][0, -1], td["next", "reward"][0, -1])


def test_end_of_a_slice_is_a_cut():
    # without a done flag at the end of the data, the last step still bootstraps from V and g
    td = trajectories()
    td["next", "done"][:] = False
    td["next", "terminated"][:] = False
    cut = trajectories()
    cut["next", "terminated"][:] = False
    est = TDLambdaSlopeEstimator(gamma=0.8, lmbda=0.7, value_network=q_net())
    torch.testing.assert_close(est(td)[keys.SLOPE_TARGET], est(cut)[keys.SLOPE_TARGET])


def test_uses_the_networks_own_gradients_when_it_writes_them():
    net = q_net()
    fixed = torch.arange(20.0).reshape(5, 4)  # a known, fake ∂Q/∂s per action

    class WithGrad(torch.nn.Module):
        def forward(self, obs):
            return net(obs), fixed.expand(*obs.shape[:-1], 5, 4)

    module = TensorDictModule(WithGrad(), in_keys=["observation"], out_keys=["action_value", "action_value_grad"])
    td = trajectories()
    est = TDLambdaSlopeEstimator(gamma=0.8, lmbda=0.0, value_network=module)
    out = est(td.clone())
    best = net(td["next", "observation"]).argmax(-1)
    g = fixed[best]
    nxt = td["next"]
    expected = F.td_lambda_slope_estimate(
        0.8, 0.0, g, td[keys.REWARD_GRADIENT], td[keys.MODEL_JACOBIAN], nxt["done"], nxt["terminated"]
    )
    torch.testing.assert_close(out[keys.SLOPE_TARGET], expected)


def test_target_params_are_used():
    actor = QValueActor(q_net(0), in_keys=["observation"], action_space="one_hot")
    other = QValueActor(q_net(1), in_keys=["observation"], action_space="one_hot")
    params = TensorDict.from_module(other)
    est = TDLambdaSlopeEstimator(gamma=0.8, lmbda=0.7, value_network=actor)
    with_target = est(trajectories(), target_params=params)[keys.SLOPE_TARGET]
    _, slopes = reference(trajectories(), q_net(1))
    torch.testing.assert_close(with_target, slopes)


def test_set_keys():
    default = TDLambdaSlopeEstimator(gamma=0.8, lmbda=0.7, value_network=q_net())(trajectories())
    td = trajectories()
    td.rename_key_(keys.MODEL_JACOBIAN, ("x", "J"))
    est = TDLambdaSlopeEstimator(gamma=0.8, lmbda=0.7, value_network=q_net())
    est.set_keys(model_jacobian=("x", "J"), slope_target=("x", "slope"))
    out = est(td)
    torch.testing.assert_close(out["x", "slope"], default[keys.SLOPE_TARGET])  # read from and written to the new keys
    assert keys.SLOPE_TARGET not in out.keys(True)


def test_bad_input():
    with pytest.raises(ValueError, match="gamma"):
        TDLambdaSlopeEstimator(gamma=1.2, lmbda=0.7, value_network=q_net())
    with pytest.raises(ValueError, match="lmbda"):
        TDLambdaSlopeEstimator(gamma=0.8, lmbda=-0.7, value_network=q_net())
    est = TDLambdaSlopeEstimator(gamma=0.8, lmbda=0.7, value_network=q_net())
    with pytest.raises(KeyError, match="model_jacobian"):
        est(trajectories().exclude(keys.MODEL_JACOBIAN))
    bad = trajectories()
    bad["next", "observation"][0, 2, 1] = float("inf")
    with pytest.raises(ValueError, match=r"observation'?\)? has NaN or inf"):  # a view: s_{t+1} is s_t's too
        est(bad)
    wrong = trajectories()
    wrong[keys.MODEL_JACOBIAN] = torch.zeros(3, 6, 4, 3)
    with pytest.raises(ValueError, match="model_jacobian must have shape"):
        est(wrong)


def test_cat_layout_equals_each_episode_alone():
    # a flat batch of episodes back to back (TorchRL's "cat" trajectories) gives each episode's targets
    td = trajectories(B=3, T=4)
    flat = td.reshape(-1)
    est = TDLambdaSlopeEstimator(gamma=0.8, lmbda=0.7, value_network=q_net())
    out = est(flat.clone())
    for b in range(3):
        alone = est(td[b].clone())
        torch.testing.assert_close(out[keys.SLOPE_TARGET][4 * b : 4 * b + 4], alone[keys.SLOPE_TARGET])
        torch.testing.assert_close(out[keys.VALUE_TARGET][4 * b : 4 * b + 4], alone[keys.VALUE_TARGET])


def test_an_empty_trajectory_gives_empty_targets():
    td = trajectories(B=2, T=6)[:, :0]
    TDLambdaSlopeEstimator(gamma=0.8, lmbda=0.7, value_network=q_net())(td)
    assert td[keys.VALUE_TARGET].shape == (2, 0, 1) and td[keys.SLOPE_TARGET].shape == (2, 0, 4)


def test_a_loaded_lambda_is_the_one_used():
    td = trajectories()
    td0 = TDLambdaSlopeEstimator(gamma=0.8, lmbda=0.0, value_network=q_net())
    td0.load_state_dict(TDLambdaSlopeEstimator(gamma=0.8, lmbda=0.7, value_network=q_net()).state_dict())
    want = TDLambdaSlopeEstimator(gamma=0.8, lmbda=0.7, value_network=q_net()).estimate(td.clone())
    for got, expected in zip(td0.estimate(td.clone()), want):
        torch.testing.assert_close(got, expected)


# --------------------------------------------------------------------------------- curvature


def curved(td, seed=1):
    gen = torch.Generator().manual_seed(seed)
    lead = tuple(td.shape)
    td[keys.MODEL_HESSIAN] = torch.randn(*lead, 4, 4, 4, generator=gen) * 0.3
    td[keys.REWARD_HESSIAN] = torch.randn(*lead, 4, 4, generator=gen)
    return td


def test_curvature_targets_match_the_math_with_autograd_hessians():
    net, td = q_net(), curved(trajectories())
    est = TDLambdaSlopeEstimator(gamma=0.8, lmbda=0.7, value_network=net, curvature=True)
    est(td)
    nxt = td["next"]
    s = nxt["observation"]
    best = net(s).argmax(-1)
    G = torch.stack([torch.autograd.functional.hessian(lambda x, b=b: net(x)[b], x)
                     for x, b in zip(s.reshape(-1, 4), best.reshape(-1))]).reshape(*s.shape, 4)  # fmt: skip
    x = s.clone().requires_grad_(True)
    (g,) = torch.autograd.grad(net(x).max(-1).values.sum(), x)
    _, curvature = F.td_lambda_curvature_estimate(0.8, 0.7, g, G, td[keys.REWARD_GRADIENT], td[keys.REWARD_HESSIAN],
                                                      td[keys.MODEL_JACOBIAN], td[keys.MODEL_HESSIAN], nxt["done"],
                                                      nxt["terminated"])  # fmt: skip
    torch.testing.assert_close(td[keys.CURVATURE_TARGET], curvature, atol=1e-5, rtol=1e-4)
    torch.testing.assert_close(td[keys.SLOPE_TARGET], reference(td, net)[1])
    assert keys.MODEL_HESSIAN in est.in_keys and keys.CURVATURE_TARGET in est.out_keys


def test_curvature_targets_from_a_local_quadratic_q_use_its_own_hessians():
    from ebnn_rl.instance_q import LocalQuadraticQ

    gen = torch.Generator().manual_seed(3)
    q = LocalQuadraticQ(4, 5, curvature=True)
    n = 80
    curvature = torch.randn(n, 4, 4, generator=gen)
    q.add(torch.randn(n, 4, generator=gen), torch.randint(0, 5, (n,), generator=gen), torch.randn(n, 1, generator=gen),
          torch.randn(n, 4, generator=gen), torch.ones(n, 1), curvature + curvature.mT, torch.ones(n, 1))  # fmt: skip
    td = curved(trajectories())
    TDLambdaSlopeEstimator(gamma=0.8, lmbda=0.7, value_network=q.as_value_network(), curvature=True)(td)
    value, grad, hessian = q.evaluate_with_curvature(td["next", "observation"])
    best = value.argmax(-1)

    def pick(t):  # the greedy action's entry of [B, T, A, ...]
        index = best.reshape(*best.shape, *[1] * (t.ndim - 2))
        return t.gather(2, index.expand(*best.shape, 1, *t.shape[3:])).squeeze(2)

    nxt = td["next"]
    _, expected = F.td_lambda_curvature_estimate(0.8, 0.7, pick(grad), pick(hessian), td[keys.REWARD_GRADIENT],
                                                 td[keys.REWARD_HESSIAN], td[keys.MODEL_JACOBIAN],
                                                 td[keys.MODEL_HESSIAN], nxt["done"], nxt["terminated"])  # fmt: skip
    torch.testing.assert_close(td[keys.CURVATURE_TARGET], expected)


def test_curvature_needs_slopes_and_the_explanations_hessians():
    with pytest.raises(ValueError, match="curvature=True needs slopes=True"):
        TDLambdaSlopeEstimator(gamma=0.8, lmbda=0.7, value_network=q_net(), slopes=False, curvature=True)
    est = TDLambdaSlopeEstimator(gamma=0.8, lmbda=0.7, value_network=q_net(), curvature=True)
    with pytest.raises(KeyError, match="model_hessian"):
        est(trajectories())
