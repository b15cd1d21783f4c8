"""LocalQuadraticQ (E7): exact recovery, the Fig. 2 effect, the inductive fallback, edge cases."""

from __future__ import annotations

import math

import pytest
import torch
from tensordict import TensorDict

from ebnn_rl import _small_fit, keys
from ebnn_rl import functional as F
from ebnn_rl.estimators import TDLambdaSlopeEstimator
from ebnn_rl.instance_q import LocalQuadraticQ


def random_quadratic(d=4, seed=0):
    gen = torch.Generator().manual_seed(seed)
    A = torch.randn(d, d, generator=gen)
    H, b, c = A + A.T, torch.randn(d, generator=gen), 0.3

    def f(x):
        return c + x @ b + 0.5 * ((x @ H) * x).sum(-1)

    def grad(x):
        return b + x @ H

    return f, grad


def memory_of(points, f, grad, weight=1.0, **kwargs):
    q = LocalQuadraticQ(points.shape[-1], 1, **kwargs)
    n = len(points)
    q.add(points, torch.zeros(n, dtype=torch.long), f(points)[:, None], grad(points), torch.full((n, 1), weight))
    return q


def test_recovers_a_quadratic_on_the_affine_span_with_three_neighbours():
    f, grad = random_quadratic()
    points = torch.randn(3, 4, generator=torch.Generator().manual_seed(1))
    q = memory_of(points, f, grad, neighbours=3, inductive_neighbours=3, ridge=1e-9, linear_ridge=1e-12)
    mix = torch.rand(20, 3, generator=torch.Generator().manual_seed(2))
    queries = (mix / mix.sum(-1, keepdim=True)) @ points  # convex combinations of the three points
    value, gradient = q.evaluate(queries)
    torch.testing.assert_close(value[:, 0], f(queries), atol=1e-3, rtol=1e-4)
    torch.testing.assert_close(gradient[:, 0], grad(queries), atol=1e-3, rtol=1e-4)
    # off the span three points cannot fix the curvature (DESIGN E7): the fit is not exact
    off = torch.randn(20, 4, generator=torch.Generator().manual_seed(3))
    assert (q.evaluate(off)[0][:, 0] - f(off)).abs().max() > 0.1


def test_recovers_a_quadratic_anywhere_with_five_neighbours():
    f, grad = random_quadratic(seed=4)
    points = torch.randn(5, 4, generator=torch.Generator().manual_seed(5))
    q = memory_of(points, f, grad, neighbours=5, inductive_neighbours=5, ridge=1e-9, linear_ridge=1e-12)
    queries = torch.randn(30, 4, generator=torch.Generator().manual_seed(6)) * 0.5
    value, gradient = q.evaluate(queries)
    torch.testing.assert_close(value[:, 0], f(queries), atol=1e-3, rtol=1e-4)
    torch.testing.assert_close(gradient[:, 0], grad(queries), atol=1e-3, rtol=1e-4)


def test_fig2_slopes_beat_values_alone_between_three_points():
    # The paper's Fig. 2 in miniature: a smooth 2-D target known at three points; between them,
    # a fit to values and exact slopes is far closer than a fit to the values alone.
    def f(x):
        return torch.sin(2 * x[..., 0]) * torch.cos(x[..., 1])

    def grad(x):
        return torch.stack(
            [2 * torch.cos(2 * x[..., 0]) * torch.cos(x[..., 1]), -torch.sin(2 * x[..., 0]) * torch.sin(x[..., 1])], -1
        )

    points = torch.tensor([[0.0, 0.0], [1.0, 0.2], [0.3, 1.0]])
    t = torch.linspace(0.05, 0.95, 19)
    between = torch.cat([points[i] + t[:, None] * (points[j] - points[i]) for i, j in ((0, 1), (1, 2), (2, 0))])
    errors = {}
    for name, weight in (("values", 0.0), ("values+slopes", 1.0)):
        q = memory_of(points, f, grad, weight=weight, neighbours=3, inductive_neighbours=3, ridge=1e-3)
        errors[name] = (q.evaluate(between)[0][:, 0] - f(between)).square().mean().item()
    assert errors["values+slopes"] * 10 < errors["values"], errors


def test_inductive_fallback_uses_more_neighbours():
    # values only: the 9 nearest recover a linear target, which the 3 nearest cannot
    def f(x):
        return x @ torch.tensor([1.0, -2.0, 0.5, 3.0])

    def grad(x):
        return torch.tensor([1.0, -2.0, 0.5, 3.0]).expand_as(x)

    points = torch.randn(40, 4, generator=torch.Generator().manual_seed(7))
    queries = torch.randn(10, 4, generator=torch.Generator().manual_seed(8)) * 0.5
    # the regression itself, unbounded: a bounded fit is flat wherever its value leaves the neighbours'
    wide = memory_of(points, f, grad, weight=0.0, neighbours=3, inductive_neighbours=9, ridge=1.0, bounded=False)
    narrow = memory_of(points, f, grad, weight=0.0, neighbours=3, inductive_neighbours=3, ridge=1.0, bounded=False)
    wide_err = (wide.evaluate(queries)[1][:, 0] - grad(queries)).abs().max()
    narrow_err = (narrow.evaluate(queries)[1][:, 0] - grad(queries)).abs().max()
    assert wide_err < 0.05 < narrow_err


