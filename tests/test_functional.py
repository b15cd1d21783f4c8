"""The math (E2-E5): golden values, autograd equivalence, batching, properties, bad input."""

from __future__ import annotations

import math

import pytest
import torch
from _jacobians import assert_explains_like_jacrev, assert_second_derivatives_like_autograd
from torchrl.objectives.value.functional import td_lambda_return_estimate

from ebnn_rl import functional as F
from ebnn_rl.models import ActionModels

torch.set_default_dtype(torch.float32)

# ---------------------------------------------------------------------------- golden values
# A three-step episode, d = 2, with a linear model s' = J s + b (J constant) and r̂ = w·s,
# so ρ_t = w; γ = λ = 0.5. The numbers below were worked out by hand from E4 and E5.
GAMMA = LMBDA = 0.5
J = torch.tensor([[1.0, 0.5], [0.0, 2.0]])
RHO = torch.tensor([0.5, 0.0])
G = torch.tensor([[1.0, 0.0], [0.0, 1.0], [1.0, 1.0]])  # g_{t+1} at s_1, s_2, s_3
V = torch.tensor([[0.2], [0.4], [0.6]])  # V(s_{t+1})
R = torch.tensor([[0.0], [0.0], [1.0]])
DONE = torch.tensor([[False], [False], [True]])


def golden_inputs():
    return G, RHO.expand(3, 2), J.expand(3, 2, 2), DONE


@pytest.mark.parametrize(
    "terminal, slopes, values",
    [
        (True, [[0.90625, 0.484375], [0.625, 0.5625], [0.5, 0.0]], [0.1375, 0.35, 1.0]),
        (False, [[0.9375, 0.84375], [0.75, 1.25], [1.0, 1.25]], [0.15625, 0.425, 1.3]),
    ],
)
def test_golden_three_step_episode(terminal, slopes, values):
    g, rho, jac, done = golden_inputs()
    terminated = done if terminal else torch.zeros_like(done)
    slope = F.td_lambda_slope_estimate(GAMMA, LMBDA, g, rho, jac, done, terminated)
    torch.testing.assert_close(slope, torch.tensor(slopes))
    value = F.td_lambda_value_estimate(GAMMA, LMBDA, V, R, done, terminated)
    torch.testing.assert_close(value, torch.tensor(values).unsqueeze(-1))


def test_terminal_step_is_the_reward_slope():
    g, rho, jac, done = golden_inputs()
    slope = F.td_lambda_slope_estimate(0.8, 0.7, g, rho * 3, jac, done, done)
    torch.testing.assert_close(slope[-1], RHO * 3)


# ---------------------------------------------------------------- equivalence with autograd


def random_theory(d=3, seed=0, angle_dims=()) -> ActionModels:
    """A random nonlinear (tanh) model with non-trivial normalisers, in float64; entries in
    ``angle_dims`` are bearings (encoded as cos, sin; the next one wrapped to (−π, π])."""
    torch.manual_seed(seed)
    models = ActionModels(d, 3, hidden=8, angle_dims=angle_dims).double()
    with torch.no_grad():
        models.in_mean.normal_(0, 0.3)
        models.out_std.uniform_(0.2, 0.5)
        models.out_mean.normal_(0, 0.1)
        for b in models.biases:
            b.normal_(0, 0.3)
    return models


def q_network(d=3, seed=1) -> torch.nn.Module:
    torch.manual_seed(seed)
    return torch.nn.Sequential(torch.nn.Linear(d, 16), torch.nn.Tanh(), torch.nn.Linear(16, 3)).double()


def model_trajectory(models, s0, actions):
    """The trajectory the model generates from ``s0``, and its explanation (E1)."""
    states, rewards = [s0], []
    for a in actions:
        nxt, rew = models(states[-1], torch.tensor(a))
        states.append(nxt)
        rewards.append(rew)
    obs = torch.stack(states[:-1])
    _, _, jac, rho = models.explain(obs, torch.tensor(actions))
    return torch.stack(states), jac, rho


def composite_target(models, q, s0, actions, best, gamma, lmbda, terminal):
    """Q̂_0 as a differentiable function of ``s0``: Eq. 1 unrolled through the model, with the
    greedy actions ``best[t]`` (at s_{t+1}) held fixed, as the estimator holds them."""
    states, rewards = [s0], []
    for a in actions:
        nxt, rew = models(states[-1], torch.tensor(a))
        states.append(nxt)
        rewards.append(rew.squeeze(-1))
    T = len(actions)
    q_next = [q(states[t + 1])[best[t]] for t in range(T)]
    target = rewards[-1] if terminal else rewards[-1] + gamma * q_next[-1]
    for t in reversed(range(T - 1)):
        target = rewards[t] + gamma * ((1 - lmbda) * q_next[t] + lmbda * target)
    return target


def next_value_grads(q, states):
    s = states[1:].detach().requires_grad_(True)
    value, best = q(s).max(-1)
    (grad,) = torch.autograd.grad(value.sum(), s)
    return value.detach(), best, grad


