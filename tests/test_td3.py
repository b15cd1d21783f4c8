"""EBNN-TD3: TorchRL's TD3 loss plus slope terms: analytic targets on a linear world,
gradients into the critics only, TD3 itself at zero coefficients, TorchRL's TD3 loop on the
continuous navigation task."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule, TensorDictSequential
from torch import nn
from torchrl.collectors import Collector
from torchrl.data import Bounded, LazyTensorStorage, TensorDictReplayBuffer
from torchrl.envs import Compose
from torchrl.modules import AdditiveGaussianModule, ValueOperator
from torchrl.objectives import SoftUpdate, TD3Loss, ValueEstimators

from ebnn_rl import keys
from ebnn_rl.state_action_model import StateActionModel
from ebnn_rl.td3 import EBNNTD3Loss, _critic_slopes
from ebnn_rl.transforms import AccuracyWeighting, StateActionExplainer, WholeEpisodes
from envs.torchrl_env import make_env

D, M = 3, 2


class Critic(nn.Module):
    def __init__(self, hidden=16, linear=False):
        super().__init__()
        self.net = (
            nn.Linear(D + M, 1) if linear else nn.Sequential(nn.Linear(D + M, hidden), nn.Tanh(), nn.Linear(hidden, 1))
        )

    def forward(self, observation, action):
        return self.net(torch.cat([observation, action], -1))


def networks(linear=False, seed=0):
    torch.manual_seed(seed)
    body = (
        nn.Linear(D, M, bias=False)
        if linear
        else nn.Sequential(nn.Linear(D, 16), nn.Tanh(), nn.Linear(16, M), nn.Tanh())
    )
    actor = TensorDictModule(body, ["observation"], ["action"])
    return actor, ValueOperator(Critic(linear=linear), in_keys=["observation", "action"])


def batch(model, n=16, seed=0, terminal_last=True):
    g = torch.Generator().manual_seed(seed)
    s, a = torch.rand(n, D, generator=g) - 0.5, torch.rand(n, M, generator=g) * 2 - 1
    nxt, rew = model(s, a)
    done = torch.zeros(n, 1, dtype=torch.bool)
    done[-1] = True
    td = TensorDict({"observation": s, "action": a, "next": {"observation": nxt.detach(), "reward": rew.detach(),
                     "done": done, "terminated": done & terminal_last}}, [n])  # fmt: skip
    StateActionExplainer(model, max_prediction_error=1.0)(td)
    return AccuracyWeighting("lob")(td)


def linear_world(seed):
    """``s' = A s + B a``, ``r = w·s + u·a``: the model and its ``(A, B, w, u)``."""
    torch.manual_seed(seed)
    A, B, w, u = torch.randn(D, D) * 0.3, torch.randn(D, M) * 0.3, torch.randn(D), torch.randn(M)

    def model(s, a):
        return s @ A.T + a @ B.T, (s @ w + a @ u).unsqueeze(-1)

    return model, (A, B, w, u)


def test_slope_targets_are_the_analytic_ones_for_a_linear_world():
    model, (A, B, w, u) = linear_world(seed=1)

    actor, critic = networks(linear=True)
    loss = EBNNTD3Loss(actor, critic, bounds=(-10.0, 10.0), num_qvalue_nets=1)
    loss.make_value_estimator(ValueEstimators.TD0, gamma=0.9)
    for target in (loss.target_actor_network_params, loss.target_qvalue_network_params):  # targets != online nets
        for p in target.values(True, True):
            p.data.add_(0.3)
    td = batch(model)
    K = loss.target_actor_network_params["module", "weight"]  # π'(s) = K s, within the bounds here
    weight = loss.target_qvalue_network_params["module", "net", "weight"][0, 0]  # the target critic's
    p, q = weight[:D], weight[D:]
    g = p + K.T @ q  # ∇V for V(s) = Q(s, K s)
    state, action = loss.slope_targets(td)
    live = torch.ones(16, 1)
    live[-1] = 0  # the terminal step's targets are the reward's slopes alone
    torch.testing.assert_close(state, w + live * 0.9 * (g @ A))
    torch.testing.assert_close(action, u + live * 0.9 * (g @ B))


def test_critic_slopes_match_autograd_for_each_twin():
    actor, critic = networks()
    loss = EBNNTD3Loss(actor, critic, bounds=(-1.0, 1.0))
    td = batch(StateActionModel(D, M, hidden=8))
    ds, da = _critic_slopes(loss, td)
    assert ds.shape == (2, 16, D) and da.shape == (2, 16, M)
    assert not torch.allclose(ds[0], ds[1])  # two critics, each its own slopes
    for i in range(2):
        with loss.qvalue_network_params[i].to_module(critic):
            q = lambda s, a: critic.module(s, a).sum()  # noqa: E731
            want_s, want_a = torch.func.grad(q, argnums=(0, 1))(td["observation"], td["action"])
        torch.testing.assert_close(ds[i], want_s)
        torch.testing.assert_close(da[i], want_a)