def test_angles_are_neighbours_across_the_cut():
    q = LocalQuadraticQ(2, 1, angle_dims=(1,), neighbours=1, inductive_neighbours=1)
    obs = torch.tensor([[0.5, math.pi - 0.01], [0.5, 0.0]])
    q.add(obs, torch.zeros(2, dtype=torch.long), torch.tensor([[1.0], [-1.0]]), torch.zeros(2, 2), torch.ones(2, 1))
    value, _ = q.evaluate(torch.tensor([[0.5, -math.pi + 0.01]]))
    assert value.item() == pytest.approx(1.0, abs=1e-3)


def test_edge_cases_are_defined():
    q = LocalQuadraticQ(4, 5)
    value, grad = q.evaluate(torch.randn(7, 4))
    assert (value == 0).all() and (grad == 0).all()  # empty memory
    one = torch.ones(1, 4)
    q.add(one.expand(2, 4), torch.tensor([1, 1]), torch.ones(2, 1), torch.zeros(2, 4), torch.ones(2, 1))  # duplicates
    value, grad = q.evaluate(torch.randn(7, 4))
    assert torch.isfinite(value).all() and torch.isfinite(grad).all()
    assert value[:, 1].sub(1).abs().max() < 0.2 and (value[:, [0, 2, 3, 4]] == 0).all()
    assert value.shape == (7, 5) and grad.shape == (7, 5, 4)
    assert q.evaluate(torch.randn(2, 3, 4))[1].shape == (2, 3, 5, 4)


def test_set_targets_and_state_dict_round_trip():
    f, grad = random_quadratic()
    points = torch.randn(30, 4)
    actions = torch.nn.functional.one_hot(torch.arange(30) % 5, 5)
    q = LocalQuadraticQ(4, 5)
    q.add(points, actions, f(points)[:, None], grad(points), torch.ones(30, 1))
    queries = torch.randn(6, 4)
    before = q.evaluate(queries)
    q.set_targets(-f(points)[:, None], -grad(points), torch.ones(30, 1))
    flipped = q.evaluate(queries)
    torch.testing.assert_close(flipped[0], -before[0], atol=1e-4, rtol=1e-4)
    other = LocalQuadraticQ(4, 5)
    other.load_state_dict(q.state_dict())
    torch.testing.assert_close(other.evaluate(queries)[0], flipped[0])
    assert other.counts().tolist() == [6] * 5
    # the gathered table follows the memory when its buffers are assigned, not only set_targets
    q.values, q.slopes = f(points), grad(points)
    torch.testing.assert_close(q.evaluate(queries)[0], before[0])


def test_as_value_network_of_the_estimator_uses_its_own_gradients():
    f, grad = random_quadratic()
    q = LocalQuadraticQ(4, 5)
    points = torch.randn(50, 4)
    q.add(points, torch.arange(50) % 5, f(points)[:, None], grad(points), torch.ones(50, 1))
    T = 5
    done = torch.zeros(T, 1, dtype=torch.bool)
    done[-1] = True
    states = torch.randn(T + 1, 4)  # one trajectory s_0 .. s_T
    td = TensorDict(
        {
            "observation": states[:-1],
            keys.MODEL_JACOBIAN: torch.randn(T, 4, 4),
            keys.REWARD_GRADIENT: torch.randn(T, 4),
            "next": {"observation": states[1:], "reward": torch.randn(T, 1), "done": done, "terminated": done},
        },
        batch_size=[T],
    )
    TDLambdaSlopeEstimator(gamma=0.8, lmbda=0.7, value_network=q.as_value_network())(td)
    value, gradient = q.evaluate(td["next", "observation"])
    best = value.argmax(-1)
    g = gradient[torch.arange(T), best]
    expected = F.td_lambda_slope_estimate(0.8, 0.7, g, td[keys.REWARD_GRADIENT], td[keys.MODEL_JACOBIAN], done, done)
    torch.testing.assert_close(td[keys.SLOPE_TARGET], expected)
    policy = q.greedy_policy()
    out = policy(TensorDict(observation=td["next", "observation"], batch_size=[T]))
    assert (out["action"].argmax(-1) == best).all()