@pytest.mark.parametrize("angle_dims", [(), (1,)])
@pytest.mark.parametrize("terminal", [True, False])
def test_lambda_one_equals_autograd_through_the_unrolled_model(terminal, angle_dims):
    # The test of record (DESIGN E5): with λ = 1 and a terminal end, ∇̂_0 is the derivative of
    # Σ_t γ^t r̂_t through M_{a_{T-1}} ∘ … ∘ M_{a_0}; with a bearing among the state entries too
    # (the task's case: its encoding and wrap enter the Jacobians).
    models, gamma, actions = random_theory(angle_dims=angle_dims), 0.8, [0, 2, 1, 1, 0, 2]
    s0 = torch.tensor([0.3, -0.2, 0.5], dtype=torch.float64)
    _, jac, rho = model_trajectory(models, s0, actions)
    T = len(actions)
    done = torch.zeros(T, 1, dtype=torch.bool)
    done[-1] = True
    g = torch.randn(T, 3, dtype=torch.float64)  # irrelevant with λ = 1 except at a cut
    terminated = done if terminal else torch.zeros_like(done)
    slope = F.td_lambda_slope_estimate(gamma, 1.0, g, rho, jac, done, terminated)

    def discounted_return(s):
        total, state = 0.0, s
        for t, a in enumerate(actions):
            state, rew = models(state, torch.tensor(a))
            total = total + gamma**t * rew.squeeze(-1)
        return total

    expected = torch.func.grad(discounted_return)(s0)
    if terminal:
        torch.testing.assert_close(slope[0], expected)
    else:  # cut: the derivative also carries γ^T g_T through the chain

        def with_bootstrap(s):
            state, total = s, 0.0
            for t, a in enumerate(actions):
                state, rew = models(state, torch.tensor(a))
                total = total + gamma**t * rew.squeeze(-1)
            return total + gamma**T * (g[-1] * state).sum()

        torch.testing.assert_close(slope[0], torch.func.grad(with_bootstrap)(s0))


@pytest.mark.parametrize("angle_dims", [(), (0, 2)])
@pytest.mark.parametrize("lmbda", [0.0, 0.3, 0.7, 1.0])
@pytest.mark.parametrize("terminal", [True, False])
def test_general_lambda_equals_autograd_through_the_recursive_target(lmbda, terminal, angle_dims):
    models, q, gamma, actions = random_theory(seed=2, angle_dims=angle_dims), q_network(), 0.8, [1, 0, 2, 2, 1]
    s0 = torch.tensor([-0.4, 0.1, 0.7], dtype=torch.float64)
    states, jac, rho = model_trajectory(models, s0, actions)
    _, best, g = next_value_grads(q, states)
    T = len(actions)
    done = torch.zeros(T, 1, dtype=torch.bool)
    done[-1] = True
    terminated = done if terminal else torch.zeros_like(done)
    slope = F.td_lambda_slope_estimate(gamma, lmbda, g, rho, jac, done, terminated)
    for t in range(T):  # every step's target is the derivative of its own composite
        expected = torch.func.grad(
            lambda s, t=t: composite_target(models, q, s, actions[t:], best[t:], gamma, lmbda, terminal)
        )(states[t].detach())
        torch.testing.assert_close(slope[t], expected)


def test_lambda_zero_is_the_one_step_target():
    g, rho, jac, done = golden_inputs()
    slope = F.td_lambda_slope_estimate(0.8, 0.0, g, rho, jac, done, done)
    live = (~done).float()
    expected = rho + 0.8 * live * torch.einsum("ti,tij->tj", g, jac)
    torch.testing.assert_close(slope, expected)
    # a Python 0 takes the closed form; a tensor 0 the recursion: the same targets
    recursion = F.td_lambda_slope_estimate(0.8, torch.tensor(0.0), g, rho, jac, done, done)
    torch.testing.assert_close(recursion, slope)
    values = F.td_lambda_value_estimate(0.8, 0.0, V, R, done, done)
    torch.testing.assert_close(values, R + 0.8 * live * V)
    torch.testing.assert_close(F.td_lambda_value_estimate(0.8, torch.tensor(0.0), V, R, done, done), values)


# ------------------------------------------------------------------------------- batching


def random_episode(T, d=3, terminal=True, seed=0):
    gen = torch.Generator().manual_seed(seed)
    done = torch.zeros(T, 1, dtype=torch.bool)
    done[-1] = True
    return {
        "g": torch.randn(T, d, generator=gen),
        "rho": torch.randn(T, d, generator=gen),
        "jac": torch.randn(T, d, d, generator=gen) * 0.5,
        "done": done,
        "terminated": done if terminal else torch.zeros_like(done),
        "accuracy": torch.rand(T, 1, generator=gen),
    }


def slope(ep, **kw):
    return F.td_lambda_slope_estimate(0.8, 0.7, ep["g"], ep["rho"], ep["jac"], ep["done"], ep["terminated"], **kw)


def test_episodes_back_to_back_equal_each_alone():
    episodes = [random_episode(3, seed=0), random_episode(5, terminal=False, seed=1), random_episode(2, seed=2)]
    cat = {k: torch.cat([ep[k] for ep in episodes]) for k in episodes[0]}
    torch.testing.assert_close(slope(cat), torch.cat([slope(ep) for ep in episodes]))
    acc = F.n_step_accuracy(cat["accuracy"], cat["done"])
    torch.testing.assert_close(acc, torch.cat([F.n_step_accuracy(ep["accuracy"], ep["done"]) for ep in episodes]))