def test_gradients_reach_the_critics_only():
    actor, critic = networks()
    loss = EBNNTD3Loss(actor, critic, bounds=(-1.0, 1.0), slope_coef=2.0)
    loss.make_value_estimator(gamma=0.9)
    slope, info = loss.slope_loss(batch(StateActionModel(D, M, hidden=8)))
    assert slope > 0 and info["slope_weight"] > 0
    slope.backward()
    critic = dict(loss.qvalue_network_params.items(True, True))
    # every weight of both critics moves (the output bias none: no slope depends on it)
    assert all(
        p.grad is not None and (p.grad.abs().sum((1, 2)) > 0).all() for key, p in critic.items() if key[-1] == "weight"
    )
    assert all(p.grad is None for p in loss.actor_network_params.values(True, True))
    targets = [
        *loss.target_qvalue_network_params.values(True, True),
        *loss.target_actor_network_params.values(True, True),
    ]
    assert all(not p.requires_grad and p.grad is None for p in targets)


def assert_td3s_value_loss(loss, td):
    """``loss.value_loss`` is ``TD3Loss``'s with the same parameters and noise (its own term off);
    leaves ``loss`` with a TD(0) estimator, γ = 0.9."""
    td3 = TD3Loss(loss.actor_network, loss.qvalue_network, bounds=(-1.0, 1.0))
    td3.load_state_dict({k: v for k, v in loss.state_dict().items() if not k.startswith("model.")})
    for module in (loss, td3):
        module.make_value_estimator(gamma=0.9)
    torch.manual_seed(5)
    got = loss.value_loss(td.clone())[0]
    torch.manual_seed(5)
    torch.testing.assert_close(got, td3.value_loss(td.clone())[0])


def test_zero_coefficients_are_td3_and_the_ablation_ignores_action_slopes():
    model = StateActionModel(D, M, hidden=8)
    td = batch(model)
    actor, critic = networks()
    ebnn = EBNNTD3Loss(actor, critic, bounds=(-1.0, 1.0), slope_coef=0.0)
    assert_td3s_value_loss(ebnn, td)
    # action_slope_coef = 0: the action slopes' targets do not matter
    state_only = EBNNTD3Loss(actor, critic, bounds=(-1.0, 1.0), action_slope_coef=0.0)
    state_only.make_value_estimator(gamma=0.9)
    other = td.clone()
    other[keys.REWARD_ACTION_GRADIENT] = other[keys.REWARD_ACTION_GRADIENT] + 5.0
    torch.testing.assert_close(state_only.slope_loss(td)[0], state_only.slope_loss(other)[0])
    assert not torch.allclose(
        ebnn.slope_loss(td)[0] + 1, EBNNTD3Loss(actor, critic, bounds=(-1.0, 1.0)).slope_loss(other)[0] + 1
    )


def test_refuses_unexplained_data_and_other_estimators():
    actor, critic = networks()
    loss = EBNNTD3Loss(actor, critic, bounds=(-1.0, 1.0))
    td = batch(StateActionModel(D, M, hidden=8))
    with pytest.raises(KeyError, match="model_action_jacobian"):
        loss.value_loss(td.exclude(keys.MODEL_ACTION_JACOBIAN))
    loss.make_value_estimator(ValueEstimators.TDLambda, gamma=0.9, lmbda=0.5)
    with pytest.raises(ValueError, match="TD0Estimator"):
        loss.value_loss(td)
    with pytest.raises(ValueError, match="slope_coef"):
        EBNNTD3Loss(actor, critic, bounds=(-1.0, 1.0), slope_coef=-1.0)