def test_bad_input():
    with pytest.raises(ValueError, match="neighbours"):
        LocalQuadraticQ(4, 5, neighbours=4, inductive_neighbours=3)
    with pytest.raises(ValueError, match="ridge"):
        LocalQuadraticQ(4, 5, ridge=0.0)
    with pytest.raises(ValueError, match="feature_scale"):
        LocalQuadraticQ(4, 5, feature_scale=torch.tensor([1.0, -1.0, 1.0, 1.0]))
    q = LocalQuadraticQ(4, 5)
    with pytest.raises(ValueError, match="slope_target"):
        q.add(
            torch.zeros(3, 4), torch.zeros(3, dtype=torch.long), torch.zeros(3, 1), torch.zeros(3, 3), torch.ones(3, 1)
        )
    with pytest.raises(ValueError, match="observation has NaN"):
        q.evaluate(torch.full((2, 4), float("nan")))
    with pytest.raises(ValueError, match="value_target"):
        q.set_targets(torch.zeros(5, 1), torch.zeros(5, 4), torch.zeros(5, 1))


def test_an_empty_batch_of_queries_gives_empty_values_and_gradients():
    q = LocalQuadraticQ(4, 5, angle_dims=(1, 3))
    for _ in range(2):  # empty memory, then a filled one
        value, grad = q.evaluate(torch.zeros(0, 4))
        assert value.shape == (0, 5) and grad.shape == (0, 5, 4)
        q.add(torch.randn(10, 4), torch.arange(10) % 5, torch.randn(10, 1), torch.randn(10, 4), torch.ones(10, 1))


def test_kd_tree_neighbours_equal_brute_force_with_angles_wrapped():
    gen = torch.Generator().manual_seed(0)
    low, span = torch.tensor([0.0, -math.pi, 0.0, -math.pi]), torch.tensor([2.0, 2 * math.pi, 2.0, 2 * math.pi])
    q = LocalQuadraticQ(4, 5, inductive_neighbours=9, angle_dims=(1, 3), feature_scale=torch.tensor([0.3, 1, 0.3, 1]))
    points = torch.rand(3000, 4, generator=gen) * span + low
    q.add(
        points,
        torch.randint(5, (3000,), generator=gen),
        torch.zeros(3000, 1),
        torch.zeros(3000, 4),
        torch.ones(3000, 1),
    )
    queries = torch.rand(500, 4, generator=gen) * span + low
    queries[:50, 1] = math.pi - 1e-3  # next to the cut: neighbours on both sides of it
    kd = q._neighbours(q._search_coordinates(queries))
    assert torch.equal(kd, q._brute_force_neighbours(queries))
    assert torch.equal(kd, q._neighbours(q._search_coordinates(queries), periodic=True))  # cKDTree's boxsize
    assert (kd >= 0).all()
    index = q._index()[0]
    assert index._asked == 500 and index._short == 0  # dense: the copies answered every query themselves
    # one action with fewer instances than k: the rest is -1, as brute force says
    few = LocalQuadraticQ(2, 2, inductive_neighbours=4)
    few.add(torch.randn(3, 2), torch.tensor([0, 0, 1]), torch.zeros(3, 1), torch.zeros(3, 2), torch.ones(3, 1))
    x = torch.randn(7, 2)
    assert torch.equal(few._neighbours(few._search_coordinates(x)), few._brute_force_neighbours(x))


def test_sparse_memories_fall_back_to_the_periodic_search_with_the_same_answer():
    """Where the k-th neighbour lies beyond half a period, a farther copy of an instance could be
    among the k found: those queries go to the periodic tree, and once most do, all of them."""
    gen = torch.Generator().manual_seed(3)
    low, span = torch.tensor([0.0, -math.pi, 0.0, -math.pi]), torch.tensor([2.0, 2 * math.pi, 2.0, 2 * math.pi])
    q = LocalQuadraticQ(4, 1, inductive_neighbours=20, angle_dims=(1, 3), feature_scale=torch.tensor([0.3, 1, 0.3, 1]))
    points = torch.rand(200, 4, generator=gen) * span + low
    q.add(points, torch.zeros(200, dtype=torch.long), torch.zeros(200, 1), torch.zeros(200, 4), torch.ones(200, 1))
    near = points[:40] + 1e-3  # next to stored instances: the copies answer
    far = torch.rand(60, 4, generator=gen) * span + low
    far[:, 0] += 6.0  # far outside the data along a distance: the 20th neighbour is beyond half a period
    queries = torch.cat([near, far])
    index = q._index()[0]
    kd = q._neighbours(q._search_coordinates(queries))
    assert 0 < index._short < index._asked == 100  # some queries fell back, not all
    assert torch.equal(kd, q._brute_force_neighbours(queries))
    assert 2 * index._short > index._asked  # most fell back: the periodic tree now answers alone ...
    again = q._neighbours(q._search_coordinates(queries))
    assert index._asked == 100 and torch.equal(again, kd)  # ... with the same answer
    q.add(points[:1], torch.zeros(1, dtype=torch.long), torch.zeros(1, 1), torch.zeros(1, 4), torch.ones(1, 1))
    assert q._index()[0]._asked == 0  # a changed memory gets a fresh index, copies first


