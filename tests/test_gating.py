"""The LOB*-gated learner on a hand-built world: the trust follows the theory's measured error
(golden values), c = 1 with a perfect theory acts as lookahead, c = 0 is the learned Q exactly
(the theory never asked), and Dyna keeps each rollout with the trust of its start."""

from __future__ import annotations

import math

import pytest
import torch
from tensordict import TensorDict
from test_planning import A, dynamics, q_toward

from ebnn_rl.gating import GatedPolicy, TheoryTrust, gated_action_values, trust_from_errors
from ebnn_rl.planning import DynaImagination, LookaheadPolicy
from ebnn_rl.transforms import ModelJacobianExplainer

LOOKAHEAD = dict(gamma=0.8, num_actions=A, terminal_reward=0.5)


def simple_trust(explain, **kwargs) -> TheoryTrust:
    """A trust whose golden values are easy to work by hand: ``e_full = 0``, ``c₀ = 0``, the mean
    error as the measure (the defaults are the tuned gated learner's)."""
    simple = dict(full_trust_error=0.0, terminal_full_trust_error=0.0, prior_trust=0.0, measure="error")
    return TheoryTrust(explain, **{**simple, **kwargs})


def wrong_right_of_zero(obs, action):
    """``dynamics``, but 0.3 off in y for x > 0."""
    nxt, reward = dynamics(obs, action)
    return nxt + torch.where(obs[:, :1] > 0, torch.tensor([0.0, 0.3]), torch.zeros(2)), reward


def transitions(states, actions) -> TensorDict:
    """Real steps of ``dynamics`` from ``states [N, 2]`` under ``actions [N]`` (flat, as stored)."""
    nxt, reward = dynamics(states, actions)
    return TensorDict(
        observation=states, action=torch.nn.functional.one_hot(actions, A),
        next=TensorDict(observation=nxt, reward=reward, batch_size=[len(states)]), batch_size=[len(states)],
    )  # fmt: skip


def explained(model, states, actions, **explainer):
    one_hot = lambda obs, action: model(obs, action.argmax(-1))  # noqa: E731  the stored actions are one-hot
    explain = ModelJacobianExplainer(one_hot, max_prediction_error=1.0, **explainer)
    return explain, explain(transitions(states, actions))


def grid(n=6):
    xs = torch.linspace(-0.9, 0.9, n)
    return torch.cartesian_prod(xs, xs)


def test_trust_from_errors_golden_values_and_bad_arguments():
    errors = torch.tensor([[0.1, 0.3], [0.0, 0.0], [1.0, 0.5], [0.1, 0.1]])
    assert torch.allclose(trust_from_errors(errors, 0.4), torch.tensor([[0.5], [1.0], [0.0], [0.75]]))
    # (0.4 − 0.2) / (0.4 − 0.1) = 2/3; at or below e_full fully trusted
    assert torch.allclose(trust_from_errors(errors, 0.4, 0.1), torch.tensor([[2 / 3], [1.0], [0.0], [1.0]]))
    for bad in ((0.0, 0.0), (0.4, 0.4), (0.4, -0.1), (math.inf, 0.0)):
        with pytest.raises(ValueError, match="max_error"):
            trust_from_errors(errors, *bad)
    with pytest.raises(ValueError, match="non-negative"):
        trust_from_errors(-errors, 0.4)
    with pytest.raises(ValueError, match=r"\[\*B, k\]"):
        trust_from_errors(torch.zeros(3, 0), 0.4)


def test_the_trust_of_a_state_follows_the_theorys_measured_error_there():
    states = grid()
    actions = torch.arange(len(states)) % 4  # the four axis moves
    explain, data = explained(wrong_right_of_zero, states, actions)
    trust = simple_trust(explain, max_error=0.6, neighbours=3).fit(data)
    assert torch.allclose(trust.errors, torch.where(states[:, 0] > 0, 0.3, 0.0).double())  # E2: ‖(0, 0.3)‖
    c = trust(torch.tensor([[-0.8, 0.0], [0.8, 0.0]]))
    assert torch.allclose(c, torch.tensor([[1.0], [0.5]]))  # 1 − 0.3 / 0.6 on the right
    batched = trust(torch.tensor([[[0.8, 0.5], [-0.5, -0.5]]]))
    assert batched.shape == (1, 2, 1) and torch.allclose(batched, torch.tensor([[[0.5], [1.0]]]))
    assert not trust.trusts_nothing()
    assert simple_trust(explain, max_error=0.29, neighbours=3).fit(data[states[:, 0] > 0]).trusts_nothing()