def test_batched_and_time_dim():
    episodes = [random_episode(4, seed=s, terminal=s % 2 == 0) for s in range(3)]
    batch = {k: torch.stack([ep[k] for ep in episodes]) for k in episodes[0]}  # [B=3, T=4, ...]
    expected = torch.stack([slope(ep) for ep in episodes])
    torch.testing.assert_close(slope(batch), expected)
    # time first: [T, B, ...] with time_dim=0
    time_first = {k: v.transpose(0, 1) for k, v in batch.items()}
    torch.testing.assert_close(slope(time_first, time_dim=0).transpose(0, 1), expected)


def _slope_step_by_step(gamma, lmbda, g, rho, jac, done, terminated):
    """E5 by a loop over every step of time-first ``[T, *B, ...]`` data (the reference)."""
    out, carry = torch.empty_like(rho), g[-1]
    for t in reversed(range(len(rho))):
        bootstrap = g[t] * (~terminated[t]).float()
        carry = torch.where(done[t], bootstrap, carry)
        carry = out[t] = rho[t] + torch.einsum(
            "...i,...ij->...j", gamma * ((1 - lmbda) * bootstrap + lmbda * carry), jac[t]
        )
    return out


@pytest.mark.parametrize("shape", [(300,), (6, 40), (16, 8), (12,)])
def test_episode_by_episode_layout_equals_the_step_by_step_recursion(shape):
    """Replay's data: many episodes of mixed lengths back to back in one ``[T]`` sequence, or
    ``[B, T]`` rows that end mid-episode; the recursions loop over the longest episode only and
    give exactly what a loop over every step gives (TorchRL's own loop for the values). Short
    data (``[slices, T]`` batches) loops over its own rows, with the same result."""
    T = shape[-1]
    expected_layout = F._Rows if T <= F._SHORT_DATA else F._EpisodeLayout
    assert isinstance(F._layout(torch.zeros(T, 1, dtype=torch.bool)), expected_layout)
    gen = torch.Generator().manual_seed(0)
    d = 4
    done = torch.rand(*shape, 1, generator=gen) < 0.1
    terminated = done & (torch.rand(*shape, 1, generator=gen) < 0.5)
    g, rho = torch.randn(*shape, d, generator=gen), torch.randn(*shape, d, generator=gen)
    jac = torch.randn(*shape, d, d, generator=gen) * 0.5
    V, R = torch.randn(*shape, 1, generator=gen), torch.randn(*shape, 1, generator=gen)
    time_first = [x.movedim(len(shape) - 1, 0) for x in (g, rho, jac, done, terminated)]
    expected = _slope_step_by_step(0.8, 0.7, *time_first).movedim(0, len(shape) - 1)
    assert torch.equal(F.td_lambda_slope_estimate(0.8, 0.7, g, rho, jac, done, terminated), expected)
    value = td_lambda_return_estimate(0.8, 0.7, V, R, done, terminated)
    assert torch.equal(F.td_lambda_value_estimate(0.8, 0.7, V, R, done, terminated), value)


# ------------------------------------------------------------------------------ E2 and E3


def test_one_step_accuracy():
    pred, obs = torch.tensor([[1.0, 0.0], [1.0, 3.1]]), torch.tensor([[1.0, 0.0], [1.3, -3.1]])
    rew_pred, rew = torch.tensor([[0.0], [0.5]]), torch.tensor([[0.0], [0.0]])
    acc = F.one_step_accuracy((pred, rew_pred), (obs, rew), 2.0, angle_dims=(1,))
    # second row: state error ‖(−0.3, wrap(6.2))‖ = ‖(−0.3, 6.2 − 2π)‖, reward error 0.5
    err = math.hypot(0.3, 2 * math.pi - 6.2) + 0.5
    torch.testing.assert_close(acc, torch.tensor([[1.0], [1 - err / 2]]))
    # a poor reward alone lowers the accuracy of a perfect state prediction
    acc = F.one_step_accuracy((obs, torch.tensor([[1.0], [0.0]])), (obs, rew), 2.0, reward_scale=0.5)
    torch.testing.assert_close(acc, torch.tensor([[0.0], [1.0]]))
    # clamped at 0, and scaled per state entry
    far = F.one_step_accuracy((obs + 10, rew), (obs, rew), 1.0)
    assert (far == 0).all()
    scaled = F.one_step_accuracy(
        (obs + torch.tensor([0.0, 1.0]), rew), (obs, rew), 4.0, state_scale=torch.tensor([1.0, 2.0])
    )
    torch.testing.assert_close(scaled, torch.full((2, 1), 1 - 0.5 / 4))


def test_n_step_accuracy_properties():
    ep = random_episode(6)
    C = F.n_step_accuracy(ep["accuracy"], ep["done"])
    assert (C >= 0).all() and (C <= 1).all()
    assert (C[:-1] <= C[1:] + 1e-7).all()  # non-increasing toward the start
    torch.testing.assert_close(C[0, 0], ep["accuracy"].prod())
    torch.testing.assert_close(C[-1], ep["accuracy"][-1])
    perfect = F.n_step_accuracy(torch.ones(6, 1), ep["done"])
    assert (perfect == 1).all()
    zero_mid = ep["accuracy"].clone()
    zero_mid[3] = 0
    C = F.n_step_accuracy(zero_mid, ep["done"])
    assert (C[:4] == 0).all() and (C[4:] > 0).all()