def test_untrusted_fits_stay_within_their_neighbours_values():
    gen = torch.Generator().manual_seed(9)
    points, values = torch.randn(60, 4, generator=gen), torch.randn(60, 1, generator=gen)
    queries = torch.randn(200, 4, generator=gen) * 2  # many outside the data: extrapolation
    for weight in (0.0, 1.0):
        kw = dict(neighbours=3, inductive_neighbours=5, ridge=1e-3)
        fits = {}
        for bounded in (True, False):
            q = LocalQuadraticQ(4, 1, bounded=bounded, **kw)
            q.add(points, torch.zeros(60, dtype=torch.long), values, torch.randn(60, 4, generator=gen.manual_seed(1)),
                  torch.full((60, 1), weight))  # fmt: skip
            fits[bounded] = q.evaluate(queries)
        if weight == 0.0:  # values only: an averager
            near = LocalQuadraticQ(4, 1, **kw)
            near.add(points, torch.zeros(60, dtype=torch.long), values, torch.zeros(60, 4), torch.zeros(60, 1))
            idx = near._neighbours(near._search_coordinates(queries))[:, 0]
            low, high = values[idx, 0].amin(-1), values[idx, 0].amax(-1)
            value, grad = fits[True]
            assert ((value[:, 0] >= low - 1e-5) & (value[:, 0] <= high + 1e-5)).all()
            unbounded = fits[False][0][:, 0]
            assert ((unbounded < low) | (unbounded > high)).any(), "the unbounded fit should extrapolate here"
            outside = (unbounded < low - 1e-4) | (unbounded > high + 1e-4)
            assert (grad[outside] == 0).all()  # a clamped value is flat: its gradient says so
        else:  # fully trusted slopes: the bound does not apply
            torch.testing.assert_close(fits[True][0], fits[False][0])
            torch.testing.assert_close(fits[True][1], fits[False][1])


def fitted_td_peak(data, k: int, bounded: bool, sweeps: int = 50, stop_above: float = math.inf) -> float:
    """Fitted TD(0) on ``data`` with a values-only LocalQuadraticQ: the largest |Q| over ``sweeps``."""
    obs, action = data["observation"], data["action"]
    nxt, reward, live = data["next", "observation"], data["next", "reward"], ~data["next", "terminated"]
    q = LocalQuadraticQ(4, 5, neighbours=3, inductive_neighbours=k, ridge=1e-2, angle_dims=(1, 3),
                        feature_scale=torch.tensor([0.3, 1.0, 0.3, 1.0]), bounded=bounded)  # fmt: skip
    q.add(obs, action, torch.zeros(len(obs), 1), torch.zeros(len(obs), 4), torch.zeros(len(obs), 1))
    peak = 0.0
    for _ in range(sweeps):
        target = reward + 0.8 * live * q.evaluate(nxt)[0].amax(-1, keepdim=True)
        q.set_targets(target, torch.zeros(len(obs), 4), torch.zeros(len(obs), 1))
        peak = max(peak, target.abs().max().item())
        if not peak <= stop_above:
            break
    return peak


@pytest.fixture(scope="module")
def task_transitions():
    from envs.transitions import collect_transitions

    return collect_transitions(60, seed=3)  # the task's own transitions: ±1 rewards, true |Q| <= 1


@pytest.mark.parametrize("k", [3, 5, 9])
def test_fitted_td_values_only_stays_within_the_rewards(task_transitions, k):
    assert fitted_td_peak(task_transitions, k, bounded=True) <= 1.0 + 1e-5


def test_fitted_td_values_only_unbounded_runs_away(task_transitions):
    # what the bound prevents (and what the previous learner did): a local regression extrapolates
    assert fitted_td_peak(task_transitions, 3, bounded=False, stop_above=2.0) > 2.0


# ------------------------------------------------------------- the training step, in the library


def explained_episodes(n=3, T=5, seed=0):
    """``n`` terminal episodes back to back, each a trajectory, with explanations and weights."""
    gen = torch.Generator().manual_seed(seed)
    parts = []
    for e in range(n):
        states = torch.randn(T + 1, 4, generator=gen)
        done = torch.zeros(T, 1, dtype=torch.bool)
        done[-1] = True
        parts.append(
            TensorDict(
                {
                    "observation": states[:-1],
                    "action": torch.nn.functional.one_hot(torch.randint(3, (T,), generator=gen), 3),
                    keys.MODEL_JACOBIAN: torch.randn(T, 4, 4, generator=gen) * 0.3,
                    keys.REWARD_GRADIENT: torch.randn(T, 4, generator=gen),
                    keys.SLOPE_WEIGHT: torch.rand(T, 1, generator=gen),
                    keys.TRAJ_IDS: torch.full((T,), e),
                    "next": {"observation": states[1:], "reward": torch.randn(T, 1, generator=gen), "done": done,
                             "terminated": done},
                },
                [T],
            )
        )  # fmt: skip
    return torch.cat(parts)