def test_a_reward_head_wrong_at_the_goal_is_distrusted_there():
    states = torch.tensor([[0.9, 0.0], [0.95, 0.1], [-0.5, 0.0], [-0.6, 0.1]])
    actions = torch.tensor([0, 0, 1, 1])  # the first two step past x = 1: reward +1, predicted 0
    explain, data = explained(lambda o, a: (dynamics(o, a)[0], torch.zeros(len(o), 1)), states, actions)
    trust = simple_trust(explain, max_error=0.5, neighbours=2).fit(data)
    assert torch.equal(trust.errors, torch.tensor([1.0, 1.0, 0.0, 0.0], dtype=torch.float64))
    assert torch.equal(trust(torch.tensor([[0.92, 0.05], [-0.55, 0.05]])), torch.tensor([[0.0], [1.0]]))


def test_the_terminal_factor_distrusts_a_reward_head_that_predicts_nothing_where_episodes_end():
    from ebnn_rl.gating import terminal_trust

    # golden values: mean |r̂ − r| over terminal steps against e_T,gate 1 (the null head's) and e_T,full 0.5
    assert terminal_trust(torch.tensor([0.2, 0.4]), 1.0, 0.5) == 1.0
    assert terminal_trust(torch.tensor([0.6, 0.8]), 1.0, 0.5) == pytest.approx(0.6)  # (1 − 0.7) / 0.5
    assert terminal_trust(torch.tensor([1.0, 1.0]), 1.0, 0.5) == 0.0
    assert terminal_trust(torch.zeros(0), 1.0, 0.5) == 0.0  # nothing measured yet
    assert terminal_trust(torch.tensor([5.0]), None) == 1.0  # off
    with pytest.raises(ValueError, match="max_error"):
        terminal_trust(torch.zeros(1), 0.5, 0.5)
    # a world whose dynamics are exact everywhere and whose reward head predicts 0 at the goal:
    # locally trusted far from the goal, but the goal steps' reward error 1 switches the factor off
    states = torch.tensor([[0.9, 0.0], [0.95, 0.1], [-0.5, 0.0], [-0.6, 0.1], [-0.4, 0.2]])
    actions = torch.tensor([0, 0, 1, 1, 1])  # the first two step past x = 1: reward +1, predicted 0
    explain, data = explained(lambda o, a: (dynamics(o, a)[0], torch.zeros(len(o), 1)), states, actions)
    data["next", "terminated"] = data["next", "reward"] > 0
    local = simple_trust(explain, max_error=0.5, neighbours=2).fit(data)
    gated = simple_trust(explain, max_error=0.5, neighbours=2, terminal_max_error=1.0, terminal_full_trust_error=0.5)
    gated.fit(data)
    far = torch.tensor([[-0.55, 0.05]])
    assert local(far).item() == 1.0 and gated(far).item() == 0.0 and gated.trusts_nothing()
    # half the reward right at the goal: (1 − 0.5) / 0.5 = 1 there, the factor 1
    halfway = lambda o, a: (dynamics(o, a)[0], 0.5 * dynamics(o, a)[1])  # noqa: E731
    explain, data = explained(halfway, states, actions)
    data["next", "terminated"] = data["next", "reward"] > 0
    gated = simple_trust(explain, max_error=0.5, neighbours=2, terminal_max_error=1.0, terminal_full_trust_error=0.5)
    assert gated.fit(data).terminal == 1.0 and gated(far).item() == 1.0
    with pytest.raises(KeyError, match="terminated"):
        gated.fit(data.exclude(("next", "terminated")))


def test_the_trust_measures_angles_on_the_circle():
    states = torch.tensor([[math.pi - 0.05, 0.0], [0.0, 0.0]])
    model = lambda o, a: (dynamics(o, a)[0] + torch.tensor([0.0, 0.4]) * (o[:, :1] > 1), dynamics(o, a)[1])  # noqa: E731
    explain, data = explained(model, states, torch.tensor([1, 1]), angle_dims=(0,))
    trust = simple_trust(explain, max_error=0.8, neighbours=1).fit(data)
    # −π + 0.05 is 0.1 from π − 0.05 on the circle (the badly predicted step), π − 0.05 from 0
    assert torch.allclose(trust(torch.tensor([[-math.pi + 0.05, 0.0]])), torch.tensor([[0.5]]))


def test_an_unfitted_trust_trusts_nothing_and_bad_data_is_refused():
    explain, data = explained(dynamics, grid(2), torch.zeros(4, dtype=torch.long))
    trust = simple_trust(explain, max_error=0.5)
    assert trust.trusts_nothing() and torch.equal(trust(torch.zeros(3, 2)), torch.zeros(3, 1))
    with pytest.raises(KeyError, match="predicted_observation"):
        trust.fit(transitions(grid(2), torch.zeros(4, dtype=torch.long)))
    with pytest.raises(ValueError, match="flat"):
        trust.fit(data.reshape(2, 2))
    for bad in (dict(neighbours=0), dict(feature_scale=0.0), dict(full_trust_error=0.5)):
        with pytest.raises(ValueError):
            simple_trust(explain, **{"max_error": 0.5, **bad})