# ------------------------------------------------------------------------------ bad input


def test_bad_input_errors():
    g, rho, jac, done = golden_inputs()
    with pytest.raises(ValueError, match="gamma"):
        F.td_lambda_slope_estimate(1.5, 0.5, g, rho, jac, done, done)
    with pytest.raises(ValueError, match="lmbda"):
        F.td_lambda_slope_estimate(0.5, -0.1, g, rho, jac, done, done)
    for gamma in (float("nan"), torch.tensor(1.5), torch.tensor([0.5, float("inf")])):  # floats and tensors alike
        with pytest.raises(ValueError, match="gamma"):
            F.td_lambda_slope_estimate(gamma, 0.5, g, rho, jac, done, done)
    with pytest.raises(ValueError, match="model_jacobian"):
        F.td_lambda_slope_estimate(0.5, 0.5, g, rho, jac[..., :1], done, done)
    with pytest.raises(ValueError, match="reward_grad"):
        F.td_lambda_slope_estimate(0.5, 0.5, g, rho[:2], jac, done, done)
    with pytest.raises(ValueError, match="done"):
        F.td_lambda_slope_estimate(0.5, 0.5, g, rho, jac, done[:2], done)
    bad = g.clone()
    bad[1, 0] = float("nan")
    with pytest.raises(ValueError, match="next_state_value_grad has NaN"):
        F.td_lambda_slope_estimate(0.5, 0.5, bad, rho, jac, done, done)
    with pytest.raises(ValueError, match="lmbda"):
        F.td_lambda_value_estimate(0.5, 2.0, V, R, DONE, DONE)
    with pytest.raises(ValueError, match="reward"):
        F.td_lambda_value_estimate(0.5, 0.5, V, R[:2], DONE, DONE)
    with pytest.raises(ValueError, match="max_error"):
        F.one_step_accuracy((g, V), (g, V), 0.0)
    with pytest.raises(ValueError, match="accuracy must lie"):
        F.n_step_accuracy(torch.full((3, 1), 1.5), DONE)
    with pytest.raises(ValueError, match="same shape"):
        F.n_step_accuracy(torch.ones(3, 1), DONE[:2])
    with pytest.raises(ValueError, match="observation has NaN"):
        F.prediction_error(g, torch.full_like(g, float("inf")), V, V)


# ----------------------------------------------------- successor cuts, generic model Jacobians


def test_successor_cuts_golden():
    # steps 0-1 chain; step 1 -> 2 is a seam (a different next state); 2 ends (done); 3 -> 4 is a
    # new trajectory id with the same state (a seam by id alone); the data's last step is never a cut
    obs = torch.tensor([[0.0], [1.0], [5.0], [3.0], [4.0]])
    nxt = torch.tensor([[1.0], [2.0], [3.0], [4.0], [9.0]])
    done = torch.tensor([[False], [False], [True], [False], [False]])
    ids = torch.tensor([0, 0, 1, 1, 2])
    want = [[False], [True], [False], [True], [False]]
    assert F.successor_cuts(obs, nxt, done, ids).tolist() == want
    assert F.successor_cuts(obs, nxt, done).tolist() == [[False], [True], [False], [False], [False]]
    batched = F.successor_cuts(obs.expand(3, 5, 1), nxt.expand(3, 5, 1), done.expand(3, 5, 1), ids.expand(3, 5))
    assert batched.tolist() == [want] * 3
    first = F.successor_cuts(obs.T.unsqueeze(-1), nxt.T.unsqueeze(-1), done.T.unsqueeze(-1), time_dim=-2)
    assert first.shape == (1, 5, 1)
    with pytest.raises(ValueError, match="done must have shape"):
        F.successor_cuts(obs, nxt, done[:-1])


def test_a_random_sample_gets_each_transitions_one_step_targets():
    # TD(λ) over a shuffled batch, cut wherever the next row is not the successor, equals TD(0)
    gen = torch.Generator().manual_seed(0)
    n, d = 12, 3
    obs, nxt = torch.randn(n, d, generator=gen), torch.randn(n, d, generator=gen)
    g, rho, jac = (
        torch.randn(n, d, generator=gen),
        torch.randn(n, d, generator=gen),
        torch.randn(n, d, d, generator=gen),
    )
    value, reward = torch.randn(n, 1, generator=gen), torch.randn(n, 1, generator=gen)
    done = term = torch.zeros(n, 1, dtype=torch.bool)
    cut = done | F.successor_cuts(obs, nxt, done)
    assert cut[:-1].all()
    v = F.td_lambda_value_estimate(0.8, 0.7, value, reward, cut, term)
    s = F.td_lambda_slope_estimate(0.8, 0.7, g, rho, jac, cut, term)
    torch.testing.assert_close(v, reward + 0.8 * value)
    torch.testing.assert_close(s, rho + 0.8 * (g.unsqueeze(-2) @ jac).squeeze(-2))