def test_the_replay_step_trains_the_paper_learner_from_the_library_alone():
    from ebnn_rl import LocalQuadraticReplay

    episodes = explained_episodes()
    q = LocalQuadraticQ(4, 3, neighbours=3, inductive_neighbours=5)
    replay = LocalQuadraticReplay(q, gamma=0.8, lmbda=0.7)
    for stored in (5, 10, 15):  # episodes arrive one by one; every stored transition is replayed
        out = replay(episodes[:stored].clone(), sweeps=2)
        torch.testing.assert_close(q.states, episodes["observation"][:stored])
        # the memory holds the targets of the last sweep: those of the Q fitted by the sweep before
        torch.testing.assert_close(q.values, out[keys.VALUE_TARGET].squeeze(-1))
        torch.testing.assert_close(q.slopes, out[keys.SLOPE_TARGET])
        torch.testing.assert_close(q.weights, episodes[keys.SLOPE_WEIGHT][:stored].squeeze(-1))
    # one more sweep by hand: the estimator under the current Q, then the memory re-targeted
    want = TDLambdaSlopeEstimator(gamma=0.8, lmbda=0.7, value_network=q.as_value_network())(episodes.clone())
    replay(episodes.clone())
    torch.testing.assert_close(q.values, want[keys.VALUE_TARGET].squeeze(-1))
    torch.testing.assert_close(q.action_values(episodes["observation"]), q.evaluate(episodes["observation"])[0])
    with pytest.raises(ValueError, match="not the first 15"):
        replay(episodes[5:].clone())  # another order: refused, not silently re-targeted
    with pytest.raises(TypeError, match="LocalQuadraticQ"):
        LocalQuadraticReplay(torch.nn.Linear(4, 3))


# ------------------------------------------------------------------ kept fits (the fit cache)


@pytest.fixture
def batched_fits(monkeypatch):
    """Every batch through the batched torch fits and their cache (small ones skip both by default)."""
    monkeypatch.setattr(_small_fit, "SMALL_BATCH", 0)


_BOX_LOW, _BOX_SPAN = torch.tensor([0.0, -3.14, 0.0, -3.14]), torch.tensor([2.0, 6.28, 2.0, 6.28])
_TASK_Q = {"angle_dims": (1, 3), "feature_scale": torch.tensor([0.3, 1.0, 0.3, 1.0])}  # the task's metric


def _task_states(n, gen):
    return torch.rand(n, 4, generator=gen) * _BOX_SPAN + _BOX_LOW


def _task_memory(n, gen, **kwargs):
    q = LocalQuadraticQ(4, 5, **_TASK_Q, **kwargs)
    q.add(_task_states(n, gen), torch.arange(n) % 5, torch.randn(n, 1, generator=gen),
          torch.randn(n, 4, generator=gen), torch.rand(n, 1, generator=gen))  # fmt: skip
    return q


def _fresh(q):
    """The same memory with nothing kept: every fit solved anew."""
    other = LocalQuadraticQ(4, 5, **_TASK_Q, cache_size=0)
    other.load_state_dict(q.state_dict())
    return other


def _assert_same_as_fresh(q, queries):
    value, grad = q.evaluate(queries)
    fresh_value, fresh_grad = _fresh(q).evaluate(queries)
    assert torch.equal(value, fresh_value) and torch.equal(grad, fresh_grad)


@pytest.mark.usefixtures("batched_fits")
def test_kept_fits_equal_fresh_ones_as_replay_grows_and_retargets_the_memory():
    """Replay's pattern (new instances, every target rewritten, a few slope weights changed, the
    same states queried again): bitwise the values and gradients of fits solved anew, while most
    fits are reused. Without either staleness rule the values differ (checked by hand: by up to
    3.8 without the rule for new instances, 3.2 without the one for changed slope weights)."""
    gen = torch.Generator().manual_seed(0)
    q = _task_memory(300, gen)
    queries = _task_states(400, gen)
    q.evaluate(queries)
    reused = []
    for _ in range(6):
        q.add(_task_states(7, gen), torch.randint(5, (7,), generator=gen), torch.randn(7, 1, generator=gen),
              torch.randn(7, 4, generator=gen), torch.rand(7, 1, generator=gen))  # fmt: skip
        weights = q.weights.clone()[:, None]
        changed = torch.rand(len(q), generator=gen) < 0.02
        weights[changed] = torch.rand(int(changed.sum()), 1, generator=gen)
        q.set_targets(torch.randn(len(q), 1, generator=gen), torch.randn(len(q), 4, generator=gen), weights)
        reused.append(q._cache.valid[: len(q._cache)].float().mean().item())  # fits still valid before the query
        ask = torch.cat([queries[torch.randperm(400, generator=gen)[:250]], _task_states(30, gen)])
        _assert_same_as_fresh(q, ask)
    assert min(reused) > 0.5  # most fits survive an episode's new instances