def test_the_prior_trust_holds_until_the_theory_is_measured():
    states = torch.tensor([[0.9, 0.0], [0.95, 0.1], [-0.5, 0.0], [-0.6, 0.1]])
    actions = torch.tensor([1, 1, 1, 1])  # no step reaches x = 1: no terminal step among them
    explain, data = explained(wrong_right_of_zero, states, actions)
    data["next", "terminated"] = torch.zeros(4, 1, dtype=torch.bool)
    args = dict(max_error=0.6, neighbours=2, terminal_max_error=1.0, terminal_full_trust_error=0.5)
    trust = simple_trust(explain, prior_trust=0.75, **args)
    assert not trust.trusts_nothing() and torch.equal(trust(torch.zeros(3, 2)), torch.full((3, 1), 0.75))
    # measured: the states' own errors (0.3 right of 0: c = 0.5; 0 left: 1), times the terminal
    # factor, still the prior (no terminal step seen yet)
    trust.fit(data)
    assert trust.terminal == 0.75
    assert torch.allclose(trust(torch.tensor([[0.92, 0.05], [-0.55, 0.05]])), torch.tensor([[0.375], [0.75]]))
    # a terminal step seen: the factor is measured, the prior gone (reward predicted right: 1)
    data["next", "terminated"][0] = True
    assert trust.fit(data).terminal == 1.0
    assert torch.allclose(trust(torch.tensor([[0.92, 0.05], [-0.55, 0.05]])), torch.tensor([[0.5], [1.0]]))
    # the prior 0: nothing trusted before the first fit, nor without a terminal step seen
    default = simple_trust(explain, **args)
    assert default.trusts_nothing() and torch.equal(default(torch.zeros(1, 2)), torch.zeros(1, 1))
    data["next", "terminated"][0] = False
    assert default.fit(data).terminal == 0.0 and default.trusts_nothing()
    for bad in (-0.1, 1.5):
        with pytest.raises(ValueError, match="prior_trust"):
            simple_trust(explain, prior_trust=bad, **args)


def test_the_bias_measure_lets_zero_mean_noise_average_out_and_keeps_a_bias():
    from ebnn_rl.functional import prediction_error, prediction_residual, residual_error

    states = torch.tensor([[0.5, 0.0], [0.55, 0.0], [-0.5, 0.0], [-0.55, 0.0]])
    actions = torch.tensor([1, 1, 1, 1])

    def noisy_right_biased_left(obs, action):
        # right of 0 the outcome is off by +0.3 and −0.3 in y (mean 0: noise), left by +0.3 twice (a bias)
        nxt, reward = dynamics(obs, action)
        sign = torch.tensor([1.0, -1.0, 1.0, 1.0])[: len(obs), None]
        return nxt + sign * torch.tensor([0.0, 0.3]), reward

    explain, data = explained(noisy_right_biased_left, states, actions)
    args = dict(max_error=0.6, neighbours=2)
    error, bias = simple_trust(explain, **args).fit(data), simple_trust(explain, measure="bias", **args).fit(data)
    probe = torch.tensor([[0.52, 0.0], [-0.52, 0.0]])
    assert torch.allclose(error(probe), torch.tensor([[0.5], [0.5]]))  # 1 − 0.3 / 0.6 on both sides
    assert torch.allclose(bias(probe), torch.tensor([[1.0], [0.5]]))  # the noise gone, the bias kept
    assert torch.equal(bias.errors, error.errors)  # the steps' own errors are E2's either way
    assert not bias.trusts_nothing()
    # the residual: golden values, and its E2 error is prediction_error's
    step = (torch.tensor([[1.0, 2.0]]), torch.tensor([[1.5, 1.0]]), torch.tensor([[0.2]]), torch.tensor([[1.0]]))
    scales = dict(state_scale=torch.tensor([0.5, 2.0]), reward_scale=0.4)
    rho = prediction_residual(*step, **scales)
    assert torch.allclose(rho, torch.tensor([[-1.0, 0.5, -2.0]]))
    e = prediction_error(*step, **scales)
    assert torch.allclose(residual_error(rho), e) and torch.allclose(e, torch.tensor([[5**0.5 / 2 + 2.0]]))
    with pytest.raises(ValueError, match="residual"):
        residual_error(torch.zeros(3, 1))
    with pytest.raises(ValueError, match="measure"):
        simple_trust(explain, measure="variance", **args)


