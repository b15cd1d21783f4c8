"""The theory over real-valued actions: fits, explains like torch.func, wraps bearings, saves."""

from __future__ import annotations

import math

import pytest
import torch
from _jacobians import assert_explains_like_jacrev
from tensordict import TensorDict

from ebnn_rl.state_action_model import StateActionModel


def linear_transitions(n=512, seed=0):
    """s' = s + 0.2 (A s + B a), r = w·s + u·a: a smooth system a small tanh network fits."""
    g = torch.Generator().manual_seed(seed)
    A, B = torch.tensor([[0.0, 1.0], [-1.0, 0.0]]), torch.tensor([[1.0], [0.5]])
    s, a = torch.rand(n, 2, generator=g) * 2 - 1, torch.rand(n, 1, generator=g) * 2 - 1
    nxt = s + 0.2 * (s @ A.T + a @ B.T)
    rew = (s @ torch.tensor([0.5, -0.3]) + 0.8 * a[:, 0]).unsqueeze(-1)
    return TensorDict({"observation": s, "action": a, "next": {"observation": nxt, "reward": rew}}, [n])


def test_fit_learns_a_linear_system_and_its_slopes():
    data = linear_transitions()
    model = StateActionModel(2, 1, hidden=16).fit(data, steps=1500, lr=1e-2, prior=0.0)
    errors = model.evaluate(linear_transitions(seed=1))
    assert errors["state"] < 1e-4 and errors["reward"] < 1e-3, errors
    s, a = torch.zeros(4, 2), torch.zeros(4, 1)
    _, _, jac_s, rho_s, jac_a, rho_a = model.explain(s, a)
    torch.testing.assert_close(
        jac_s, (torch.eye(2) + 0.2 * torch.tensor([[0.0, 1.0], [-1.0, 0.0]])).expand(4, 2, 2), atol=0.03, rtol=0
    )
    torch.testing.assert_close(jac_a, torch.tensor([[0.2], [0.1]]).expand(4, 2, 1), atol=0.03, rtol=0)
    torch.testing.assert_close(rho_s, torch.tensor([0.5, -0.3]).expand(4, 2), atol=0.05, rtol=0)
    torch.testing.assert_close(rho_a, torch.tensor([[0.8]]).expand(4, 1), atol=0.05, rtol=0)


def test_fit_is_seeded_and_the_prior_shrinks_weights():
    data = linear_transitions(n=32)
    one, two = (StateActionModel(2, 1, hidden=8).fit(data, steps=200, seed=3) for _ in range(2))
    assert all(torch.equal(p, q) for p, q in zip(one.state_dict().values(), two.state_dict().values()))
    strong = StateActionModel(2, 1, hidden=8).fit(data, steps=200, seed=3, prior=100.0)
    norm = lambda m: sum(p.pow(2).sum() for n, p in m.net.named_parameters() if n.endswith("weight"))  # noqa: E731
    assert norm(strong) < norm(one)


def test_explain_matches_torch_func_with_a_bearing():
    torch.manual_seed(0)
    model = StateActionModel(3, 2, hidden=(8, 8), angle_dims=(1,)).double()
    with torch.no_grad():
        model.in_mean.normal_(0, 0.3)
        model.out_std.uniform_(0.2, 0.5)
    s = torch.tensor([[0.3, 3.1, -0.2], [0.1, -1.0, 0.4]], dtype=torch.float64)
    a = torch.tensor([[0.5, -0.2], [-0.9, 0.1]], dtype=torch.float64)
    explanation = model.explain(s, a)
    assert -math.pi < explanation[0][:, 1].min() and explanation[0][:, 1].max() <= math.pi
    assert_explains_like_jacrev(explanation, model, s, a)


def test_save_load_round_trip(tmp_path):
    model = StateActionModel(2, 1, hidden=8).fit(linear_transitions(n=16), steps=20)
    model.save(tmp_path / "m.pt")
    loaded = StateActionModel.load(tmp_path / "m.pt")
    s, a = torch.randn(3, 2), torch.randn(3, 1)
    torch.testing.assert_close(loaded(s, a), model(s, a))
    assert loaded.metadata == {"examples": 16}
    (tmp_path / "bad.pt").write_bytes(b"nope")
    with pytest.raises(ValueError, match="not a readable"):
        StateActionModel.load(tmp_path / "bad.pt")


def test_bad_input_errors():
    model = StateActionModel(2, 1)
    with pytest.raises(ValueError, match=r"action \[\*B, 1\]"):
        model(torch.zeros(3, 2), torch.zeros(3, 2))
    with pytest.raises(ValueError, match="real-valued"):
        model(torch.zeros(3, 2), torch.zeros(3, 1, dtype=torch.long))
    with pytest.raises(ValueError, match="positive"):
        StateActionModel(2, 0)
    data = linear_transitions(n=4)
    data["action"] = torch.zeros(4, 1, dtype=torch.long)
    with pytest.raises(ValueError, match="real-valued"):
        model.fit(data, steps=1)