@pytest.mark.usefixtures("batched_fits")
def test_kept_fits_are_dropped_when_the_memory_is_replaced_moved_or_loaded():
    gen = torch.Generator().manual_seed(1)
    q = _task_memory(200, gen)
    queries = _task_states(50, gen)
    q.evaluate(queries)
    q.weights = torch.rand(len(q), generator=gen)  # assigned: a new tensor
    _assert_same_as_fresh(q, queries)
    q.weights.mul_(0.5)  # changed in place
    _assert_same_as_fresh(q, queries)
    q.states = q.states + 0.05
    _assert_same_as_fresh(q, queries)
    q.load_state_dict(_task_memory(200, gen).state_dict())
    _assert_same_as_fresh(q, queries)
    q.clear()
    q.add(_task_states(40, gen), torch.arange(40) % 5, torch.randn(40, 1, generator=gen),
          torch.randn(40, 4, generator=gen), torch.rand(40, 1, generator=gen))  # fmt: skip
    _assert_same_as_fresh(q, queries)


@pytest.mark.usefixtures("batched_fits")
@pytest.mark.parametrize("cache_size", [0, 7, 40])
def test_a_full_or_absent_cache_gives_the_same_fits(cache_size):
    gen = torch.Generator().manual_seed(2)
    q = _task_memory(100, gen, cache_size=cache_size)
    for batch in (5, 12, 3, 30, 5):  # some batches larger than the cache, some that overflow it
        queries = _task_states(batch, gen)
        _assert_same_as_fresh(q, torch.cat([queries, queries[:2]]))  # repeated rows in a batch too
    assert len(q._cache) <= cache_size


@pytest.mark.usefixtures("batched_fits")
@pytest.mark.parametrize("cache_size", [10, 12])
def test_kept_and_new_queries_together_beyond_or_within_the_room(cache_size):
    """6 kept queries asked again with 5 new ones: 11 distinct, more than 10 rows (solved and not
    kept) or within 12 (the 6 kept ones, asked for last, stay while older rows make room)."""
    gen = torch.Generator().manual_seed(4)
    q = _task_memory(100, gen, cache_size=cache_size)
    first = _task_states(8, gen)
    q.evaluate(first)
    q.evaluate(_task_states(3, gen))  # older rows to make room from
    _assert_same_as_fresh(q, torch.cat([first[:6], _task_states(5, gen)]))
    assert len(q._cache) <= cache_size


@pytest.mark.usefixtures("batched_fits")
def test_a_full_cache_takes_over_the_least_recently_asked_slots_in_place():
    """New queries take the slots of the least recently asked ones; every other kept fit stays
    in its slot (the cache once compacted all of them for each new query: 25 ms per fresh
    observation once 8,192 were kept, 4x a whole training run's time), and all give fresh fits."""
    gen = torch.Generator().manual_seed(5)
    q = _task_memory(100, gen, cache_size=6)
    a, b, new = _task_states(3, gen), _task_states(3, gen), _task_states(2, gen)
    q.evaluate(a)
    q.evaluate(b)  # full
    q.evaluate(a[:1])  # a[0] asked for after b: a[1] and a[2] are the least recent
    before = dict(q._cache.slots)
    _assert_same_as_fresh(q, torch.cat([new, a[:1]]))

    def key(rows):
        return [row.tobytes() for row in rows.numpy()]

    stay = key(a[:1]) + key(b)
    assert set(q._cache.slots) == set(stay + key(new))
    assert all(q._cache.slots[k] == before[k] for k in stay)
    assert sorted(q._cache.slots[k] for k in key(new)) == sorted(before[k] for k in key(a[1:]))
    _assert_same_as_fresh(q, torch.cat([a[:1], b, new]))  # the fits in the taken-over slots are the new ones'


def test_bad_cache_size():
    with pytest.raises(ValueError, match="cache_size"):
        LocalQuadraticQ(4, 5, cache_size=-1)


@pytest.mark.usefixtures("batched_fits")
@pytest.mark.parametrize("many, chunk", [(5, 2), (4096, 3)])
def test_many_new_instances_at_once_and_chunked_staleness_tests(monkeypatch, many, chunk):
    """More new instances than ``_MANY_NEW`` empty the kept fits; fewer are tested ``_CHUNK`` at a time."""
    from ebnn_rl import _fit_cache

    monkeypatch.setattr(_fit_cache, "_MANY_NEW", many)
    monkeypatch.setattr(_fit_cache, "_CHUNK", chunk)
    gen = torch.Generator().manual_seed(3)
    q = _task_memory(150, gen)
    queries = _task_states(60, gen)
    q.evaluate(queries)
    q.add(_task_states(7, gen), torch.arange(7) % 5, torch.randn(7, 1, generator=gen),
          torch.randn(7, 4, generator=gen), torch.rand(7, 1, generator=gen))  # fmt: skip
    assert (len(q._cache) == 0) == (7 > many)
    _assert_same_as_fresh(q, queries)


