"""ActionModels: batched forward, bearings, fit / evaluate, save / load, and the Fig. 3c recipe."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from _jacobians import assert_second_derivatives_like_autograd
from omegaconf import OmegaConf
from tensordict import TensorDict

from ebnn_rl.functional import wrap_angle
from ebnn_rl.models import ActionModels, explanation_size, select_prior
from envs.navigation import Arena, task_config
from envs.transitions import collect_transitions
from recipes.theories import load_theory, theory_path, train_theories, write_fig3c

ANGLES = (1, 3)


@pytest.fixture(scope="module")
def data():
    return collect_transitions(400, seed=0), collect_transitions(400, seed=0, stream="held_out")


@pytest.fixture(scope="module")
def trained(data):
    return ActionModels(4, 5, 12, angle_dims=ANGLES).fit(data[0], steps=1500, seed=0)


def random_models(seed=0, hidden=12) -> ActionModels:
    """Untrained models with non-trivial normalisers and biases."""
    torch.manual_seed(seed)
    models = ActionModels(4, 5, hidden, angle_dims=ANGLES)
    with torch.no_grad():
        for buf in (models.in_mean, models.out_mean):
            buf.normal_()
        for buf in (models.in_std, models.out_std):
            buf.uniform_(0.5, 2.0)
        for b in models.biases:
            b.normal_()
    return models


def separate_mlp(models: ActionModels, a: int, observation: torch.Tensor):
    """Action ``a``'s network written out as a plain torch MLP on its own weights."""
    x = (models.encode(observation) - models.in_mean[a]) / models.in_std[a]
    layers = list(zip(models.weights, models.biases))
    for i, (w, b) in enumerate(layers):
        x = x @ w[a] + b[a]
        if i < len(layers) - 1:
            x = torch.tanh(x)
    out = x * models.out_std[a] + models.out_mean[a]
    nxt = observation + out[..., :4]
    nxt[..., list(ANGLES)] = wrap_angle(nxt[..., list(ANGLES)])
    return nxt, out[..., 4:]


@pytest.mark.parametrize("hidden", [12, (8, 6)])
def test_batched_forward_equals_per_action_loop(hidden):
    models = random_models(hidden=hidden)
    obs = torch.randn(64, 4)
    action = torch.randint(5, (64,))
    nxt, rew = models(obs, action)
    for a in range(5):
        sel = action == a
        ref_nxt, ref_rew = separate_mlp(models, a, obs[sel])
        torch.testing.assert_close(nxt[sel], ref_nxt)
        torch.testing.assert_close(rew[sel], ref_rew)
    # one-hot actions and extra batch dims give the same answer
    one_hot = torch.nn.functional.one_hot(action, 5)
    torch.testing.assert_close(models(obs, one_hot)[0], nxt)
    torch.testing.assert_close(models(obs.reshape(8, 8, 4), action.reshape(8, 8))[0], nxt.reshape(8, 8, 4))


def test_input_is_continuous_across_the_bearing_cut():
    models = random_models()
    obs = torch.tensor([[0.5, math.pi - 1e-6, 0.4, 0.1], [0.5, -math.pi + 1e-6, 0.4, 0.1]])
    nxt, rew = models(obs, torch.tensor([2, 2]))
    torch.testing.assert_close(rew[0], rew[1], atol=1e-4, rtol=0)
    # predicted bearings are wrapped and agree modulo 2π
    assert (nxt[:, ANGLES].abs() <= math.pi).all()
    torch.testing.assert_close(wrap_angle(nxt[0] - nxt[1]), torch.zeros(4), atol=1e-4, rtol=0)


def test_differentiable_in_the_state_including_near_the_cut():
    models = random_models()
    obs = torch.tensor([[0.5, 3.1, 0.4, -3.1], [0.3, 0.2, 0.9, 1.0]], dtype=torch.float64)
    models = models.double()
    for a in range(5):
        act = torch.tensor([a, a])

        def f(s, act=act):
            nxt, rew = models(s, act)
            return torch.cat([nxt, rew], -1)

        assert torch.autograd.gradcheck(f, (obs.clone().requires_grad_(),))


def test_increments_wrap():
    models = ActionModels(4, 5, angle_dims=ANGLES)
    s = torch.tensor([[1.0, 3.0, 1.0, -3.0]])
    s_next = torch.tensor([[1.1, -3.0, 1.0, 3.0]])
    delta = models.increments(s, s_next)
    torch.testing.assert_close(delta, torch.tensor([[0.1, 2 * math.pi - 6.0, 0.0, 6.0 - 2 * math.pi]]))


