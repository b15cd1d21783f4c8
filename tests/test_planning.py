"""Lookahead and Dyna on hand-built models: depth 0 is the greedy policy, depth 1 picks what the
model and Q say, and an imagined rollout under a perfect model equals the real rollout."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from torchrl.data import Bounded, Composite, OneHot, Unbounded
from torchrl.envs import EnvBase, StepCounter, TransformedEnv

from ebnn_rl.planning import DynaImagination, LookaheadPolicy, lookahead_action_values

A = 5
MOVES = torch.tensor([[0.3, 0.0], [0.0, 0.3], [-0.3, 0.0], [0.0, -0.3], [0.2, 0.2]])


def dynamics(obs: torch.Tensor, action: torch.Tensor):
    """A deterministic toy world: each action moves by a fixed vector; +1 past x = 1, −1 below y = −1."""
    nxt = obs + MOVES[action]
    reward = torch.where(nxt[:, 0] > 1, 1.0, torch.where(nxt[:, 1] < -1, -1.0, 0.0)).unsqueeze(-1)
    return nxt, reward


class ToyEnv(EnvBase):
    """:func:`dynamics` as a TorchRL env: the real system a perfect model predicts."""

    def __init__(self, start):
        super().__init__(batch_size=[])
        self.start = torch.as_tensor(start, dtype=torch.float32)
        self.observation_spec = Composite(observation=Unbounded(shape=(2,)))
        self.action_spec = OneHot(A)
        self.reward_spec = Unbounded(shape=(1,))
        self.done_spec = Composite(
            done=Bounded(0, 1, shape=(1,), dtype=torch.bool),
            terminated=Bounded(0, 1, shape=(1,), dtype=torch.bool),
            truncated=Bounded(0, 1, shape=(1,), dtype=torch.bool),
        )

    def _reset(self, tensordict=None):
        false = torch.zeros(1, dtype=torch.bool)
        return TensorDict(observation=self.start.clone(), done=false, terminated=false.clone(), truncated=false.clone())

    def _step(self, tensordict):
        nxt, reward = dynamics(tensordict["observation"].unsqueeze(0), tensordict["action"].argmax(-1).unsqueeze(0))
        ends = reward.abs() >= 0.5
        return TensorDict(
            observation=nxt[0],
            reward=reward[0],
            done=ends[0],
            terminated=ends[0].clone(),
            truncated=torch.zeros_like(ends[0]),
        )

    def _set_seed(self, seed):
        return seed


def q_toward(target):
    """A Q that prefers the move that ends nearest ``target``."""
    target = torch.tensor(target)
    return lambda obs: -((obs.unsqueeze(1) + MOVES - target).norm(dim=-1))


@pytest.mark.parametrize("start, horizon", [([0.0, 0.0], 10), ([0.0, 0.0], 2), ([0.5, -0.6], 10)])
def test_an_imagined_rollout_under_a_perfect_model_equals_the_real_one(start, horizon):
    q = q_toward([2.0, 0.1]) if start[0] == 0.0 else q_toward([0.5, -2.0])
    env = TransformedEnv(ToyEnv(start), StepCounter(max_steps=horizon))
    policy = LookaheadPolicy(dynamics, q, depth=0, gamma=0.8, num_actions=A, terminal_reward=0.5)
    real = env.rollout(50, policy, break_when_any_done=True)
    dyna = DynaImagination(dynamics, q, rollouts=1, horizon=horizon, num_actions=A, terminal_reward=0.5)
    imagined = dyna(torch.tensor([start]), epsilon=0.0, first_traj_id=7)
    assert imagined.numel() == real.numel()
    for key in ("observation", "action", ("next", "observation"), ("next", "reward"), ("next", "done"),
                ("next", "terminated"), ("next", "truncated")):  # fmt: skip
        torch.testing.assert_close(imagined[key], real[key].to(imagined[key].dtype), msg=str(key))
    assert (imagined["collector", "traj_ids"] == 7).all() and imagined[DynaImagination.IMAGINED].all()


def test_imagined_episodes_end_at_a_predicted_terminal_reward_or_are_truncated():
    dyna = DynaImagination(dynamics, q_toward([5.0, 0.0]), rollouts=4, horizon=3, num_actions=A, terminal_reward=0.5)
    out = dyna(torch.tensor([[0.0, 0.0], [0.9, 0.0]]), epsilon=0.0, first_traj_id=0)
    for traj in out["collector", "traj_ids"].unique():
        steps = out[out["collector", "traj_ids"] == traj]
        done = steps["next", "done"].squeeze(-1)
        assert done[-1] and not done[:-1].any()  # exactly one end, the last step
        last = steps[-1]
        if last["next", "reward"].abs() >= 0.5:
            assert last["next", "terminated"] and not last["next", "truncated"]
        else:
            assert len(steps) == 3 and last["next", "truncated"] and not last["next", "terminated"]


def test_lookahead_of_depth_zero_is_the_greedy_policy():
    q = q_toward([0.4, 0.7])
    obs = torch.randn(8, 2)
    torch.testing.assert_close(
        lookahead_action_values(dynamics, q, obs, 0, gamma=0.8, num_actions=A, terminal_reward=0.5), q(obs)
    )
    td = LookaheadPolicy(dynamics, q, 0, gamma=0.8, num_actions=A, terminal_reward=0.5)(
        TensorDict(observation=obs, batch_size=[8])
    )
    assert (td["action"].argmax(-1) == q(obs).argmax(-1)).all()


def test_depth_one_picks_the_action_the_model_and_q_say():
    zero_q = lambda obs: torch.zeros(len(obs), A)  # noqa: E731  (pure planning)
    # at x = 0.8, action 0 reaches x = 1.1: reward +1 and the episode ends; nothing else pays
    values = lookahead_action_values(
        dynamics, zero_q, torch.tensor([[0.8, 0.0]]), 1, gamma=0.8, num_actions=A, terminal_reward=0.5
    )
    torch.testing.assert_close(values, torch.tensor([[1.0, 0.0, 0.0, 0.0, 0.0]]))
    # no reward in reach: the move into the best-valued state wins, by γ max Q there
    q = lambda obs: (obs[:, 1:2] * 10).expand(-1, A)  # noqa: E731  (Q grows with y)
    values = lookahead_action_values(
        dynamics, q, torch.tensor([[0.0, 0.0]]), 1, gamma=0.8, num_actions=A, terminal_reward=0.5
    )
    assert values.argmax().item() == 1  # +0.3 in y
    torch.testing.assert_close(values[0, 1], torch.tensor(0.8 * 3.0))
    # a terminal step is not bootstrapped: a −1 below y = −1 outweighs Q there
    values = lookahead_action_values(
        dynamics, q, torch.tensor([[0.0, -0.8]]), 1, gamma=0.8, num_actions=A, terminal_reward=0.5
    )
    torch.testing.assert_close(values[0, 3], torch.tensor(-1.0))
    # depth 2: two steps to the goal from x = 0.5 (0.5 -> 0.8 -> 1.1), discounted once
    values = lookahead_action_values(
        dynamics, zero_q, torch.tensor([[0.5, 0.0]]), 2, gamma=0.8, num_actions=A, terminal_reward=0.5
    )
    torch.testing.assert_close(values[0, 0], torch.tensor(0.8))


def test_dyna_extends_a_replay_buffer_beside_the_real_episodes():
    from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer

    env = TransformedEnv(ToyEnv([0.0, 0.0]), StepCounter(max_steps=4))
    q = q_toward([2.0, 0.0])
    real = env.rollout(
        4, LookaheadPolicy(dynamics, q, 0, gamma=0.8, num_actions=A, terminal_reward=0.5), break_when_any_done=True
    )
    real["collector", "traj_ids"] = torch.zeros(real.shape, dtype=torch.long)
    rb = TensorDictReplayBuffer(storage=LazyTensorStorage(100))
    dyna = DynaImagination(dynamics, q, rollouts=3, horizon=2, num_actions=A, terminal_reward=0.5)
    with pytest.raises(KeyError, match="mark_real"):
        rb.extend(real.exclude("step_count", ("next", "step_count")))
        dyna.extend(rb, epsilon=0.5)
    rb = TensorDictReplayBuffer(storage=LazyTensorStorage(100))
    rb.extend(dyna.mark_real(real.exclude("step_count", ("next", "step_count"))))
    added = dyna.extend(rb, epsilon=0.5)
    stored = rb[: len(rb)]
    assert len(rb) == real.numel() + added and 3 <= added <= 6
    imagined = stored[stored[DynaImagination.IMAGINED]]
    assert (imagined["collector", "traj_ids"] >= 1).all()  # after every real trajectory
    starts = imagined[imagined["collector", "traj_ids"].diff(prepend=torch.tensor([-1])) != 0]["observation"]
    assert all((real["observation"] == s).all(-1).any() for s in starts)  # each from a visited state


def test_bad_settings_are_named():
    with pytest.raises(ValueError, match="depth"):
        LookaheadPolicy(dynamics, q_toward([0, 0]), -1, gamma=0.8, num_actions=A, terminal_reward=0.5)
    with pytest.raises(ValueError, match="rollouts"):
        DynaImagination(dynamics, q_toward([0, 0]), rollouts=0, horizon=2, num_actions=A, terminal_reward=0.5)
    with pytest.raises(ValueError, match="terminal_reward"):
        DynaImagination(dynamics, q_toward([0, 0]), rollouts=1, horizon=2, num_actions=A, terminal_reward=0)
    with pytest.raises(ValueError, match="starts"):
        DynaImagination(dynamics, q_toward([0, 0]), rollouts=1, horizon=2, num_actions=A, terminal_reward=0.5)(
            torch.zeros(0, 2), 0.1, 0
        )


def test_the_documented_lookahead_over_a_theory_and_the_local_quadratic_q():
    # docs/library.md: LookaheadPolicy(theory, q.action_values, depth=2, gamma=0.8, num_actions=5, terminal_reward=0.5)
    from ebnn_rl import ActionModels, LocalQuadraticQ

    torch.manual_seed(0)
    theory = ActionModels(4, 5, 12, angle_dims=(1, 3))
    q = LocalQuadraticQ(4, 5, angle_dims=(1, 3))
    obs = torch.rand(6, 4)
    q.add(obs, torch.arange(6) % 5, torch.randn(6, 1), torch.randn(6, 4), torch.ones(6, 1))
    policy = LookaheadPolicy(theory, q.action_values, depth=2, gamma=0.8, num_actions=5, terminal_reward=0.5)
    out = policy(TensorDict(observation=obs, batch_size=[6]))
    expected = lookahead_action_values(theory, q.action_values, obs, 2, gamma=0.8, num_actions=5, terminal_reward=0.5)
    torch.testing.assert_close(out["action_value"], expected)
    assert (out["action"].sum(-1) == 1).all()
    flat = LookaheadPolicy(theory, q.action_values, depth=0, gamma=0.8, num_actions=5, terminal_reward=0.5)
    torch.testing.assert_close(flat.values(obs), q.evaluate(obs)[0])  # depth 0: the Q itself


def library_pieces(dtype=torch.float32, device="cpu"):
    """A theory fitted on real navigation transitions, a local quadratic Q holding real ones."""
    from ebnn_rl import ActionModels, LocalQuadraticQ
    from envs.transitions import collect_transitions

    torch.manual_seed(0)
    theory = ActionModels(4, 5, 12, angle_dims=(1, 3)).fit(collect_transitions(40, seed=0), steps=200)
    real = collect_transitions(10, seed=1)
    q = LocalQuadraticQ(4, 5, angle_dims=(1, 3))
    q.add(real["observation"], real["action"], real["next", "reward"], torch.zeros(50, 4), torch.ones(50, 1))
    return (
        theory.to(device, dtype),
        q.to(device, dtype),
        real.to(device).apply(lambda x: x.to(dtype) if x.is_floating_point() else x),
    )


def test_dyna_through_an_action_model_theory_and_the_local_quadratic_q():
    from torchrl.envs import Compose

    from ebnn_rl import keys
    from ebnn_rl.transforms import AccuracyWeighting, ModelJacobianExplainer

    theory, q, real = library_pieces()
    dyna = DynaImagination(theory, q.action_values, rollouts=6, horizon=4, num_actions=5, terminal_reward=0.5)
    imagined = dyna(real["observation"], epsilon=0.3, first_traj_id=1)
    # every imagined step is the theory's own prediction from the step before, chained
    nxt, reward = theory(imagined["observation"], imagined["action"].argmax(-1))
    torch.testing.assert_close(imagined["next", "observation"], nxt)
    torch.testing.assert_close(imagined["next", "reward"], reward)
    same_episode = imagined["collector", "traj_ids"][1:] == imagined["collector", "traj_ids"][:-1]
    torch.testing.assert_close(imagined["observation"][1:][same_episode], nxt[:-1][same_episode])
    # planner/dyna.yaml: EBNN explains imagined steps too, and trusts their slopes fully (accuracy 1)
    explain = Compose(ModelJacobianExplainer(theory, max_prediction_error=0.2), AccuracyWeighting("lob"))
    explained = explain(imagined.clone())
    ones = torch.ones_like(explained[keys.ACCURACY])
    torch.testing.assert_close(explained[keys.ACCURACY], ones, atol=1e-5, rtol=0)
    torch.testing.assert_close(explained[keys.SLOPE_WEIGHT], ones, atol=1e-4, rtol=0)


def test_dyna_draws_from_its_own_generator_and_renames_its_keys():
    theory, q, real = library_pieces()

    def imagine(seed, **keys):
        dyna = DynaImagination(theory, q.action_values, rollouts=4, horizon=3, num_actions=5, terminal_reward=0.5,
                               generator=torch.Generator().manual_seed(seed)).set_keys(**keys)  # fmt: skip
        return dyna(real["observation"], epsilon=0.5, first_traj_id=0)

    before = torch.get_rng_state()
    a, b = imagine(0), imagine(0)
    assert torch.equal(torch.get_rng_state(), before)  # torch's global generator untouched
    assert (a == b).all()  # the same generator seed, the same imagined episodes
    assert not (imagine(1)["observation"].shape == a["observation"].shape and (imagine(1) == a).all())
    renamed = imagine(0, imagined="is_imagined", traj_ids="episode_id")
    assert "is_imagined" in renamed.keys() and "episode_id" in renamed.keys()
    assert torch.equal(renamed["episode_id"], a["collector", "traj_ids"])
    with pytest.raises(KeyError, match="no keys"):
        DynaImagination(theory, q.action_values, rollouts=1, horizon=1, num_actions=5, terminal_reward=0.5).set_keys(
            imagine="x"
        )
    with pytest.raises(ValueError, match="generator is on cpu"):
        DynaImagination(theory, q.action_values, rollouts=1, horizon=1, num_actions=5, terminal_reward=0.5,
                        generator=torch.Generator())(torch.zeros(3, 4, device="meta"), 0.1, 0)  # fmt: skip
