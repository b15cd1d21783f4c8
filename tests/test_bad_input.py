"""Bad input, tried as a hostile user would, over the library's public losses, transforms, models
and trust, and the two TorchRL-shaped recipes' configs: every case must be refused with an error
of the expected type whose message names the key or argument at fault. No case may run silently
(a wrong, NaN or inf number) or crash with an unclear error.

Each case is a test; ``python tests/test_bad_input.py`` prints the census instead (each case
classified clear / unclear / silent, counted per surface), which is what a closing note quotes.
"""

from __future__ import annotations

import re
import sys
import tempfile
from collections import Counter
from collections.abc import Callable
from pathlib import Path

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.modules import ValueOperator
from torchrl.objectives import ValueEstimators

from ebnn_rl import keys
from ebnn_rl.estimators import TDLambdaSlopeEstimator
from ebnn_rl.gating import TheoryTrust
from ebnn_rl.models import ActionModels
from ebnn_rl.objectives import EBNNLoss
from ebnn_rl.state_action_model import StateActionModel
from ebnn_rl.td3 import EBNNDDPGLoss, EBNNTD3Loss, MAGELoss
from ebnn_rl.transforms import AccuracyWeighting, ModelJacobianExplainer, StateActionExplainer

D, M, B = 3, 2, 8  # state and action sizes, batch
NAN, INF = float("nan"), float("inf")

# name -> (call, the error it must raise, a pattern its message must contain)
CASES: dict[str, tuple[Callable[[], object], type | tuple[type, ...], str]] = {}


def add(name: str, call: Callable[[], object], error, match: str) -> None:
    assert name not in CASES, name
    CASES[name] = (call, error, match)


def classify(call, error, match) -> tuple[str, str]:
    """``("clear" | "unclear" | "silent", what happened)``."""
    try:
        call()
    except Exception as raised:  # every error is classified, none escapes
        text = f"{type(raised).__name__}: {raised}"
        clear = isinstance(raised, error) and re.search(match, str(raised)) is not None
        return ("clear" if clear else "unclear"), text
    return "silent", "no error"


# ------------------------------------------------------------------ real-valued actions: fixtures


def world(s, a):
    """A smooth differentiable theory ``(s', r)`` over ``s [*B, D]``, ``a [*B, M]``."""
    return 0.9 * s + 0.1 * a.sum(-1, keepdim=True), s.sum(-1, keepdim=True) - a.pow(2).sum(-1, keepdim=True)


class Critic(nn.Module):
    def __init__(self):
        super().__init__()
        self.net = nn.Sequential(nn.Linear(D + M, 8), nn.Tanh(), nn.Linear(8, 1))

    def forward(self, observation, action):
        return self.net(torch.cat([observation, action], -1))


def networks():
    torch.manual_seed(0)
    body = nn.Sequential(nn.Linear(D, 8), nn.Tanh(), nn.Linear(8, M), nn.Tanh())
    return TensorDictModule(body, ["observation"], ["action"]), ValueOperator(Critic(), ["observation", "action"])


def transitions(n=B, seed=0) -> TensorDict:
    g = torch.Generator().manual_seed(seed)
    s, a = torch.rand(n, D, generator=g) - 0.5, torch.rand(n, M, generator=g) * 2 - 1
    nxt, rew = world(s, a)
    done = torch.zeros(n, 1, dtype=torch.bool)
    done[-1] = True
    return TensorDict({"observation": s, "action": a,
                       "next": {"observation": nxt, "reward": rew, "done": done, "terminated": done.clone()}},
                      [n])  # fmt: skip


def explained(n=B) -> TensorDict:
    td = StateActionExplainer(world, max_prediction_error=1.0)(transitions(n))
    return AccuracyWeighting("lob")(td)


CONTINUOUS = {
    "EBNNTD3Loss": lambda **kw: EBNNTD3Loss(*networks(), bounds=(-1.0, 1.0), **kw),
    "EBNNDDPGLoss": lambda **kw: EBNNDDPGLoss(*networks(), **kw),
    "MAGELoss": lambda **kw: MAGELoss(*networks(), model=kw.pop("model", world), bounds=(-1.0, 1.0), **kw),
}
SLOPES = ("EBNNTD3Loss", "EBNNDDPGLoss")  # the two that read explanations


def whole_loss(loss, td):
    """What a user steps on: ``forward``'s losses, and the recipes' direct ``value_loss`` call."""
    out = loss(td)
    return sum(v for k, v in out.items() if k.startswith("loss_"))


def edited(edit) -> Callable[[], TensorDict]:
    def make():
        td = explained()
        edit(td)
        return td

    return make


def setter(key, value_of):
    return lambda td: td.set(key, value_of(td.get(key)))


def nan_at(t: torch.Tensor) -> torch.Tensor:
    t = t.clone().float() if not t.is_floating_point() else t.clone()
    t.view(-1)[0] = NAN
    return t


def inf_at(t: torch.Tensor) -> torch.Tensor:
    t = t.clone()
    t.view(-1)[-1] = INF
    return t