def test_model_explanation_matches_torch_func_per_sample():
    torch.manual_seed(0)
    net = torch.nn.Sequential(torch.nn.Linear(4 + 3, 16), torch.nn.Tanh(), torch.nn.Linear(16, 5))

    def model(s, a):  # any (observation, action) -> (next observation, reward)
        out = net(torch.cat([s, torch.eye(3)[a]], -1))
        return s + out[..., :4], out[..., 4:]

    obs, act = torch.randn(2, 6, 4), torch.randint(3, (2, 6))
    pred, rew, jac, rho = F.model_explanation(model, obs, act)
    assert pred.shape == (2, 6, 4) and rew.shape == (2, 6, 1) and jac.shape == (2, 6, 4, 4) and rho.shape == (2, 6, 4)
    flat_obs, flat_act = obs.reshape(-1, 4), act.reshape(-1)
    one = lambda s, a: torch.cat(model(s[None], a[None]), -1)[0]  # noqa: E731
    full = torch.func.vmap(torch.func.jacrev(one))(flat_obs, flat_act)  # [N, d + 1, d], reverse mode
    torch.testing.assert_close(jac.reshape(-1, 4, 4), full[:, :4])
    torch.testing.assert_close(rho.reshape(-1, 4), full[:, 4])
    want_pred, want_rew = model(obs, act)
    torch.testing.assert_close(pred, want_pred)
    torch.testing.assert_close(rew, want_rew)
    # a linear model's Jacobian is its matrix
    A, w = torch.randn(4, 4), torch.randn(4)
    _, _, jac, rho = F.model_explanation(lambda s, a: (s @ A.T, (s @ w)[..., None]), obs, act)
    torch.testing.assert_close(jac, A.expand(2, 6, 4, 4))
    torch.testing.assert_close(rho, w.expand(2, 6, 4))
    with pytest.raises(ValueError, match="must return next observations"):
        F.model_explanation(lambda s, a: (s[..., :2], s[..., :1]), obs, act)


def test_input_gradient_equals_reverse_mode_and_trains_alike():
    torch.manual_seed(0)
    net = torch.nn.Sequential(torch.nn.Linear(4, 8), torch.nn.Tanh(), torch.nn.Linear(8, 1))
    obs = torch.randn(5, 4)
    q, slope = F.input_gradient(net, obs)
    s = obs.clone().requires_grad_(True)
    (want,) = torch.autograd.grad(net(s).sum(), s, create_graph=True)
    torch.testing.assert_close(q, net(obs))
    torch.testing.assert_close(slope, want)
    params = [net[0].weight, net[0].bias, net[2].weight]  # the slope does not depend on the last bias
    forward = torch.autograd.grad(slope.square().sum(), params)
    backward = torch.autograd.grad(want.square().sum(), params)
    for a, b in zip(forward, backward):
        torch.testing.assert_close(a, b)


# ------------------------------------------------- real-valued actions: E5 with ∂/∂a
# A two-step episode, d = m = 1: s' = 2s + a, r = s + 3a (Jˢ = 2, Jᵃ = 1, ρˢ = 1, ρᵃ = 3),
# g_1 = 1, g_2 = 2, γ = λ = 0.5; worked by hand from the docstring's equations.
@pytest.mark.parametrize(
    "terminal, state_slopes, action_slopes", [(True, [2.0, 1.0], [3.5, 3.0]), (False, [3.0, 3.0], [4.0, 4.0])]
)
def test_action_slopes_golden_two_step_episode(terminal, state_slopes, action_slopes):
    g, ones = torch.tensor([[1.0], [2.0]]), torch.ones(2, 1)
    done = torch.tensor([[False], [True]])
    terminated = done if terminal else torch.zeros_like(done)
    state, action = F.td_lambda_action_slope_estimate(
        0.5, 0.5, g, ones, 3 * ones, 2 * ones.unsqueeze(-1), ones.unsqueeze(-1), done, terminated
    )
    torch.testing.assert_close(state, torch.tensor(state_slopes).unsqueeze(-1))
    torch.testing.assert_close(action, torch.tensor(action_slopes).unsqueeze(-1))


def test_a_linear_system_gives_the_analytic_slopes():
    # s' = A s + B a, r = w·s + u·a, Q(s, a) = p·s + q·a, π(s) = K s: V(s) = (p + Kᵀq)·s, so
    # g = p + Kᵀq and the one-step targets are w + γ g A and u + γ g B, at every state.
    torch.manual_seed(0)
    d, m, gamma = 3, 2, 0.9
    A, Bm, w, u = torch.randn(d, d), torch.randn(d, m), torch.randn(d), torch.randn(m)
    p, q, K = torch.randn(d), torch.randn(m), torch.randn(m, d)

    def model(s, a):
        return s @ A.T + a @ Bm.T, (s @ w + a @ u).unsqueeze(-1)

    s, a = torch.randn(5, d), torch.randn(5, m)
    nxt, _, jac_s, rho_s, jac_a, rho_a = F.state_action_explanation(model, s, a)
    _, g = F.input_gradient(lambda x: (x @ p + (x @ K.T) @ q).unsqueeze(-1), nxt)
    torch.testing.assert_close(g, (p + K.T @ q).expand(5, d))
    done = torch.ones(5, 1, dtype=torch.bool)  # five one-step episodes, each cut
    state, action = F.td_lambda_action_slope_estimate(
        gamma, 0.0, g, rho_s, rho_a, jac_s, jac_a, done, torch.zeros_like(done)
    )
    torch.testing.assert_close(state, (w + gamma * (p + K.T @ q) @ A).expand(5, d))
    torch.testing.assert_close(action, (u + gamma * (p + K.T @ q) @ Bm).expand(5, m))