# ------------------------------------------------------------------ small batches (numpy)


@pytest.mark.parametrize("bounded", [True, False])
@pytest.mark.parametrize("brute_force", [True, False])
def test_small_batches_give_the_batched_fits_values(monkeypatch, bounded, brute_force):
    """A few queries at once (acting) are fitted in numpy, their neighbours from every distance
    or (a memory too large for that) the KD-trees: the batched torch fits' values and gradients to
    rounding, on instances, across the ±π cut, for an action with fewer than ``k`` instances and
    one with none, among duplicate instances."""
    if not brute_force:
        monkeypatch.setattr(_small_fit, "BRUTE_FORCE", 0)
    gen = torch.Generator().manual_seed(6)
    q = LocalQuadraticQ(4, 5, **_TASK_Q, inductive_neighbours=9, bounded=bounded, cache_size=0).double()
    n = 60
    states = _task_states(n, gen).double()
    actions = torch.randint(0, 3, (n,), generator=gen)
    actions[:4] = 3  # 4 < k instances of action 3, none of action 4
    targets = [torch.randn(n, 1, generator=gen), torch.randn(n, 4, generator=gen), torch.rand(n, 1, generator=gen)]
    for t in (states, actions, *targets):  # duplicates: whichever of them a search takes first, the same fit
        t[10:13] = t[9]
    q.add(states, actions, *(t.double() for t in targets))
    near_cut = torch.tensor([[0.5, math.pi - 1e-3, 1.0, -math.pi + 1e-3], [1.5, -math.pi + 1e-4, 0.2, math.pi]])
    queries = torch.cat([_task_states(10, gen).double(), states[[5, 9, 40]], near_cut.double()])
    value, grad = q.evaluate(queries)
    assert (q._grouped[1] is not None) == brute_force  # the small path ran, with the search asked for
    monkeypatch.setattr(_small_fit, "SMALL_BATCH", 0)
    batched_value, batched_grad = q.evaluate(queries)
    torch.testing.assert_close(value, batched_value, rtol=1e-9, atol=1e-9)
    torch.testing.assert_close(grad, batched_grad, rtol=1e-9, atol=1e-9)
    assert (value[:, 4] == 0).all() and (value[:, 3] != 0).all()  # no instances: 0; fewer than k: fitted


@pytest.mark.parametrize("brute_force", [True, False])
@pytest.mark.parametrize("n_queries", [1, 40])
def test_a_filled_memory_refuses_nan_and_inf_queries_on_either_path(monkeypatch, brute_force, n_queries):
    """The small batches (numpy, ``n <= SMALL_BATCH``) and the batched fits refuse a NaN or inf
    query alike, with brute-force neighbours or the KD-trees' (no NaN distance picks a neighbour)."""
    if not brute_force:
        monkeypatch.setattr(_small_fit, "BRUTE_FORCE", 0)
    gen = torch.Generator().manual_seed(3)
    q = LocalQuadraticQ(4, 5, **_TASK_Q)
    q.add(_task_states(50, gen), torch.arange(50) % 5, torch.randn(50, 1, generator=gen),
          torch.randn(50, 4, generator=gen), torch.rand(50, 1, generator=gen))  # fmt: skip
    for bad in (float("nan"), float("inf")):
        query = _task_states(n_queries, gen)
        query[-1, 2] = bad
        with pytest.raises(ValueError, match="observation has NaN or inf"):
            q.evaluate(query)


# --------------------------------------------------------------------------------- curvature


def curved_memory_of(points, f, grad, hessian, weight=1.0, curvature_weight=1.0, **kwargs):
    q = LocalQuadraticQ(points.shape[-1], 1, curvature=True, **kwargs)
    n = len(points)
    q.add(points, torch.zeros(n, dtype=torch.long), f(points)[:, None], grad(points), torch.full((n, 1), weight),
          hessian.expand(n, *hessian.shape), torch.full((n, 1), curvature_weight))  # fmt: skip
    return q


def _quadratic_hessian(d=4, seed=0):
    gen = torch.Generator().manual_seed(seed)
    A = torch.randn(d, d, generator=gen)
    return A + A.T