DATA_EDITS = {  # what a bad batch looks like -> (edit, error, pattern)
    "NaN observation": (setter("observation", nan_at), ValueError, "observation"),
    "inf observation": (setter("observation", inf_at), ValueError, "observation"),
    "NaN action": (setter("action", nan_at), ValueError, "action"),
    "inf action": (setter("action", inf_at), ValueError, "action"),
    "NaN next observation": (setter(("next", "observation"), nan_at), ValueError, "observation"),
    "NaN reward": (setter(("next", "reward"), nan_at), ValueError, "reward"),
    "inf reward": (setter(("next", "reward"), inf_at), ValueError, "reward"),
    "priority_weight all zero": (lambda td: td.set("priority_weight", torch.zeros(B)), ValueError, "priority_weight"),
    "priority_weight NaN": (lambda td: td.set("priority_weight", nan_at(torch.ones(B))), ValueError, "priority_weight"),
    "priority_weight inf": (lambda td: td.set("priority_weight", inf_at(torch.ones(B))), ValueError, "priority_weight"),
    "priority_weight negative": (lambda td: td.set("priority_weight", -torch.ones(B)), ValueError, "priority_weight"),
    "priority_weight one negative": (
        lambda td: td.set("priority_weight", torch.tensor([-5.0] + [1.0] * (B - 1))),
        ValueError,
        "priority_weight",
    ),
    "priority_weight wrong size": (
        lambda td: td.set("priority_weight", torch.ones(B, 3)),
        ValueError,
        "priority_weight",
    ),
    "no (next, terminated)": (lambda td: td.del_(("next", "terminated")), KeyError, "terminated"),
    "no (next, done)": (lambda td: td.del_(("next", "done")), KeyError, "done"),
    "no (next, reward)": (lambda td: td.del_(("next", "reward")), KeyError, "reward"),
    "no observation": (lambda td: td.del_("observation"), KeyError, "observation"),
    "no action": (lambda td: td.del_("action"), KeyError, "action"),
    "integer action": (lambda td: td.set("action", td.get("action").long()), ValueError, "action"),
    "action of the wrong size": (lambda td: td.set("action", torch.zeros(B, M + 1)), ValueError, "action"),
    "observation of the wrong size": (
        lambda td: td.set("observation", torch.zeros(B, D + 1)),
        ValueError,
        "observation",
    ),
    "reward [B, 2]": (lambda td: td.set(("next", "reward"), torch.zeros(B, 2)), ValueError, "reward"),
}
SLOPE_EDITS = {  # explanations gone wrong, for the losses that read them
    "NaN model_jacobian": (setter(keys.MODEL_JACOBIAN, nan_at), ValueError, "model_jacobian"),
    "inf reward_gradient": (setter(keys.REWARD_GRADIENT, inf_at), ValueError, "reward_grad"),
    "NaN model_action_jacobian": (setter(keys.MODEL_ACTION_JACOBIAN, nan_at), ValueError, "model_action_jacobian"),
    "NaN reward_action_gradient": (setter(keys.REWARD_ACTION_GRADIENT, nan_at), ValueError, "reward_action_grad"),
    "NaN slope_weight": (setter(keys.SLOPE_WEIGHT, nan_at), ValueError, "slope_weight"),
    "negative slope_weight": (setter(keys.SLOPE_WEIGHT, lambda w: -w - 0.1), ValueError, "slope_weight"),
    "slope_weight above 1": (setter(keys.SLOPE_WEIGHT, lambda w: w + 1.5), ValueError, "slope_weight"),
    "model_jacobian [B, d, d+1]": (
        lambda td: td.set(keys.MODEL_JACOBIAN, torch.zeros(B, D, D + 1)),
        ValueError,
        "model_jacobian",
    ),
    "model_action_jacobian [B, d, m+1]": (
        lambda td: td.set(keys.MODEL_ACTION_JACOBIAN, torch.zeros(B, D, M + 1)),
        ValueError,
        "model_action_jacobian",
    ),
    "reward_action_gradient [B, m+1]": (
        lambda td: td.set(keys.REWARD_ACTION_GRADIENT, torch.zeros(B, M + 1)),
        ValueError,
        "reward_action_grad",
    ),
    "slope_weight [B, 2]": (lambda td: td.set(keys.SLOPE_WEIGHT, torch.ones(B, 2)), ValueError, "slope_weight"),
    "no slope_weight": (lambda td: td.del_(keys.SLOPE_WEIGHT), KeyError, "slope_weight"),
    "no model_jacobian": (lambda td: td.del_(keys.MODEL_JACOBIAN), KeyError, "model_jacobian"),
}
COEFFICIENTS = {
    "EBNNTD3Loss": ("slope_coef", "action_slope_coef"),
    "EBNNDDPGLoss": ("slope_coef", "action_slope_coef"),
    "MAGELoss": ("gradient_coef", "td_coef"),
}
BAD_NUMBERS = {"-1": -1.0, "nan": NAN, "inf": INF, "a string": "0.1", "None": None}