def _continuous_world(seed=0, d=3, m=2):
    """A random nonlinear simulator M(s, a), critic Q(s, a) and actor π(s), in float64."""
    torch.manual_seed(seed)
    net = torch.nn.Sequential(torch.nn.Linear(d + m, 8), torch.nn.Tanh(), torch.nn.Linear(8, d + 1)).double()
    critic = torch.nn.Sequential(torch.nn.Linear(d + m, 8), torch.nn.Tanh(), torch.nn.Linear(8, 1)).double()
    actor = torch.nn.Sequential(torch.nn.Linear(d, 8), torch.nn.Tanh(), torch.nn.Linear(8, m), torch.nn.Tanh()).double()

    def model(s, a):
        out = net(torch.cat([s, a], -1))
        return s + 0.3 * out[..., :d], out[..., d:]

    def q(s, a):
        return critic(torch.cat([s, a], -1))

    return model, q, actor


@pytest.mark.parametrize("lmbda", [0.0, 0.4, 1.0])
@pytest.mark.parametrize("terminal", [True, False])
def test_action_slopes_equal_autograd_through_the_simulator(lmbda, terminal):
    # Q̂_t as a function of (s_t, a_t): the simulator from there with the observed later actions
    # held fixed, bootstrapped by V(s) = Q(s, π(s)) (the actor responding to the state).
    model, q, actor = _continuous_world()
    gamma, T = 0.8, 4
    actions = torch.rand(T, 2, dtype=torch.float64) * 2 - 1
    states = [torch.tensor([0.2, -0.5, 0.4], dtype=torch.float64)]
    with torch.no_grad():
        for t in range(T):
            states.append(model(states[-1], actions[t])[0])
    obs = torch.stack(states[:-1])

    def value(s):
        return q(s, actor(s))

    _, _, jac_s, rho_s, jac_a, rho_a = F.state_action_explanation(model, obs, actions)
    _, g = F.input_gradient(value, torch.stack(states[1:]))
    done = torch.zeros(T, 1, dtype=torch.bool)
    done[-1] = True
    terminated = done if terminal else torch.zeros_like(done)
    state, action = F.td_lambda_action_slope_estimate(gamma, lmbda, g, rho_s, rho_a, jac_s, jac_a, done, terminated)

    def target(s, a, t):  # E4 unrolled from step t
        rewards, values, state_t = [], [], s
        for k in range(t, T):
            state_t, r = model(state_t, a if k == t else actions[k])
            rewards.append(r.squeeze(-1))
            values.append(value(state_t).squeeze(-1))
        out = rewards[-1] if terminal else rewards[-1] + gamma * values[-1]
        for k in reversed(range(len(rewards) - 1)):
            out = rewards[k] + gamma * ((1 - lmbda) * values[k] + lmbda * out)
        return out

    for t in range(T):
        ds, da = torch.func.grad(target, argnums=(0, 1))(obs[t], actions[t], t)
        torch.testing.assert_close(state[t], ds)
        torch.testing.assert_close(action[t], da)


def test_action_slopes_state_part_is_e5():
    g, rho, jac, done = golden_inputs()
    for lmbda in (0.0, 0.5, 1.0):
        state, action = F.td_lambda_action_slope_estimate(
            GAMMA, lmbda, g, rho, torch.ones(3, 2), jac, torch.ones(3, 2, 2), done, done
        )
        torch.testing.assert_close(state, F.td_lambda_slope_estimate(GAMMA, lmbda, g, rho, jac, done, done))
        assert action.shape == (3, 2)


def test_state_action_explanation_matches_torch_func_per_sample():
    model, _, _ = _continuous_world(seed=3)
    s, a = torch.randn(6, 3, dtype=torch.float64), torch.rand(6, 2, dtype=torch.float64)
    assert_explains_like_jacrev(F.state_action_explanation(model, s, a), model, s, a)


def test_action_slope_bad_input_names_the_argument():
    g, rho, jac, done = golden_inputs()
    with pytest.raises(ValueError, match="model_action_jacobian"):
        F.td_lambda_action_slope_estimate(GAMMA, LMBDA, g, rho, torch.ones(3, 2), jac, torch.ones(3, 2, 3), done, done)
    with pytest.raises(ValueError, match="reward_action_grad"):
        F.td_lambda_action_slope_estimate(GAMMA, LMBDA, g, rho, torch.ones(2, 2), jac, torch.ones(3, 2, 2), done, done)
    with pytest.raises(ValueError, match="action must be a real-valued"):
        F.state_action_explanation(lambda s, a: (s, s[..., :1]), torch.ones(3, 2), torch.ones(3, dtype=torch.long))