def test_fit_lowers_held_out_error(data, trained):
    untrained = ActionModels(4, 5, 12, angle_dims=ANGLES)
    untrained.set_normalisation(*_tensors(data[0]))
    before, after = untrained.evaluate(data[1]), trained.evaluate(data[1])
    assert after["state"] < 0.2 * before["state"]
    assert after["reward"] < before["reward"]
    assert trained.metadata["examples_per_action"] == 400


def test_fit_is_seeded(data):
    a = ActionModels(4, 5, angle_dims=ANGLES).fit(data[0][:100], steps=50, seed=3)
    b = ActionModels(4, 5, angle_dims=ANGLES).fit(data[0][:100], steps=50, seed=3)
    for pa, pb in zip(a.parameters(), b.parameters()):
        torch.testing.assert_close(pa, pb, rtol=0, atol=0)


@pytest.mark.parametrize("hidden", [12, (8, 6)])
def test_renormalise_keeps_every_prediction_and_jacobian(data, hidden):
    models = random_models(seed=1, hidden=hidden)
    obs, act = data[1]["observation"][:300], data[1]["action"][:300]
    before = models.explain(obs, act)
    train = data[0]
    models.renormalise(train["observation"], train["action"], train["next", "observation"], train["next", "reward"])
    for x, y in zip(before, models.explain(obs, act)):
        torch.testing.assert_close(x, y, atol=2e-5, rtol=1e-5)
    # the scales are now the data's (a reward head trained on zeros would have kept the 1e-2 floor)
    assert models.out_std[:, -1].min() > 0.1


def test_a_warm_started_fit_continues_from_the_current_function(data, trained):
    copy = ActionModels(4, 5, 12, angle_dims=ANGLES)
    copy.load_state_dict(trained.state_dict())
    before = copy.evaluate(data[1])
    copy.fit(data[0][:500], steps=1, lr=1e-6, warm_start=True)  # one tiny step: the function barely moves
    after = copy.evaluate(data[1])
    assert after["state"] == pytest.approx(before["state"], rel=1e-3)
    fresh = ActionModels(4, 5, 12, angle_dims=ANGLES).fit(data[0][:500], steps=1, lr=1e-6)  # from scratch
    assert fresh.evaluate(data[1])["state"] > 10 * before["state"]


def test_save_load_round_trip(tmp_path, trained, data):
    trained.metadata["task"] = task_config()
    path = tmp_path / "theory.pt"
    trained.save(path)
    loaded = ActionModels.load(path, obs_dim=4, num_actions=5, task=task_config())
    obs, act = data[1]["observation"], data[1]["action"]
    for x, y in zip(trained(obs, act), loaded(obs, act)):
        torch.testing.assert_close(x, y, rtol=0, atol=0)
    assert loaded.metadata["examples_per_action"] == 400
    assert not list(tmp_path.glob(".tmp-*"))  # atomic write leaves no temporary file


def test_load_refuses_mismatches(tmp_path, trained):
    trained.metadata["task"] = task_config()
    path = tmp_path / "theory.pt"
    trained.save(path)
    with pytest.raises(ValueError, match=r"obs_dim=4.*obs_dim=6"):
        ActionModels.load(path, obs_dim=6)
    with pytest.raises(ValueError, match="num_actions"):
        ActionModels.load(path, num_actions=3)
    with pytest.raises(ValueError, match="task"):
        ActionModels.load(path, task=task_config(step_size=0.2))