@pytest.mark.parametrize("algorithm", ["td3", "ddpg"])
def test_torchrls_td3_and_ddpg_loops_on_the_continuous_navigation_task(algorithm):
    # TorchRL's sota TD3 recipe, shrunk: collector, replay buffer (explained and weighted whole
    # episodes on write), value_loss / actor_loss on random samples, SoftUpdate; TD3Loss swapped.
    # DDPG's recipe the same with DDPGLoss swapped, its forward's loss_value / loss_actor.
    from ebnn_rl.td3 import EBNNDDPGLoss

    env = make_env(0, continuous=True)
    d = env.observation_spec["observation"].shape[-1]
    torch.manual_seed(0)
    actor = TensorDictModule(nn.Sequential(nn.Linear(d, 32), nn.Tanh(), nn.Linear(32, 2), nn.Tanh()),
                             ["observation"], ["action"])  # fmt: skip

    class Q(nn.Module):
        def __init__(self):
            super().__init__()
            self.net = nn.Sequential(nn.Linear(d + 2, 32), nn.Tanh(), nn.Linear(32, 1))

        def forward(self, observation, action):
            return self.net(torch.cat([observation, action.to(observation)], -1))

    critic = ValueOperator(Q(), in_keys=["observation", "action"])
    spec = Bounded(-1.0, 1.0, (2,))
    policy = TensorDictSequential(actor, AdditiveGaussianModule(spec=spec, sigma_init=0.3, sigma_end=0.3))
    theory = StateActionModel(d, 2, hidden=16, angle_dims=(1, 3))
    explain = Compose(StateActionExplainer(theory, max_prediction_error=0.5), AccuracyWeighting("lob"))
    rb = TensorDictReplayBuffer(storage=LazyTensorStorage(2000), batch_size=32)
    rb.append_transform(WholeEpisodes(explain), invert=True)
    if algorithm == "td3":
        loss = EBNNTD3Loss(actor, critic, action_spec=spec, slope_coef=0.5)
    else:
        loss = EBNNDDPGLoss(actor, critic, slope_coef=0.5, delay_actor=True)
    loss.make_value_estimator(gamma=0.9)
    updater = SoftUpdate(loss, tau=0.05)
    critic_params = loss.qvalue_network_params if algorithm == "td3" else loss.value_network_params
    optim_critic = torch.optim.Adam(critic_params.values(True, True), lr=1e-3)
    optim_actor = torch.optim.Adam(loss.actor_network_params.values(True, True), lr=1e-3)
    collector = Collector(env, policy, frames_per_batch=50, total_frames=200)
    updates = 0
    for data in collector:
        rb.extend(data.reshape(-1))
        if len(rb) < 32:
            continue
        for _ in range(4):
            sample = rb.sample()
            if algorithm == "td3":
                q_loss, meta = loss.value_loss(sample)
            else:
                meta = loss(sample)
                q_loss = meta["loss_value"]
            optim_critic.zero_grad()
            q_loss.backward()
            optim_critic.step()
            actor_loss = loss.actor_loss(sample)[0] if algorithm == "td3" else loss(sample)["loss_actor"]
            optim_actor.zero_grad()
            actor_loss.backward()
            optim_actor.step()
            updater.step()
            updates += 1
            assert torch.isfinite(q_loss) and torch.isfinite(meta["slope_error"])
    collector.shutdown()
    assert updates > 0 and len(rb) > 0
    stored = rb[: len(rb)]
    assert stored[keys.MODEL_ACTION_JACOBIAN].shape == (len(rb), d, 2)
    assert (stored[keys.SLOPE_WEIGHT] <= 1).all()


# ----------------------------------------------------------------- MAGE, the baseline
def test_mage_action_gradient_is_the_analytic_one_for_a_linear_world():
    from ebnn_rl.td3 import MAGELoss

    model, (_, B, _, u) = linear_world(seed=2)

    actor, critic = networks(linear=True)
    loss = MAGELoss(actor, critic, model=model, bounds=(-10.0, 10.0), num_qvalue_nets=1)
    loss.make_value_estimator(gamma=0.9)
    td = batch(model)
    K = loss.target_actor_network_params["module", "weight"]
    wt = loss.target_qvalue_network_params["module", "net", "weight"][0, 0]
    q_a = loss.qvalue_network_params["module", "net", "weight"][0, 0, D:]
    live = torch.ones(16, 1)
    live[-1] = 0
    # ∇_a δ = u + γ (p' + K'ᵀ q') B − q: the model's reward and next state, the target's value, the critic
    want = (u + live * 0.9 * ((wt[:D] + K.T @ wt[D:]) @ B) - q_a).abs().sum(-1)
    torch.testing.assert_close(loss.action_gradient_norm(td)[0], want.detach())


def test_mage_trains_the_critics_only_and_is_td3_without_its_term():
    from ebnn_rl.td3 import MAGELoss

    model = StateActionModel(D, M, hidden=8)
    td = batch(model)
    actor, critic = networks()
    mage = MAGELoss(actor, critic, model=model, bounds=(-1.0, 1.0), gradient_coef=0.0, td_coef=1.0)
    assert_td3s_value_loss(mage, td)
    mage.gradient_coef, mage.td_coef = 1.0, 0.0
    loss, info = mage.value_loss(td.clone())
    assert info["action_gradient_norm"] > 0
    loss.backward()
    assert all(p.grad is not None for k, p in mage.qvalue_network_params.items(True, True) if k[-1] == "weight")
    assert all(p.grad is None for p in mage.actor_network_params.values(True, True))
    assert all(not p.requires_grad for p in model.parameters())
    with pytest.raises(TypeError, match="model"):
        MAGELoss(actor, critic, model=None, bounds=(-1.0, 1.0))