# ------------------------------------------------------------------ curvature (E5 differentiated)
# A two-step episode, d = 1, worked by hand: γ = λ = 0.5; step 0: ρ = 1, r̂'' = 2, J = 2, M'' = 3;
# step 1: ρ = 0.5, r̂'' = 1, J = 1, M'' = −1; the bootstrap g = 4, G = 2 at s_1 and g = 1, G = −2 at s_2.
# Cut end: D_2 = 1, H̃_2 = −2, so ∇̂_1 = 0.5 + 0.5·1·1 = 1, Ĥ_1 = 1 + 0.5 (1·(−2)·1 + 1·(−1)) = −0.5;
# D_1 = 0.5·4 + 0.5·1 = 2.5, H̃_1 = 0.5·2 + 0.5·(−0.5) = 0.75, so ∇̂_0 = 1 + 0.5·2.5·2 = 3.5 and
# Ĥ_0 = 2 + 0.5 (2·0.75·2 + 2.5·3) = 7.25. Terminal end: ∇̂_1 = 0.5, Ĥ_1 = 1; D_1 = 2.25, H̃_1 = 1.5,
# ∇̂_0 = 1 + 0.5·2.25·2 = 3.25, Ĥ_0 = 2 + 0.5 (2·1.5·2 + 2.25·3) = 8.375.
@pytest.mark.parametrize(
    "terminal, slopes, curvatures", [(False, [3.5, 1.0], [7.25, -0.5]), (True, [3.25, 0.5], [8.375, 1.0])]
)
def test_curvature_golden_two_step_episode(terminal, slopes, curvatures):
    col = lambda *v: torch.tensor(v).reshape(2, 1)  # noqa: E731
    g, G = col(4.0, 1.0), col(2.0, -2.0).unsqueeze(-1)
    rho, rho2 = col(1.0, 0.5), col(2.0, 1.0).unsqueeze(-1)
    jac, hess = col(2.0, 1.0).unsqueeze(-1), col(3.0, -1.0)[..., None, None]
    done = torch.tensor([[False], [True]])
    terminated = done if terminal else torch.zeros_like(done)
    slope, curvature = F.td_lambda_curvature_estimate(0.5, 0.5, g, G, rho, rho2, jac, hess, done, terminated)
    torch.testing.assert_close(slope.squeeze(-1), torch.tensor(slopes))
    torch.testing.assert_close(curvature.reshape(2), torch.tensor(curvatures))


def _curvature_inputs(models, q, s0, actions):
    """The explanation of the trajectory ``models`` generate from ``s0`` with second derivatives,
    and the bootstrap's slope and Hessian at every next state (greedy actions held)."""
    states, _, _ = model_trajectory(models, s0, actions)
    states = states.detach()
    _, _, jac, rho, hess, rho2 = F.model_curvature_explanation(models, states[:-1], torch.tensor(actions))
    _, best, g = next_value_grads(q, states)
    G = torch.stack([torch.autograd.functional.hessian(lambda s, b=b: q(s)[b], x) for x, b in zip(states[1:], best)])
    return states, best, g, G, rho, rho2, jac, hess


@pytest.mark.parametrize("angle_dims", [(), (1,)])
@pytest.mark.parametrize("lmbda", [0.0, 0.5, 1.0])
@pytest.mark.parametrize("terminal", [True, False])
def test_curvature_equals_the_hessian_of_the_unrolled_target(lmbda, terminal, angle_dims):
    # Every step's Ĥ_t is the Hessian of its own λ-return unrolled through the (tanh) simulator,
    # bootstrapped by a Q of nonzero curvature; the slope is E5's.
    models, q, gamma, actions = random_theory(seed=3, angle_dims=angle_dims), q_network(seed=4), 0.8, [2, 0, 1, 1]
    states, best, g, G, rho, rho2, jac, hess = _curvature_inputs(models, q, torch.tensor([0.2, -0.6, 0.4],
                                                                                        dtype=torch.float64), actions)
    assert G.abs().max() > 1e-2  # the bootstrap is curved
    T = len(actions)
    done = torch.zeros(T, 1, dtype=torch.bool)
    done[-1] = True
    terminated = done if terminal else torch.zeros_like(done)
    slope, curvature = F.td_lambda_curvature_estimate(gamma, lmbda, g, G, rho, rho2, jac, hess, done, terminated)
    torch.testing.assert_close(slope, F.td_lambda_slope_estimate(gamma, lmbda, g, rho, jac, done, terminated))
    for t in range(T):
        target = lambda s, t=t: composite_target(models, q, s, actions[t:], best[t:], gamma, lmbda, terminal)  # noqa: E731
        torch.testing.assert_close(curvature[t], torch.func.hessian(target)(states[t]))
        torch.testing.assert_close(curvature[t], curvature[t].mT)


