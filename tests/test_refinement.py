"""TheoryRefinement: refits that help and do not hurt, re-explained replay buffers, bad input."""

from __future__ import annotations

import functools

import pytest
import torch
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.envs import Compose, StepCounter, TransformedEnv

from ebnn_rl import keys
from ebnn_rl.models import ActionModels
from ebnn_rl.refinement import TheoryRefinement
from ebnn_rl.transforms import AccuracyWeighting, ModelJacobianExplainer
from envs.torchrl_env import make_env
from envs.transitions import collect_transitions

ANGLES = (1, 3)


@pytest.fixture(scope="module")
def held_out():
    return collect_transitions(300, seed=0, stream="held_out")


@functools.cache
def _fitted(n: int, prior: float) -> tuple[dict, object]:
    data = collect_transitions(n, seed=0)
    return ActionModels(4, 5, 12, angle_dims=ANGLES).fit(data, steps=800, prior=prior, seed=0).state_dict(), data


def theory_of(n: int, prior: float) -> tuple[ActionModels, object]:
    """The theory of ``n`` examples per action, fitted once per test module; each test its own copy."""
    state, data = _fitted(n, prior)
    theory = ActionModels(4, 5, 12, angle_dims=ANGLES)
    theory.load_state_dict(state)
    return theory, data.clone()


def test_a_refit_on_the_theorys_own_data_does_not_raise_its_held_out_error(held_out):
    theory, data = theory_of(80, prior=1.0)
    before = theory.evaluate(held_out)
    TheoryRefinement(theory, data, prior=1.0, steps=100).refine(data[:0])  # no real transitions
    after = theory.evaluate(held_out)
    assert after["state"] <= before["state"] * 1.01 and after["reward"] <= before["reward"] * 1.01


def test_real_transitions_bring_a_weak_theory_toward_the_data(held_out):
    theory, data = theory_of(5, prior=0.01)
    before = theory.evaluate(held_out)
    refinement = TheoryRefinement(theory, data, prior=0.01, steps=100)
    real = collect_transitions(200, seed=7)  # 1,000 transitions the theory never saw
    for _ in range(3):
        refinement.refine(real)
    after = theory.evaluate(held_out)
    assert after["state"] < 0.5 * before["state"] and after["reward"] < before["reward"]
    assert refinement.refits == 3


def test_refits_are_seeded_and_state_dict_resumes_them(held_out):
    (a, data), real = theory_of(5, prior=0.01), collect_transitions(50, seed=7)
    b = ActionModels(4, 5, 12, angle_dims=ANGLES)
    b.load_state_dict(a.state_dict())
    ra, rb = (TheoryRefinement(m, data, prior=0.01, steps=20, seed=4) for m in (a, b))
    ra.refine(real)
    rb.load_state_dict(ra.state_dict())  # a resumed run: the refined weights and the refit count
    ra.refine(real)
    rb.refine(real)
    for pa, pb in zip(a.parameters(), b.parameters()):
        torch.testing.assert_close(pa, pb, rtol=0, atol=0)


def test_reexplain_leaves_no_stale_explanation(held_out):
    theory, data = theory_of(5, prior=0.01)
    explain = Compose(ModelJacobianExplainer(theory, max_prediction_error=4.0), AccuracyWeighting("lob"))
    rb = TensorDictReplayBuffer(storage=LazyTensorStorage(1000))
    rb.append_transform(explain, invert=True)
    env = TransformedEnv(make_env(seed=0), StepCounter(max_steps=20))  # every episode ends: goal, contact or step 20
    for traj in range(3):
        episode = env.rollout(20)
        episode["collector", "traj_ids"] = torch.full(episode.shape, traj)
        rb.extend(episode)
    stale = rb[: len(rb)].exclude("index").clone()
    TheoryRefinement(theory, data, prior=0.01, steps=50).refine(collect_transitions(100, seed=7))
    TheoryRefinement.reexplain(rb, explain)
    stored = rb[: len(rb)].exclude("index")
    assert len(rb) == len(stale)  # overwritten in place, not appended
    fresh = explain(stale.exclude(keys.MODEL_JACOBIAN, keys.SLOPE_WEIGHT).clone())
    for key in (keys.MODEL_JACOBIAN, keys.REWARD_GRADIENT, keys.ACCURACY, keys.SLOPE_WEIGHT):
        torch.testing.assert_close(stored[key], fresh[key])
    assert not torch.allclose(stored[keys.MODEL_JACOBIAN], stale[keys.MODEL_JACOBIAN])  # they did change
    assert torch.equal(stored["collector", "traj_ids"], stale["collector", "traj_ids"])
    torch.testing.assert_close(stored["observation"], stale["observation"])


def test_bad_input():
    theory, data = theory_of(5, prior=0.01)
    with pytest.raises(TypeError, match="ActionModels"):
        TheoryRefinement(torch.nn.Linear(4, 4), data, prior=0.01)
    with pytest.raises(ValueError, match="steps"):
        TheoryRefinement(theory, data, prior=0.01, steps=0)
    with pytest.raises(KeyError, match="training_data lacks"):
        TheoryRefinement(theory, data.exclude("action"), prior=0.01)
    refinement = TheoryRefinement(theory, data, prior=0.01)
    with pytest.raises(ValueError, match="flat"):
        refinement.refine(data.reshape(5, -1))