@pytest.mark.parametrize("scale", [1.0, (0.3, 1.0, 2.0, 0.5)])
def test_curvature_targets_recover_a_quadratic_anywhere_with_three_neighbours(scale):
    # where values and slopes of three points fix a quadratic only on their affine span (the test
    # above), the curvature targets fix the rest: exact off the span, its Hessian too, in any metric
    f, grad = random_quadratic()
    H = _quadratic_hessian()
    points = torch.randn(3, 4, generator=torch.Generator().manual_seed(1))
    q = curved_memory_of(points, f, grad, H, neighbours=3, inductive_neighbours=3, ridge=1e-9, linear_ridge=1e-12,
                         feature_scale=torch.tensor(scale))  # fmt: skip
    off = torch.randn(20, 4, generator=torch.Generator().manual_seed(3))
    value, gradient, hessian = q.evaluate_with_curvature(off)
    torch.testing.assert_close(value[:, 0], f(off), atol=1e-3, rtol=1e-4)
    torch.testing.assert_close(gradient[:, 0], grad(off), atol=1e-3, rtol=1e-4)
    torch.testing.assert_close(hessian[:, 0], H.expand(20, 4, 4), atol=1e-3, rtol=1e-4)
    # the value network writes the Hessian for the estimator
    out = q.as_value_network()(TensorDict({"observation": off}, batch_size=[20]))
    torch.testing.assert_close(out[keys.ACTION_VALUE_HESSIAN], hessian)


def test_untrusted_curvature_is_the_slopes_only_fit():
    # curvature weight 0: the fit is the slopes-only one (the same neighbours, ridge and metric)
    gen = torch.Generator().manual_seed(8)
    states = torch.randn(60, 4, generator=gen)
    actions = torch.randint(0, 3, (60,), generator=gen)
    values, slopes, weights = torch.randn(60, 1, generator=gen), torch.randn(60, 4, generator=gen), torch.rand(60, 1)
    plain = LocalQuadraticQ(4, 3, inductive_neighbours=9)
    curved = LocalQuadraticQ(4, 3, inductive_neighbours=9, curvature=True)
    plain.add(states, actions, values, slopes, weights)
    curved.add(states, actions, values, slopes, weights, torch.randn(60, 4, 4, generator=gen), torch.zeros(60, 1))
    queries = torch.randn(25, 4, generator=gen)
    for got, want in zip(curved.evaluate(queries), plain.evaluate(queries)):
        torch.testing.assert_close(got, want, atol=1e-6, rtol=1e-6)
    assert curved.evaluate(queries[:1])[0].shape == (1, 3)  # a single query: the batched path, same shapes


def test_curvature_kept_fits_follow_new_curvature_weights():
    # re-targeting with new curvature weights invalidates the kept fits, as new slope weights do
    gen = torch.Generator().manual_seed(9)
    n = 50
    states, actions = torch.randn(n, 4, generator=gen), torch.randint(0, 2, (n,), generator=gen)
    args = [torch.randn(n, 1, generator=gen), torch.randn(n, 4, generator=gen), torch.ones(n, 1)]
    curv = torch.randn(n, 4, 4, generator=gen)
    curv = curv + curv.mT
    kept = LocalQuadraticQ(4, 2, curvature=True)
    fresh = LocalQuadraticQ(4, 2, curvature=True, cache_size=0)
    queries = torch.randn(30, 4, generator=gen)
    for q in (kept, fresh):
        q.add(states, actions, *args, curv, torch.zeros(n, 1))
        q.evaluate_with_curvature(queries)
        q.set_targets(*args, curv, torch.rand(n, 1, generator=torch.Generator().manual_seed(1)))
    for got, want in zip(kept.evaluate_with_curvature(queries), fresh.evaluate_with_curvature(queries)):
        torch.testing.assert_close(got, want)
    state = kept.state_dict()
    assert {"curvatures", "curvature_weights"} <= set(state)
    loaded = LocalQuadraticQ(4, 2, curvature=True)
    loaded.load_state_dict(state)
    torch.testing.assert_close(loaded.evaluate_with_curvature(queries)[2], fresh.evaluate_with_curvature(queries)[2])


def test_curvature_bad_input():
    plain, curved = LocalQuadraticQ(2, 1), LocalQuadraticQ(2, 1, curvature=True)
    base = (torch.zeros(3, 2), torch.zeros(3, dtype=torch.long), torch.zeros(3, 1), torch.zeros(3, 2), torch.ones(3, 1))
    with pytest.raises(ValueError, match="without curvature=True"):
        plain.add(*base, torch.zeros(3, 2, 2), torch.ones(3, 1))
    with pytest.raises(ValueError, match="needs curvature_target"):
        curved.add(*base)
    with pytest.raises(ValueError, match=r"curvature_target must have shape \(3, 2, 2\)"):
        curved.add(*base, torch.zeros(3, 2), torch.ones(3, 1))
    with pytest.raises(ValueError, match="curvature_weight must be non-negative"):
        curved.add(*base, torch.zeros(3, 2, 2), -torch.ones(3, 1))
    with pytest.raises(ValueError, match="curvature_target has NaN"):
        curved.add(*base, torch.full((3, 2, 2), math.nan), torch.ones(3, 1))
    with pytest.raises(RuntimeError, match="curvature=True"):
        plain.evaluate_with_curvature(torch.zeros(1, 2))
    assert curved.evaluate_with_curvature(torch.zeros(4, 2))[2].shape == (4, 1, 2, 2)  # empty memory: zeros