def test_load_refuses_corrupt_and_foreign_files(tmp_path, trained):
    path = tmp_path / "theory.pt"
    trained.save(path)
    blob = path.read_bytes()
    truncated = tmp_path / "truncated.pt"
    truncated.write_bytes(blob[: len(blob) // 2])
    with pytest.raises(ValueError, match="corrupt or truncated"):
        ActionModels.load(truncated)
    garbage = tmp_path / "garbage.pt"
    garbage.write_bytes(b"not a checkpoint at all")
    with pytest.raises(ValueError, match="corrupt or truncated"):
        ActionModels.load(garbage)
    foreign = tmp_path / "foreign.pt"
    torch.save({"weights": torch.zeros(3)}, foreign)
    with pytest.raises(ValueError, match="not an ActionModels file"):
        ActionModels.load(foreign)
    with pytest.raises(FileNotFoundError):
        ActionModels.load(tmp_path / "missing.pt")


def test_bad_inputs(trained):
    with pytest.raises(ValueError, match="last dim 4"):
        trained(torch.zeros(3, 5), torch.zeros(3, dtype=torch.long))
    with pytest.raises(ValueError, match="action"):
        trained(torch.zeros(3, 4), torch.zeros(3, 4))
    with pytest.raises(ValueError, match=r"\[0, 5\)"):
        trained(torch.zeros(3, 4), torch.tensor([0, 1, 7]))
    with pytest.raises(ValueError, match="not one-hot"):
        trained(torch.zeros(2, 4), torch.tensor([[1, 1, 0, 0, 0], [0, 0, 0, 0, 0]]))
    with pytest.raises(KeyError, match="next"):
        trained.fit(TensorDict(observation=torch.zeros(5, 4), action=torch.zeros(5, dtype=torch.long), batch_size=[5]))
    with pytest.raises(ValueError, match="angle_dims"):
        ActionModels(4, 5, angle_dims=(4,))


def test_explain_matches_autograd(trained, data):
    obs, act = data[1]["observation"][:50], data[1]["action"][:50]
    nxt, rew, jac, rho = trained.explain(obs, act)
    ref_nxt, ref_rew = trained(obs, act)
    torch.testing.assert_close(nxt, ref_nxt)
    torch.testing.assert_close(rew, ref_rew)
    for i in range(0, 50, 7):
        a = act[i : i + 1]
        full = torch.autograd.functional.jacobian(lambda s, a=a: torch.cat(trained(s, a), -1), obs[i : i + 1])
        full = full.reshape(5, 4)
        torch.testing.assert_close(jac[i], full[:4])
        torch.testing.assert_close(rho[i], full[4])


@pytest.mark.parametrize("hidden, angles", [(12, ANGLES), ((8, 6), ANGLES), (12, ())])
def test_closed_form_jacobian_matches_torch_func(hidden, angles):
    torch.manual_seed(0)
    models = ActionModels(4, 5, hidden, angle_dims=angles).double()
    with torch.no_grad():
        models.in_mean.normal_()
        models.out_std.uniform_(0.5, 2)
        for b in models.biases:
            b.normal_()
    obs = torch.randn(300, 4, dtype=torch.float64) * 2
    action = torch.randint(5, (300,))
    _, _, jac, rho = models.explain(obs, action)

    for a in range(5):  # per action, so the action is a constant under vmap
        sel, a_batch = action == a, torch.tensor([a])

        def single(s, a_batch=a_batch):
            nxt, rew = models(s.unsqueeze(0), a_batch)
            return torch.cat([nxt, rew], -1).squeeze(0)

        reference = torch.func.vmap(torch.func.jacrev(single))(obs[sel])  # [n_a, d + 1, d]
        torch.testing.assert_close(jac[sel], reference[:, :4])
        torch.testing.assert_close(rho[sel], reference[:, 4])


def test_reward_head_of_a_good_theory(trained):
    # Moves straight into the east wall, straight into the goal, and across open floor, predicted
    # by the module's 400-example theory (measured: -0.60, +0.21, -0.01)
    arena, models = Arena(), trained
    poses = np.array([[0.88, -0.5, 0.0], [0.42, 0.42, math.pi / 4], [-0.5, 0.6, 0.0]])
    obs = torch.tensor(arena.local_view(poses), dtype=torch.float32)
    _, reward = models(obs, torch.tensor([2, 2, 2]))
    wall, goal, floor = reward.squeeze(-1).tolist()
    assert wall < -0.4 and goal > 0.15 and abs(floor) < 0.05, (wall, goal, floor)


def test_three_size_recipe_errors_fall(tmp_path):
    cfg = OmegaConf.create(
        {"hidden": 12, "steps": 800, "batch_size": 128, "lr": 0.01, "priors": [1.0], "held_out_per_action": 300}
    )
    cfg.seed, cfg.dir = 0, str(tmp_path / "theories")
    rows = train_theories(cfg, {}, [5, 80, 1286])
    state, reward = [r["state_error"] for r in rows], [r["reward_error"] for r in rows]
    assert state[0] > state[1] > state[2] and reward[0] > reward[1] > reward[2], rows
    csv_path, png_path = write_fig3c(rows, tmp_path / "results")
    header = "examples_per_action,prior,state_error,reward_error,jacobian_deviation,reward_gradient_norm"
    assert csv_path.read_text().splitlines()[0] == header
    assert rows[2]["jacobian_deviation"] > 0.01 and rows[2]["reward_gradient_norm"] > 0.01
    assert png_path.stat().st_size > 10_000
    # reuse: the saved theory is loaded, not retrained
    assert theory_path(cfg, 80, {}).exists()
    other = cfg.copy()
    other.steps = 801
    assert theory_path(other, 80, {}) != theory_path(cfg, 80, {})  # another setting, another file
    assert load_theory(cfg, 80, {}).metadata["held_out_state_error"] == rows[1]["state_error"]


def _tensors(td):
    return td["observation"], td["action"], td["next", "observation"], td["next", "reward"]


def test_angle_encoding():
    from ebnn_rl.models import AngleEncoding

    enc = AngleEncoding(4, (3, 1))
    x = torch.tensor([[0.5, 0.3, 0.2, -1.0]])
    expected = torch.tensor([[0.5, math.cos(0.3), 0.2, math.cos(-1.0), math.sin(0.3), math.sin(-1.0)]])
    torch.testing.assert_close(enc(x), expected)
    assert enc.out_features == 6
    with pytest.raises(ValueError, match="angle_dims"):
        AngleEncoding(4, (4,))
    with pytest.raises(ValueError, match="last dim 4"):
        enc(torch.zeros(2, 3))


def test_explanation_size_of_no_theory_is_zero():
    models = ActionModels(4, 5, 12, angle_dims=ANGLES)
    data = collect_transitions(20, seed=0)
    with torch.no_grad():
        for w in models.weights:
            w.zero_()  # a constant increment and reward: J = I, ρ = 0
    assert explanation_size(models, data) == {"jacobian_deviation": 0.0, "reward_gradient_norm": 0.0}
    models.reset_parameters()
    size = explanation_size(models, data)
    assert size["jacobian_deviation"] > 0.01 and size["reward_gradient_norm"] > 0.001


def test_prior_is_chosen_by_cross_validation_on_the_training_examples_alone():
    settings = dict(folds=3, steps=300, batch_size=64, hidden=12, lr=0.01, seed=0, angle_dims=ANGLES)
    data = collect_transitions(30, seed=0)
    prior, scores = select_prior(data, [0.01, 100.0], **settings)
    assert set(scores) == {"0.01", "100.0"}
    assert prior == 0.01 and scores["0.01"] < scores["100.0"]  # a prior that flattens the model loses
    assert select_prior(data, [3.0], **settings) == (3.0, {})  # one prior: nothing to choose
    with pytest.raises(ValueError, match="whole starts of 5 actions"):
        select_prior(data[:-1], [0.01, 100.0], **settings)


def test_the_smallest_theory_is_a_model_not_a_constant():
    """The prior per size keeps a 5-example theory from being shrunk to J = I (no theory)."""
    data = collect_transitions(5, seed=0)
    prior, _ = select_prior(
        data, [0.01, 0.1, 1.0, 3.0], folds=5, steps=500, batch_size=128, hidden=12, lr=0.01, seed=0, angle_dims=ANGLES
    )
    models = ActionModels(4, 5, 12, angle_dims=ANGLES).fit(data, steps=1000, prior=prior)
    assert explanation_size(models, collect_transitions(100, seed=1))["jacobian_deviation"] > 0.05


@pytest.mark.parametrize("hidden", [12, (6, 5)])
@pytest.mark.parametrize("angle_dims", [(), (1, 3)])
def test_explain_curvature_equals_autograd_hessians(hidden, angle_dims):
    # the closed form (one hidden layer) and torch.func (deeper) against autograd, sample by sample
    torch.manual_seed(0)
    models = ActionModels(4, 3, hidden=hidden, angle_dims=angle_dims).double()
    with torch.no_grad():
        models.in_mean.normal_(0, 0.3)
        models.out_std.uniform_(0.2, 0.5)
        for b in models.biases:
            b.normal_(0, 0.3)
    obs, act = torch.randn(7, 4, dtype=torch.float64), torch.tensor([0, 2, 1, 2, 0, 1, 1])
    nxt, rew, jac, rho, hess, rho2 = models.explain_curvature(obs, act)
    for got, want in zip((nxt, rew, jac, rho), models.explain(obs, act)):
        torch.testing.assert_close(got, want)
    assert_second_derivatives_like_autograd(hess, rho2, models, obs, act)
    # one-hot actions and a [B, T] batch give the same numbers
    one_hot = torch.nn.functional.one_hot(act, 3)
    torch.testing.assert_close(models.explain_curvature(obs.reshape(1, 7, 4), one_hot.reshape(1, 7, 3))[4][0], hess)