def _continuous_cases() -> None:
    for name, make in CONTINUOUS.items():
        edits = {**DATA_EDITS, **(SLOPE_EDITS if name in SLOPES else {})}
        for what, (edit, error, match) in edits.items():
            add(f"{name}: {what}", lambda make=make, edit=edit: whole_loss(make(), edited(edit)()), error, match)
        add(f"{name}: empty batch", lambda make=make: whole_loss(make(), explained()[:0]), ValueError, "empty")
        add(f"{name}: [2, B/2] batch", lambda make=make: whole_loss(make(), explained().reshape(2, B // 2)),
            ValueError, r"flat batch|\[B\]")  # fmt: skip
        for coef in COEFFICIENTS[name]:
            for label, value in BAD_NUMBERS.items():
                if value is None and coef == "action_slope_coef":
                    continue  # None is its default: the state slopes' coefficient
                add(f"{name}({coef}={label})", lambda make=make, c=coef, v=value: make(**{c: v}),
                    (ValueError, TypeError), coef)  # fmt: skip
        if name in SLOPES:

            def td1(make=make):
                loss = make()
                loss.make_value_estimator(ValueEstimators.TD1)
                return whole_loss(loss, explained())

            add(f"{name}: TD(1) estimator", td1, ValueError, "TD0")


def _mage_model_cases() -> None:
    def reward_flat(s, a):
        nxt, rew = world(s, a)
        return nxt, rew.squeeze(-1)

    def wrong_state(s, a):
        nxt, rew = world(s, a)
        return torch.cat([nxt, nxt[..., :1]], -1), rew

    def one_output(s, a):
        return world(s, a)[0]

    def nan_reward(s, a):
        nxt, rew = world(s, a)
        return nxt, rew * NAN

    def detached(s, a):
        nxt, rew = world(s, a)
        return nxt.detach(), rew.detach()

    narrow = nn.Linear(D + 1 + M, D + 1)  # built for a 4-dim state

    def other_dims(s, a):
        out = narrow(torch.cat([s, a], -1))
        return out[..., :-1], out[..., -1:]

    for label, model, error, match in [
        ("reward [B]", reward_flat, ValueError, "reward"),
        ("next observation [B, d+1]", wrong_state, ValueError, "next_observation|observation"),
        ("one output", one_output, (TypeError, ValueError), "next_observation, reward"),
        ("NaN reward", nan_reward, ValueError, "reward"),
        ("not differentiable in the action", detached, ValueError, "differentiable"),
        ("built for another state size", other_dims, ValueError, "model"),
        ("StateActionModel of another size", StateActionModel(D + 1, M), ValueError, "observation"),
    ]:
        add(f"MAGELoss: model {label}", lambda model=model: whole_loss(CONTINUOUS["MAGELoss"](model=model),
                                                                         explained()), error, match)  # fmt: skip
    add("MAGELoss(model=3)", lambda: CONTINUOUS["MAGELoss"](model=3), TypeError, "model")


# ----------------------------------------------------------------- EBNNLoss (discrete actions)


def episode(T=6, d=4, A=5) -> TensorDict:
    g = torch.Generator().manual_seed(0)
    done = torch.zeros(T, 1, dtype=torch.bool)
    done[-1] = True
    states = torch.randn(T + 1, d, generator=g)
    return TensorDict({
        "observation": states[:-1], "action": nn.functional.one_hot(torch.arange(T) % A, A),
        keys.MODEL_JACOBIAN: torch.randn(T, d, d, generator=g), keys.REWARD_GRADIENT: torch.randn(T, d, generator=g),
        keys.SLOPE_WEIGHT: torch.rand(T, 1, generator=g),
        "next": {"observation": states[1:], "reward": torch.randn(T, 1, generator=g), "done": done,
                 "terminated": done.clone()},
    }, [T])  # fmt: skip


def discrete_loss(**kw) -> EBNNLoss:
    torch.manual_seed(0)
    return EBNNLoss(nn.Linear(4, 5), **kw)


def _ebnn_loss_cases() -> None:
    T = 6
    edits = {
        "NaN observation": (setter("observation", nan_at), ValueError, "observation"),
        "NaN next observation": (setter(("next", "observation"), nan_at), ValueError, "observation"),
        "NaN reward": (setter(("next", "reward"), nan_at), ValueError, "reward"),
        "NaN model_jacobian": (setter(keys.MODEL_JACOBIAN, nan_at), ValueError, "model_jacobian"),
        "NaN slope_weight": (setter(keys.SLOPE_WEIGHT, nan_at), ValueError, "slope_weight"),
        "negative slope_weight": (setter(keys.SLOPE_WEIGHT, lambda w: w - 2), ValueError, "slope_weight"),
        "priority_weight all zero": (
            lambda td: td.set("priority_weight", torch.zeros(T)),
            ValueError,
            "priority_weight",
        ),
        "priority_weight NaN": (
            lambda td: td.set("priority_weight", nan_at(torch.ones(T))),
            ValueError,
            "priority_weight",
        ),
        "priority_weight negative": (
            lambda td: td.set("priority_weight", -torch.ones(T)),
            ValueError,
            "priority_weight",
        ),
        "priority_weight wrong size": (
            lambda td: td.set("priority_weight", torch.ones(T, 2)),
            ValueError,
            "priority_weight",
        ),
        "action index 7 of 5": (lambda td: td.set("action", torch.full((T,), 7)), ValueError, "action"),
        "one-hot of 3": (lambda td: td.set("action", torch.zeros(T, 3)), ValueError, "one-hot"),
        "no slope_weight": (lambda td: td.del_(keys.SLOPE_WEIGHT), KeyError, "slope_weight"),
        "no action": (lambda td: td.del_("action"), KeyError, "action"),
        "no (next, terminated)": (lambda td: td.del_(("next", "terminated")), KeyError, "terminated"),
        "model_jacobian [T, d, d+1]": (
            lambda td: td.set(keys.MODEL_JACOBIAN, torch.zeros(T, 4, 5)),
            ValueError,
            "model_jacobian",
        ),
    }
    for what, (edit, error, match) in edits.items():

        def call(edit=edit):
            td = episode()
            edit(td)
            return discrete_loss()(td)

        add(f"EBNNLoss: {what}", call, error, match)
    add("EBNNLoss: empty batch", lambda: discrete_loss()(episode()[:0]), ValueError, "empty")
    for label, value in BAD_NUMBERS.items():
        add(f"EBNNLoss(slope_coef={label})", lambda v=value: discrete_loss(slope_coef=v), (ValueError, TypeError),
            "slope_coef")  # fmt: skip
    for arg, value in [("weighting", "lob*"), ("reduction", "avg"), ("input_gradient", "numeric"),
                       ("action_space", "binary")]:  # fmt: skip
        add(f"EBNNLoss({arg}={value!r})", lambda a=arg, v=value: discrete_loss(**{a: v}), ValueError, arg)
    add(
        "EBNNLoss: TDLambda estimator lmbda=-1",
        lambda: discrete_loss().make_value_estimator(ValueEstimators.TDLambda, lmbda=-1.0),
        ValueError,
        "lmbda",
    )
    add(
        "EBNNLoss: TD0 estimator gamma=1.5",
        lambda: discrete_loss().make_value_estimator(ValueEstimators.TD0, gamma=1.5),
        ValueError,
        "gamma",
    )
    add("EBNNLoss: TD1 with a lmbda", lambda: discrete_loss().make_value_estimator(ValueEstimators.TD1, lmbda=0.5),
        ValueError, "lmbda")  # fmt: skip
    add("EBNNLoss: GAE estimator", lambda: discrete_loss().make_value_estimator(ValueEstimators.GAE),
        NotImplementedError, "GAE")  # fmt: skip


# ---------------------------------------------------------------------- curvature targets


def curved_episode(T=6, d=4) -> TensorDict:
    td = episode(T, d)
    g = torch.Generator().manual_seed(1)
    td[keys.MODEL_HESSIAN] = torch.randn(T, d, d, d, generator=g)
    td[keys.REWARD_HESSIAN] = torch.randn(T, d, d, generator=g)
    td[keys.CURVATURE_WEIGHT] = td[keys.SLOPE_WEIGHT].square()
    return td


def _curvature_cases() -> None:
    T = 6
    edits = {
        "NaN model_hessian": (setter(keys.MODEL_HESSIAN, nan_at), ValueError, "model_hessian"),
        "inf reward_hessian": (setter(keys.REWARD_HESSIAN, inf_at), ValueError, "reward_hessian"),
        "model_hessian [T, d, d]": (
            lambda td: td.set(keys.MODEL_HESSIAN, torch.zeros(T, 4, 4)),
            ValueError,
            "model_hessian",
        ),
        "no reward_hessian": (lambda td: td.del_(keys.REWARD_HESSIAN), KeyError, "reward_hessian"),
        "no curvature_weight": (lambda td: td.del_(keys.CURVATURE_WEIGHT), KeyError, "curvature_weight"),
        "negative curvature_weight": (setter(keys.CURVATURE_WEIGHT, lambda w: w - 2), ValueError, "curvature_weight"),
        "NaN curvature_weight": (setter(keys.CURVATURE_WEIGHT, nan_at), ValueError, "curvature_weight"),
    }
    for what, (edit, error, match) in edits.items():

        def call(edit=edit):
            td = curved_episode()
            edit(td)
            return discrete_loss(curvature_coef=0.1)(td)

        add(f"EBNNLoss(curvature_coef=0.1): {what}", call, error, match)
    for label, value in BAD_NUMBERS.items():
        add(f"EBNNLoss(curvature_coef={label})", lambda v=value: discrete_loss(curvature_coef=v),
            (ValueError, TypeError), "curvature_coef")  # fmt: skip
    add("EBNNLoss(curvature_coef=0.1, weighting='none')",
        lambda: discrete_loss(curvature_coef=0.1, weighting="none"), ValueError, "curvature_coef")  # fmt: skip
    for label, value in (("0", 0), ("-1", -1.0), ("inf", INF), ("'2'", "2")):
        add(f"AccuracyWeighting(curvature_power={label})",
            lambda v=value: AccuracyWeighting("lob", curvature=True, curvature_power=v), ValueError,
            "curvature_power")  # fmt: skip
    add("TDLambdaSlopeEstimator(slopes=False, curvature=True)",
        lambda: TDLambdaSlopeEstimator(gamma=0.8, lmbda=0.7, value_network=nn.Linear(4, 5), slopes=False,
                                       curvature=True), ValueError, "curvature")  # fmt: skip
    add("StateActionExplainer(curvature=True)",
        lambda: StateActionExplainer(StateActionModel(D, M), max_prediction_error=1.0, curvature=True),
        NotImplementedError, "curvature")  # fmt: skip


# -------------------------------------------------------------------------- the estimator


def _estimator_cases() -> None:
    net = nn.Linear(4, 5)
    for label, kw, match in [
        ("gamma=1.5", dict(gamma=1.5, lmbda=0.5), "gamma"), ("gamma=nan", dict(gamma=NAN, lmbda=0.5), "gamma"),
        ("lmbda=-1", dict(gamma=0.9, lmbda=-1.0), "lmbda"), ("lmbda=inf", dict(gamma=0.9, lmbda=INF), "lmbda"),
    ]:  # fmt: skip
        add(f"TDLambdaSlopeEstimator({label})", lambda kw=kw: TDLambdaSlopeEstimator(value_network=net, **kw),
            ValueError, match)  # fmt: skip
    add(
        "TDLambdaSlopeEstimator(value_network=None)",
        lambda: TDLambdaSlopeEstimator(gamma=0.9, lmbda=0.5, value_network=None),
        TypeError,
        "value_network",
    )
    estimator = TDLambdaSlopeEstimator(gamma=0.9, lmbda=0.5, value_network=TensorDictModule(
        net, ["observation"], ["action_value"]))  # fmt: skip
    for what, edit, error, match in [
        ("no reward", lambda td: td.del_(("next", "reward")), KeyError, "reward"),
        ("no model_jacobian", lambda td: td.del_(keys.MODEL_JACOBIAN), KeyError, "model_jacobian"),
        ("NaN reward_gradient", setter(keys.REWARD_GRADIENT, nan_at), ValueError, "reward_grad"),
        ("model_jacobian [T, d]", lambda td: td.set(keys.MODEL_JACOBIAN, torch.zeros(6, 4)), ValueError,
         "model_jacobian"),
        ("done [T, 2]", lambda td: td.set(("next", "done"), torch.zeros(6, 2, dtype=torch.bool)), ValueError, "done"),
    ]:  # fmt: skip

        def call(edit=edit):
            td = episode()
            edit(td)
            return estimator(td)

        add(f"TDLambdaSlopeEstimator: {what}", call, error, match)


# ---------------------------------------------------------------------- StateActionModel


def _state_action_model_cases() -> None:
    for label, args, match in [
        ("obs_dim=0", (0, M), "obs_dim"), ("action_dim=-1", (D, -1), "action_dim"),
        ("hidden=0", (D, M, 0), "hidden"), ("hidden=[]", (D, M, []), "hidden"),
        ("obs_dim=2.5", (2.5, M), "obs_dim"),
    ]:  # fmt: skip
        add(f"StateActionModel({label})", lambda a=args: StateActionModel(*a), (ValueError, TypeError), match)
    add("StateActionModel(angle_dims=(5,))", lambda: StateActionModel(D, M, angle_dims=(5,)), ValueError, "angle_dims")

    def fit(edit=None, **kw):
        def call():
            td = transitions(32)
            if edit is not None:
                edit(td)
            return StateActionModel(D, M, hidden=4).fit(td, **{"steps": 2, **kw})

        return call

    for what, edit, match in [
        ("NaN action", setter("action", nan_at), "action"), ("inf action", setter("action", inf_at), "action"),
        ("NaN observation", setter("observation", nan_at), "observation"),
        ("NaN next observation", setter(("next", "observation"), nan_at), "observation"),
        ("NaN reward", setter(("next", "reward"), nan_at), "reward"),
        ("integer action", lambda td: td.set("action", td.get("action").long()), "action"),
        ("action [N, m+1]", lambda td: td.set("action", torch.zeros(32, M + 1)), "action"),
        ("observation [N, d+1]", lambda td: td.set("observation", torch.zeros(32, D + 1)), "observation"),
    ]:  # fmt: skip
        add(f"StateActionModel.fit: {what}", fit(edit), ValueError, match)
    add("StateActionModel.fit: no action", fit(lambda td: td.del_("action")), KeyError, "action")
    add("StateActionModel.fit: one transition", lambda: StateActionModel(D, M).fit(transitions(1), steps=2),
        ValueError, "2 transitions")  # fmt: skip
    for arg, value in [("steps", 0), ("batch_size", 0), ("lr", 0.0), ("lr", NAN), ("lr", INF), ("prior", -1.0),
                       ("prior", NAN), ("steps", 2.5)]:  # fmt: skip
        add(f"StateActionModel.fit({arg}={value})", fit(**{arg: value}), (ValueError, TypeError), arg)
    model = StateActionModel(D, M)
    for what, args, match in [
        ("observation [B, d+1]", (torch.zeros(B, D + 1), torch.zeros(B, M)), "observation"),
        ("action [B, m+1]", (torch.zeros(B, D), torch.zeros(B, M + 1)), "action"),
        ("integer action", (torch.zeros(B, D), torch.zeros(B, M, dtype=torch.long)), "real-valued"),
        ("batch sizes differ", (torch.zeros(B, D), torch.zeros(B - 1, M)), "action"),
    ]:  # fmt: skip
        add(f"StateActionModel(...): {what}", lambda a=args: model(*a), ValueError, match)
    add("StateActionModel.evaluate: no reward", lambda: model.evaluate(transitions().exclude(("next", "reward"))),
        KeyError, "reward")  # fmt: skip


def _load_cases() -> None:
    def in_a_folder(call):  # each case writes its files to a folder of its own, removed after
        def run():
            with tempfile.TemporaryDirectory() as folder:
                StateActionModel(D, M).save(Path(folder) / "good.pt")
                return call(Path(folder))

        return run

    def nan_weights(tmp):
        good = tmp / "good.pt"
        payload = torch.load(good, weights_only=True)
        payload["state_dict"]["net.0.weight"][0, 0] = NAN
        torch.save(payload, tmp / "nan.pt")
        return StateActionModel.load(tmp / "nan.pt")

    def truncated(tmp):
        good = tmp / "good.pt"
        (tmp / "cut.pt").write_bytes(good.read_bytes()[:100])
        return StateActionModel.load(tmp / "cut.pt")

    def foreign(tmp):
        torch.save({"weights": 1}, tmp / "foreign.pt")
        return StateActionModel.load(tmp / "foreign.pt")

    def mismatched(tmp):
        good = tmp / "good.pt"
        payload = torch.load(good, weights_only=True)
        payload["config"]["hidden"] = [7]
        torch.save(payload, tmp / "mismatch.pt")
        return StateActionModel.load(tmp / "mismatch.pt")

    add("StateActionModel.load: NaN weights", in_a_folder(nan_weights), ValueError, "nan.pt")
    add("StateActionModel.load: truncated file", in_a_folder(truncated), ValueError, "cut.pt")
    add("StateActionModel.load: foreign file", in_a_folder(foreign), ValueError, "foreign.pt")
    add("StateActionModel.load: weights of another shape", in_a_folder(mismatched), ValueError, "mismatch.pt")
    add("StateActionModel.load: no file", in_a_folder(lambda tmp: StateActionModel.load(tmp / "none.pt")),
        FileNotFoundError, "none.pt")  # fmt: skip


# ------------------------------------------------------------ discrete theory and learner


def discrete_transitions(n=40) -> TensorDict:
    g = torch.Generator().manual_seed(0)
    s = torch.randn(n, 4, generator=g)
    return TensorDict({"observation": s, "action": torch.arange(n) % 5,
                       "next": {"observation": s + 0.1, "reward": torch.zeros(n, 1)}}, [n])  # fmt: skip


def _discrete_cases() -> None:
    for label, args, match in [
        ("num_actions=0", (4, 0), "num_actions"), ("hidden=2.5", (4, 5, 2.5), "hidden"),
        ("obs_dim=True", (True, 5), "obs_dim"), ("hidden=()", (4, 5, ()), "hidden"),
    ]:  # fmt: skip
        add(f"ActionModels({label})", lambda a=args: ActionModels(*a), ValueError, match)

    def fit(edit=None, **kw):
        def call():
            td = discrete_transitions()
            if edit is not None:
                edit(td)
            return ActionModels(4, 5, 4).fit(td, **{"steps": 2, **kw})

        return call

    for what, edit, match in [
        ("action 9 of 5", lambda td: td.set("action", torch.full((40,), 9)), "action"),
        ("NaN reward", setter(("next", "reward"), nan_at), "reward"),
        ("observation [N, 5]", lambda td: td.set("observation", torch.zeros(40, 5)), "observation"),
    ]:  # fmt: skip
        add(f"ActionModels.fit: {what}", fit(edit), ValueError, match)
    for arg, value in [("lr", NAN), ("steps", 1.5), ("prior", -1.0), ("prior", INF), ("batch_size", 0)]:
        add(f"ActionModels.fit({arg}={value})", fit(**{arg: value}), ValueError, arg)

    def nan_theory():
        with tempfile.TemporaryDirectory() as folder:
            path = Path(folder) / "theory.pt"
            ActionModels(4, 5, 4).save(path)
            payload = torch.load(path, weights_only=True)
            payload["state_dict"]["weights.0"][0, 0, 0] = NAN
            torch.save(payload, path)
            return ActionModels.load(path)

    add("ActionModels.load: NaN weights", nan_theory, ValueError, "NaN")

    from ebnn_rl.instance_q import LocalQuadraticQ

    def stored(**edits):
        def call():
            q = LocalQuadraticQ(4, 5)
            n = 6
            args = {"observation": torch.randn(n, 4), "action": torch.arange(n) % 5,
                    "value_target": torch.zeros(n, 1), "slope_target": torch.zeros(n, 4),
                    "slope_weight": torch.ones(n, 1)}  # fmt: skip
            args.update({k: v(args[k]) for k, v in edits.items()})
            return q.add(**args)

        return call

    for what, edits, match in [
        ("NaN observation", {"observation": nan_at}, "observation"),
        ("observation [n, 5]", {"observation": lambda x: torch.zeros(6, 5)}, "observation"),
        ("action 5 of 5", {"action": lambda a: a + 5}, "action"),
        ("NaN value_target", {"value_target": nan_at}, "value_target"),
        ("slope_target [n, 3]", {"slope_target": lambda x: torch.zeros(6, 3)}, "slope_target"),
        ("negative slope_weight", {"slope_weight": lambda w: -w}, "slope_weight"),
    ]:  # fmt: skip
        add(f"LocalQuadraticQ.add: {what}", stored(**edits), ValueError, match)
    for label, kw, match in [("neighbours=0", dict(neighbours=0), "neighbours"),
                             ("feature_scale=-1", dict(feature_scale=-1.0), "feature_scale"),
                             ("ridge=0", dict(ridge=0.0), "ridge")]:  # fmt: skip
        add(f"LocalQuadraticQ({label})", lambda kw=kw: LocalQuadraticQ(4, 5, **kw), ValueError, match)
    add("LocalQuadraticQ(...): observation [B, 5]", lambda: LocalQuadraticQ(4, 5)(torch.zeros(2, 5)), ValueError,
        "observation")  # fmt: skip


# ----------------------------------------------------------------------------- explainers


def _explainer_cases() -> None:
    for label, kw, match in [
        ("max_prediction_error=0", dict(max_prediction_error=0.0), "max_prediction_error"),
        ("max_prediction_error=nan", dict(max_prediction_error=NAN), "max_prediction_error"),
        ("max_prediction_error=inf", dict(max_prediction_error=INF), "max_prediction_error"),
        ("state_scale=-1", dict(max_prediction_error=1.0, state_scale=-1.0), "state_scale"),
        ("state_scale=nan", dict(max_prediction_error=1.0, state_scale=NAN), "state_scale"),
        ("reward_scale=0", dict(max_prediction_error=1.0, reward_scale=0.0), "reward_scale"),
    ]:  # fmt: skip
        add(f"StateActionExplainer({label})", lambda kw=kw: StateActionExplainer(world, **kw), ValueError, match)
    add("StateActionExplainer(model=3)", lambda: StateActionExplainer(3, max_prediction_error=1.0), TypeError,
        "action_models")  # fmt: skip
    add(
        "StateActionExplainer(ActionModels)",
        lambda: StateActionExplainer(ActionModels(D, 5, 4), max_prediction_error=1.0),
        TypeError,
        "ActionModels",
    )

    def explain(edit=None, model=world, **kw):
        def call():
            td = transitions()
            if edit is not None:
                edit(td)
            return StateActionExplainer(model, **{"max_prediction_error": 1.0, **kw})(td)

        return call

    def reward_flat(s, a):
        nxt, rew = world(s, a)
        return nxt, rew.squeeze(-1)

    for what, edit, error, match in [
        ("NaN observation", setter("observation", nan_at), ValueError, "observation"),
        ("NaN action", setter("action", nan_at), ValueError, "action"),
        ("NaN reward", setter(("next", "reward"), nan_at), ValueError, "reward"),
        ("integer action", lambda td: td.set("action", td.get("action").long()), ValueError, "action"),
        ("no (next, observation)", lambda td: td.del_(("next", "observation")), KeyError, "observation"),
    ]:  # fmt: skip
        add(f"StateActionExplainer: {what}", explain(edit), error, match)
    add("StateActionExplainer: model's reward [B]", explain(model=reward_flat), ValueError, "reward")
    add("StateActionExplainer: angle_dims=(5,) of 3 entries", explain(angle_dims=(5,)), ValueError, "angle_dims")
    add("ModelJacobianExplainer: angle_dims=(-9,)",
        lambda: ModelJacobianExplainer(lambda s, a: (s, s[..., :1]), max_prediction_error=1.0, angle_dims=(-9,))(
            episode()), ValueError, "angle_dims")  # fmt: skip
    add("AccuracyWeighting('lob*')", lambda: AccuracyWeighting("lob*"), ValueError, "mode")

    def weigh(edit):
        def call():
            td = explained()
            edit(td)
            return AccuracyWeighting("lob")(td)

        return call

    for what, edit, error, match in [
        ("NaN accuracy", setter(keys.ACCURACY, nan_at), ValueError, "accuracy"),
        ("accuracy above 1", setter(keys.ACCURACY, lambda c: c + 2), ValueError, "accuracy"),
        ("negative accuracy", setter(keys.ACCURACY, lambda c: c - 2), ValueError, "accuracy"),
        ("no accuracy", lambda td: td.del_(keys.ACCURACY), KeyError, "accuracy"),
        ("an episode that runs off the end", lambda td: td.set(("next", "done"), torch.zeros(B, 1, dtype=torch.bool)),
         RuntimeError, "whole episodes"),
    ]:  # fmt: skip
        add(f"AccuracyWeighting: {what}", weigh(edit), error, match)


# --------------------------------------------------------------------------------- the trust


def _trust_cases() -> None:
    def step(s, a):
        return s + 0.1, s.sum(-1, keepdim=True)

    explainer = ModelJacobianExplainer(step, max_prediction_error=1.0)

    def data(edit=None):
        td = episode().select("observation", "action", ("next", "observation"), ("next", "reward"),
                              ("next", "done"), ("next", "terminated"))  # fmt: skip
        td.set("action", td.get("action").argmax(-1))
        if edit is not None:
            edit(td)
        return explainer(td)

    def trust(**kw):
        return TheoryTrust(explainer, **{"max_error": 0.5, **kw})

    for label, kw, match in [
        ("max_error=0", dict(max_error=0.0), "max_error"), ("max_error=nan", dict(max_error=NAN), "max_error"),
        ("full_trust_error above max_error", dict(full_trust_error=0.9), "full_trust_error"),
        ("neighbours=0", dict(neighbours=0), "neighbours"), ("neighbours=2.5", dict(neighbours=2.5), "neighbours"),
        ("feature_scale=-1", dict(feature_scale=-1.0), "feature_scale"),
        ("prior_trust=1.5", dict(prior_trust=1.5), "prior_trust"), ("prior_trust=nan", dict(prior_trust=NAN),
                                                                   "prior_trust"),
        ("measure='median'", dict(measure="median"), "measure"),
        ("terminal_max_error=-1", dict(terminal_max_error=-1.0), "terminal_max_error"),
        ("terminal_full_trust_error above terminal_max_error",
         dict(terminal_max_error=1.0, terminal_full_trust_error=2.0), "terminal_full_trust_error"),
    ]:  # fmt: skip
        add(f"TheoryTrust({label})", lambda kw=kw: trust(**kw), ValueError, match)
    add("TheoryTrust.fit: [2, T/2]", lambda: trust().fit(data().reshape(2, 3)), ValueError, "flat")
    add("TheoryTrust.fit: unexplained", lambda: trust().fit(episode()), KeyError, "predicted_observation")
    add(
        "TheoryTrust.fit: NaN observation",
        lambda: trust().fit(data().set("observation", nan_at(data().get("observation")))),
        ValueError,
        "observation",
    )
    add(
        "TheoryTrust.fit: terminal factor without (next, terminated)",
        lambda: trust(terminal_max_error=1.0).fit(data().exclude(("next", "terminated"))),
        KeyError,
        "terminated",
    )
    fitted = trust().fit(data())
    add("TheoryTrust(observation of 5 entries, fitted on 4)", lambda: fitted(torch.zeros(2, 5)), ValueError,
        "observation")  # fmt: skip
    add("TheoryTrust(a 0-dim observation)", lambda: fitted(torch.tensor(0.0)), ValueError, "observation")
    add("TheoryTrust(NaN observation)", lambda: fitted(torch.full((2, 4), NAN)), ValueError, "observation")
    add("TheoryTrust unfitted(observation [B, 0])", lambda: trust()(torch.zeros(2, 0)), ValueError, "observation")


# ------------------------------------------------------------------ the TorchRL-shaped recipes

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "recipes" / "config"

# every numeric setting's range, as the checker states it: key -> (kind, low, high)
TD3_SETTINGS = {
    "seed": ("int", 0, None), "threads": ("int", 1, None),
    "env.frame_skip": ("int", 1, None), "collector.total_frames": ("int", 1, None),
    "collector.init_random_frames": ("int", 0, None), "collector.frames_per_batch": ("int", 1, None),
    "replay_buffer.size": ("int", 1, None), "optim.utd_ratio": ("open", 0, None), "optim.gamma": ("num", 0, 1),
    "optim.lr": ("open", 0, None), "optim.weight_decay": ("num", 0, None), "optim.batch_size": ("int", 1, None),
    "optim.target_update_polyak": ("num", 0, 1), "optim.policy_update_delay": ("int", 1, None),
    "optim.policy_noise": ("num", 0, None), "optim.noise_clip": ("num", 0, None),
    "exploration.sigma": ("num", 0, None), "logger.eval_iter": ("int", 1, None),
    "logger.eval_episodes": ("int", 1, None), "checkpoint.every": ("int", 0, None),
    "ebnn.theory_size": ("int", 1, None), "ebnn.theory_steps": ("int", 1, None), "ebnn.theory_prior": ("num", 0, None),
    "ebnn.max_prediction_error": ("open", 0, None), "ebnn.slope_coef": ("num", 0, None),
    "ebnn.action_slope_coef": ("num", 0, None), "dyna.rollouts": ("int", 1, None), "dyna.horizon": ("int", 1, None),
    "dyna.real_fraction": ("open", 0, 1), "mage.gradient_coef": ("num", 0, None), "mage.td_coef": ("num", 0, None),
}  # fmt: skip
DQN_SETTINGS = {
    "seed": ("int", 0, None), "threads": ("int", 1, None), "collector.total_frames": ("int", 1, None),
    "collector.frames_per_batch": ("int", 1, None), "collector.eps_start": ("num", 0, 1),
    "collector.eps_end": ("num", 0, 1), "collector.annealing_frames": ("int", 1, None),
    "collector.init_random_frames": ("int", 0, None), "collector.num_envs": ("int", 1, None),
    "buffer.buffer_size": ("int", 1, None), "buffer.batch_size": ("int", 1, None), "buffer.slice_len": ("int", 1, None),
    "logger.test_interval": ("int", 1, None), "logger.num_test_episodes": ("int", 1, 100),
    "optim.lr": ("open", 0, None), "loss.gamma": ("num", 0, 1), "loss.lmbda": ("num", 0, 1),
    "loss.hard_update_freq": ("int", 1, None), "loss.num_updates": ("int", 1, None),
    "ebnn.theory_size": ("int", 1, None), "ebnn.slope_coef": ("num", 0, None),
    "explain.max_prediction_error": ("open", 0, None), "explain.reward_scale": ("open", 0, None),
}  # fmt: skip
TD3_NAMES = {"env.name": "cartpole", "network.activation": "gelu", "logger.backend": "stdout",
             "logger.eval_starts": "train", "ebnn.weighting": "lob*"}  # fmt: skip
DQN_NAMES = {"buffer.sampler": "prioritised", "logger.backend": "stdout", "ebnn.weighting": "all"}
TD3_FLAGS = ("progress", "checkpoint.resume", "ebnn.enabled", "dyna.enabled", "mage.enabled")
DQN_FLAGS = ("ebnn.enabled", "buffer.prioritized", "compile.compile")


def bad_values(kind: str, low, high) -> dict[str, str]:
    """Override values outside a setting's range, each a distinct kind of mistake."""
    values = {"nan": "nan", "a word": "abc", "a list": "[1,2]", "true": "true"}
    if kind == "int":
        values["a fraction"] = str(low + 0.5)
        values["below"] = str(low - 1)
    else:
        values["below"] = str(low if kind == "open" else low - 0.5)
        values["inf"] = "inf"
    if high is not None:
        values["above"] = str(high + 1)
    return values


def _recipe_cases() -> None:
    from hydra import compose, initialize_config_dir

    from recipes.run.checks import check_dqn_config, check_td3_config

    def checked(config_dir: Path, name: str, check, override: str):
        def call():
            with initialize_config_dir(config_dir=str(config_dir), version_base="1.3"):
                cfg = compose(name, overrides=[override])
            check(cfg)

        return call

    for recipe, config_dir, name, check, settings, names, flags in [
        ("td3_ebnn", CONFIG / "td3", "td3_ebnn", check_td3_config, TD3_SETTINGS, TD3_NAMES, TD3_FLAGS),
        ("dqn_ebnn", CONFIG, "dqn_ebnn", check_dqn_config, DQN_SETTINGS, DQN_NAMES, DQN_FLAGS),
    ]:  # fmt: skip
        for key, (kind, low, high) in settings.items():
            for label, value in bad_values(kind, low, high).items():
                add(f"{recipe}.py {key}={value} ({label})", checked(config_dir, name, check, f"{key}={value}"),
                    ValueError, re.escape(f"{key} must be"))  # fmt: skip
        for key, value in names.items():
            add(f"{recipe}.py {key}={value}", checked(config_dir, name, check, f"{key}={value}"), ValueError,
                re.escape(f"{key} must be one of"))  # fmt: skip
        for key in flags:
            add(f"{recipe}.py {key}=maybe", checked(config_dir, name, check, f"{key}=maybe"), ValueError,
                re.escape(f"{key} must be true or false"))  # fmt: skip


def _all_cases() -> dict:
    if not CASES:
        _continuous_cases()
        _mage_model_cases()
        _ebnn_loss_cases()
        _curvature_cases()
        _estimator_cases()
        _discrete_cases()
        _state_action_model_cases()
        _load_cases()
        _explainer_cases()
        _trust_cases()
        _recipe_cases()
    return CASES


_NAMES = list(_all_cases())


@pytest.mark.parametrize("name", _NAMES)
def test_bad_input_is_refused_clearly(name):
    call, error, match = CASES[name]
    kind, happened = classify(call, error, match)
    names = error.__name__ if isinstance(error, type) else " or ".join(e.__name__ for e in error)
    assert kind == "clear", f"{name}: {kind} ({happened}); wanted {names} matching {match!r}"


def test_the_census_tries_more_cases_than_the_issue_did():
    assert len(CASES) > 238


def census() -> Counter:
    """Each case classified; prints the unclear and silent ones and the counts per surface."""
    counts, per_surface = Counter(), {}
    for name, (call, error, match) in CASES.items():
        kind, happened = classify(call, error, match)
        counts[kind] += 1
        surface = re.split(r"[:( ]", name, maxsplit=1)[0]
        per_surface.setdefault(surface, Counter())[kind] += 1
        if kind != "clear":
            print(f"{kind:8s} {name}: {happened[:160]}")
    print(f"\n{'surface':28s} {'cases':>5s} {'clear':>5s} {'unclear':>7s} {'silent':>6s}")
    for surface, c in per_surface.items():
        print(f"{surface:28s} {sum(c.values()):5d} {c['clear']:5d} {c['unclear']:7d} {c['silent']:6d}")
    print(f"{'all':28s} {sum(counts.values()):5d} {counts['clear']:5d} {counts['unclear']:7d} {counts['silent']:6d}")
    return counts


if __name__ == "__main__":
    sys.exit(0 if not (census() - Counter(clear=len(CASES))) else 1)


def test_value_checks_follow_the_librarys_switch():
    """Shapes are always checked; values (NaN, ranges) only where ``value_checks`` says, so an
    accelerator's hot path need not synchronise: with ``"never"`` a NaN batch reaches TorchRL."""
    from ebnn_rl.functional import value_checks

    nan_weights = edited(DATA_EDITS["priority_weight NaN"][0])
    with value_checks("never"):
        loss = whole_loss(CONTINUOUS["EBNNTD3Loss"](), nan_weights())
        assert torch.isnan(loss)
        with pytest.raises(ValueError, match="priority_weight"):  # a shape is still checked
            whole_loss(CONTINUOUS["EBNNTD3Loss"](), edited(DATA_EDITS["priority_weight wrong size"][0])())
    with value_checks("always"), pytest.raises(ValueError, match="priority_weight"):
        whole_loss(CONTINUOUS["EBNNTD3Loss"](), nan_weights())