# ----------------------------------------------------------------- EBNN-DDPG: one critic, the same term
def test_ddpg_slope_targets_are_the_analytic_ones_for_a_linear_world():
    from ebnn_rl.td3 import EBNNDDPGLoss

    model, (A, B, w, u) = linear_world(seed=3)
    actor, critic = networks(linear=True)
    loss = EBNNDDPGLoss(actor, critic, delay_actor=True)
    loss.make_value_estimator(ValueEstimators.TD0, gamma=0.9)
    for target in (loss.target_actor_network_params, loss.target_value_network_params):  # targets != online nets
        for p in target.values(True, True):
            p.data.add_(0.3)
    K = loss.target_actor_network_params["module", "weight"]
    weight = loss.target_value_network_params["module", "net", "weight"][0]
    g = weight[:D] + K.T @ weight[D:]  # ∇V for V(s) = Q'(s, K' s): DDPG's bootstrap, no clamp, no noise
    state, action = loss.slope_targets(batch(model))
    live = torch.ones(16, 1)
    live[-1] = 0
    torch.testing.assert_close(state, w + live * 0.9 * (g @ A))
    torch.testing.assert_close(action, u + live * 0.9 * (g @ B))


def test_ddpg_critic_slopes_match_autograd_and_gradients_reach_the_critic_only():
    from ebnn_rl.td3 import EBNNDDPGLoss

    actor, critic = networks()
    loss = EBNNDDPGLoss(actor, critic, slope_coef=2.0, delay_actor=True)
    loss.make_value_estimator(gamma=0.9)
    td = batch(StateActionModel(D, M, hidden=8))
    ds, da = loss._critic_slopes(td)
    assert ds.shape == (1, 16, D) and da.shape == (1, 16, M)
    with loss.value_network_params.to_module(critic):
        want_s, want_a = torch.func.grad(lambda s, a: critic.module(s, a).sum(), argnums=(0, 1))(
            td["observation"], td["action"]
        )
    torch.testing.assert_close(ds[0], want_s)
    torch.testing.assert_close(da[0], want_a)
    out = loss(td)  # DDPG's forward: loss_value carries the slope term
    assert out["slope_error"] > 0 and out["slope_weight"] > 0
    out["loss_value"].backward()
    assert all(p.grad is not None and p.grad.abs().sum() > 0
               for key, p in loss.value_network_params.items(True, True) if key[-1] == "weight")  # fmt: skip
    assert all(p.grad is None for p in loss.actor_network_params.values(True, True))
    targets = [
        *loss.target_value_network_params.values(True, True),
        *loss.target_actor_network_params.values(True, True),
    ]
    assert all(not p.requires_grad and p.grad is None for p in targets)


def test_ddpg_at_zero_coefficient_is_ddpg_and_unexplained_data_is_refused():
    from torchrl.objectives import DDPGLoss

    from ebnn_rl.td3 import EBNNDDPGLoss

    actor, critic = networks()
    td = batch(StateActionModel(D, M, hidden=8))
    ebnn, ddpg = EBNNDDPGLoss(actor, critic, slope_coef=0.0), DDPGLoss(actor, critic)
    ddpg.load_state_dict(ebnn.state_dict())
    for module in (ebnn, ddpg):
        module.make_value_estimator(gamma=0.9)
    torch.testing.assert_close(ebnn(td.clone())["loss_value"], ddpg(td.clone())["loss_value"])
    torch.testing.assert_close(ebnn(td.clone())["loss_actor"], ddpg(td.clone())["loss_actor"])
    assert EBNNDDPGLoss(actor, critic).slope_loss(td)[0] > 0  # the term is there when on
    with pytest.raises(KeyError, match="EBNNDDPGLoss needs explained"):
        ebnn.loss_value(td.exclude(keys.SLOPE_WEIGHT))
    ebnn.make_value_estimator(ValueEstimators.TDLambda, gamma=0.9, lmbda=0.5)
    with pytest.raises(ValueError, match="TD0Estimator"):
        ebnn.loss_value(td)
    with pytest.raises(ValueError, match="action_slope_coef"):
        EBNNDDPGLoss(actor, critic, action_slope_coef=float("inf"))