def test_curvature_episodes_back_to_back_and_batched_equal_each_alone():
    torch.manual_seed(0)
    T, d = 40, 3  # long enough for the episode-by-episode layout
    g, rho = torch.randn(T, d, dtype=torch.float64), torch.randn(T, d, dtype=torch.float64)
    G, rho2, jac = (torch.randn(T, d, d, dtype=torch.float64) for _ in range(3))
    hess = torch.randn(T, d, d, d, dtype=torch.float64)
    done = torch.zeros(T, 1, dtype=torch.bool)
    done[[9, 25, 39]] = True
    terminated = torch.zeros_like(done)
    terminated[25] = True
    whole = F.td_lambda_curvature_estimate(0.8, 0.7, g, G, rho, rho2, jac, hess, done, terminated)
    for start, end in ((0, 10), (10, 26), (26, 40)):
        alone = F.td_lambda_curvature_estimate(0.8, 0.7, *(x[start:end] for x in (g, G, rho, rho2, jac, hess, done,
                                                                               terminated)))  # fmt: skip
        for w, a in zip(whole, alone):
            torch.testing.assert_close(w[start:end], a)
    # [B, T] with time at dim 1 equals each row alone
    batched = F.td_lambda_curvature_estimate(0.8, 0.7, *(torch.stack([x, x.flip(0)]) for x in (g, G, rho, rho2, jac,
                                             hess, done, terminated)), time_dim=1)  # fmt: skip
    torch.testing.assert_close(batched[1][0], whole[1])


def test_curvature_of_a_linear_quadratic_system_is_the_value_hessian():
    # s' = A s, r̂ = −sᵀ R s, V(s) = −sᵀ P s with P = R + γ Aᵀ P A (the discounted Lyapunov
    # equation): V is the true value of the fixed actions, so every λ-return has V's Hessian −2P
    # at every step of a cut episode, whatever λ.
    from scipy.linalg import solve_discrete_lyapunov

    torch.manual_seed(5)
    d, T, gamma = 3, 6, 0.9
    A = torch.randn(d, d, dtype=torch.float64) * 0.4
    R = torch.randn(d, d, dtype=torch.float64)
    R = R @ R.T + torch.eye(d, dtype=torch.float64)
    P = torch.from_numpy(solve_discrete_lyapunov(math.sqrt(gamma) * A.T.numpy(), R.numpy()))
    s = [torch.randn(d, dtype=torch.float64)]
    for _ in range(T):
        s.append(A @ s[-1])
    s = torch.stack(s)
    rep = lambda x: x.expand(T, *x.shape)  # noqa: E731
    g = -2 * s[1:] @ P  # ∇V at s_{t+1} (P symmetric)
    rho = -2 * s[:-1] @ R
    done = torch.zeros(T, 1, dtype=torch.bool)
    done[-1] = True
    for lmbda in (0.0, 0.5, 1.0):
        slope, curvature = F.td_lambda_curvature_estimate(
            gamma, lmbda, g, rep(-2 * P), rho, rep(-2 * R), rep(A), torch.zeros(T, d, d, d, dtype=torch.float64),
            done, torch.zeros_like(done),
        )  # fmt: skip
        torch.testing.assert_close(curvature, rep(-2 * P))
        torch.testing.assert_close(slope, -2 * s[:-1] @ P)


def test_input_hessian_equals_autograd():
    q = q_network(seed=6)
    obs = torch.randn(5, 3, dtype=torch.float64)
    f = lambda s: q(s)[..., 1:2]  # noqa: E731
    value, slope, hessian = F.input_hessian(f, obs)
    for i in range(len(obs)):
        torch.testing.assert_close(hessian[i], torch.autograd.functional.hessian(lambda s: f(s).sum(), obs[i]))
        torch.testing.assert_close(slope[i], torch.func.grad(lambda s: f(s).sum())(obs[i]))
    torch.testing.assert_close(value, f(obs))


def test_model_curvature_explanation_matches_autograd_per_sample():
    models = random_theory(seed=7, angle_dims=(1,))
    obs, act = torch.randn(6, 3, dtype=torch.float64), torch.tensor([0, 1, 2, 2, 1, 0])
    pred, rew, jac, rho, hess, rho2 = F.model_curvature_explanation(models, obs, act)
    assert_second_derivatives_like_autograd(hess, rho2, models, obs, act)
    torch.testing.assert_close((pred, rew, jac, rho), models.explain(obs, act))


def test_curvature_bad_input_names_the_argument():
    T, d = 3, 2
    args = dict(next_state_value_grad=torch.zeros(T, d), next_state_value_hessian=torch.zeros(T, d, d),
                reward_grad=torch.zeros(T, d), reward_hessian=torch.zeros(T, d, d),
                model_jacobian=torch.zeros(T, d, d), model_hessian=torch.zeros(T, d, d, d),
                done=torch.ones(T, 1, dtype=torch.bool), terminated=torch.zeros(T, 1, dtype=torch.bool))  # fmt: skip
    for name, bad in (("next_state_value_hessian", torch.zeros(T, d)), ("reward_hessian", torch.zeros(T, d, 1)),
                      ("model_hessian", torch.zeros(T, d, d))):  # fmt: skip
        with pytest.raises(ValueError, match=name):
            F.td_lambda_curvature_estimate(0.8, 0.7, **{**args, name: bad})
    with pytest.raises(ValueError, match="model_hessian has NaN"):
        F.td_lambda_curvature_estimate(0.8, 0.7, **{**args, "model_hessian": torch.full((T, d, d, d), math.nan)})