def test_with_a_perfect_theory_the_gated_policy_acts_as_lookahead():
    states = grid()
    explain, data = explained(dynamics, states, torch.arange(len(states)) % A)
    trust = simple_trust(explain, max_error=0.1).fit(data)
    q = q_toward([2.0, 0.1])
    gated = GatedPolicy(dynamics, q, trust, 2, **LOOKAHEAD)
    lookahead = LookaheadPolicy(dynamics, q, 2, **LOOKAHEAD)
    queries = torch.rand(50, 2) * 2 - 1
    assert torch.equal(trust(queries), torch.ones(50, 1))
    assert torch.equal(gated.values(queries), lookahead.values(queries))
    td = gated(TensorDict(observation=queries, batch_size=[50]))
    assert torch.equal(td["action"], lookahead(TensorDict(observation=queries, batch_size=[50]))["action"])


def test_where_the_theory_is_trusted_nowhere_the_gated_policy_is_the_learned_q_and_never_asks_the_theory():
    def theory(obs, action):
        raise AssertionError("the theory was asked")

    explain, data = explained(wrong_right_of_zero, grid(), torch.arange(36) % 4)
    trust = simple_trust(explain, max_error=0.2).fit(data[data["observation"][:, 0] > 0])  # every error 0.3
    q = q_toward([2.0, 0.1])
    queries = torch.rand(20, 2) * 2 - 1
    assert torch.equal(GatedPolicy(theory, q, trust, 2, **LOOKAHEAD).values(queries), q(queries))


def test_in_between_the_gated_values_mix_lookahead_and_q_by_the_trust():
    explain, data = explained(wrong_right_of_zero, grid(), torch.arange(36) % 4)
    trust = simple_trust(explain, max_error=0.6, neighbours=1).fit(data)
    q = q_toward([2.0, 0.1])
    queries = torch.tensor([[-0.7, 0.2], [0.7, 0.2], [0.5, -0.5]])
    c = trust(queries)
    assert torch.allclose(c, torch.tensor([[1.0], [0.5], [0.5]]))
    planned, learned = LookaheadPolicy(wrong_right_of_zero, q, 1, **LOOKAHEAD).values(queries), q(queries)
    expected = c * planned + (1 - c) * learned  # by hand
    gated = GatedPolicy(wrong_right_of_zero, q, trust, 1, **LOOKAHEAD).values(queries)
    torch.testing.assert_close(gated, expected)
    with pytest.raises(ValueError, match="trust"):
        gated_action_values(torch.full((3, 1), 1.5), planned, learned)
    with pytest.raises(ValueError, match=r"\[\*B, 1\]"):
        gated_action_values(c[:, 0], planned, learned)


def test_dyna_keeps_each_rollout_with_the_trust_of_its_start():
    q = q_toward([2.0, 0.1])
    starts = grid()

    class Constant:
        def __init__(self, c):
            self.c = c

        def trusts_nothing(self):
            return self.c == 0

        def __call__(self, obs):
            return torch.full((len(obs), 1), self.c)

    def imagine(c, rollouts=400):
        g = torch.Generator().manual_seed(0)
        dyna = DynaImagination(dynamics, q, rollouts=rollouts, horizon=1, num_actions=A, terminal_reward=0.5,
                               generator=g, trust=Constant(c))  # fmt: skip
        return dyna(starts, 0.1, first_traj_id=0)

    assert imagine(1.0).batch_size.numel() == 400
    kept = imagine(0.5)["collector", "traj_ids"]
    assert 160 < len(kept) < 240 and torch.equal(kept, torch.arange(len(kept)))  # ids stay consecutive
    before = torch.random.get_rng_state()
    nothing = DynaImagination(dynamics, q, rollouts=4, horizon=3, num_actions=A, terminal_reward=0.5,
                              trust=Constant(0.0))(starts, 0.1, first_traj_id=0)  # fmt: skip
    assert nothing.batch_size.numel() == 0 and ("next", "reward") in nothing.keys(True)
    assert torch.equal(torch.random.get_rng_state(), before)  # nothing drawn: the run's RNG is a run without Dyna


def test_the_trusts_defaults_are_the_tuned_gated_learners():
    import inspect

    import yaml

    from recipes.studies.tuning import CONFIG

    gated = yaml.safe_load((CONFIG / "planner" / "gated.yaml").read_text())
    defaults = {k: p.default for k, p in inspect.signature(TheoryTrust).parameters.items()}
    assert defaults["full_trust_error"] == gated["full_trust_error"]
    assert defaults["terminal_full_trust_error"] == gated["terminal_full_trust_error"]
    assert defaults["prior_trust"] == gated["prior_trust"] and defaults["measure"] == gated["trust_measure"]
    assert defaults["neighbours"] == gated["trust_neighbours"]
