"""Every module moves whole with .to() (no tensor left in a plain attribute), computes in a second
dtype, and the explainer, estimator and loss run under torch.compile (CPU)."""

from __future__ import annotations

import threading

import pytest
import torch
from tensordict import TensorDict

from ebnn_rl import functional as F
from ebnn_rl import keys
from ebnn_rl.estimators import PrecomputedTargets, TDLambdaSlopeEstimator
from ebnn_rl.instance_q import LocalQuadraticQ
from ebnn_rl.models import ActionModels, AngleEncoding
from ebnn_rl.objectives import EBNNLoss
from ebnn_rl.transforms import AccuracyWeighting, ModelJacobianExplainer


def q_net():
    torch.manual_seed(0)
    return torch.nn.Sequential(torch.nn.Linear(4, 16), torch.nn.Tanh(), torch.nn.Linear(16, 5))


def episode(T=8, seed=0):
    gen = torch.Generator().manual_seed(seed)
    done = torch.zeros(T, 1, dtype=torch.bool)
    done[-1] = True
    return TensorDict(
        {
            "observation": torch.randn(T, 4, generator=gen),
            "action": torch.nn.functional.one_hot(torch.arange(T) % 5, 5),
            "next": {"observation": torch.randn(T, 4, generator=gen), "reward": torch.randn(T, 1, generator=gen),
                     "done": done, "terminated": done},
        },
        [T],
    )  # fmt: skip


def modules():
    theory = ActionModels(4, 5, 12, angle_dims=(1, 3))
    q = LocalQuadraticQ(4, 5, angle_dims=(1, 3))
    q.add(torch.randn(20, 4), torch.arange(20) % 5, torch.randn(20, 1), torch.randn(20, 4), torch.rand(20, 1))
    return {
        "ActionModels": theory,
        "ModelJacobianExplainer": ModelJacobianExplainer(theory, max_prediction_error=1.0, state_scale=0.5),
        "AccuracyWeighting": AccuracyWeighting("lob"),
        "TDLambdaSlopeEstimator": TDLambdaSlopeEstimator(gamma=0.8, lmbda=0.7, value_network=q_net()),
        "EBNNLoss": EBNNLoss(q_net()),
        "LocalQuadraticQ": q,
    }


def stray_tensors(module: torch.nn.Module) -> list[str]:
    """Tensors a module holds outside its parameters and buffers: ``.to()`` would leave them behind."""
    out = []
    for path, m in module.named_modules():
        for name, value in vars(m).items():
            values = value.values() if isinstance(value, dict) and not name.startswith("_") else [value]
            if any(isinstance(v, torch.Tensor) and not isinstance(v, torch.nn.Parameter) for v in values):
                out.append(f"{path}.{name}")
    return out


@pytest.mark.parametrize("name", list(modules()))
def test_to_moves_every_tensor(name):
    module = modules()[name]
    assert stray_tensors(module) == []  # main: the explainer's state_scale, LocalQuadraticQ's memory
    module.to(torch.float64)
    assert all(t.dtype == torch.float64 for t in [*module.parameters(), *module.buffers()] if t.is_floating_point())
    module.to("meta")
    assert all(t.device.type == "meta" for t in [*module.parameters(), *module.buffers()])


def test_the_local_quadratic_fit_stays_float64_under_a_cast():
    q, obs = modules()["LocalQuadraticQ"], torch.randn(3, 4)
    expected = q.action_values(obs)
    q.double().float()  # main: the fit's float64 constants cast to float32, then a dtype error in the fit
    torch.testing.assert_close(q.action_values(obs), expected)


def test_float64_end_to_end():
    theory = ActionModels(4, 5, 12, angle_dims=(1, 3)).double()
    td = episode().apply(lambda x: x.double() if x.is_floating_point() else x)
    td = AccuracyWeighting("lob")(ModelJacobianExplainer(theory, max_prediction_error=1.0).double()(td))
    q = LocalQuadraticQ(4, 5, angle_dims=(1, 3)).double()
    q.add(td["observation"], td["action"], torch.zeros(8, 1), torch.zeros(8, 4), torch.ones(8, 1))
    TDLambdaSlopeEstimator(gamma=0.8, lmbda=0.7, value_network=q.as_value_network())(td)
    assert td[keys.MODEL_JACOBIAN].dtype == td[keys.SLOPE_TARGET].dtype == q.states.dtype == torch.float64


def test_value_checks_follow_the_switch():
    bad = episode()
    bad["next", "observation"][2, 0] = float("nan")
    explainer = ModelJacobianExplainer(ActionModels(4, 5, 12, angle_dims=(1, 3)), max_prediction_error=1.0)
    with pytest.raises(ValueError, match="next_observation has NaN"):
        explainer(bad.clone())  # the default checks CPU tensors: no device sync to pay
    with F.value_checks("never"):
        assert torch.isnan(explainer(bad.clone())[keys.ACCURACY]).any()
    with pytest.raises(ValueError, match="mode must be one of"), F.value_checks("sometimes"):
        pass


def test_value_checks_are_set_per_thread():
    seen = []
    with F.value_checks("never"):
        other = threading.Thread(target=lambda: seen.append(F.checks_value(torch.zeros(1))))
        other.start()
        other.join()
        assert not F.checks_value(torch.zeros(1))
    assert seen == [True]  # the other thread kept the default: a module global would have leaked "never"


def test_explainer_estimator_and_loss_run_under_torch_compile():
    """Each matches eager; the estimator and the loss, the update's hot path, compile to one graph
    each (``fullgraph``: a graph break fails, as reading the value checks' context variable once
    did, which ran the compiled update of ``bench_update.py`` at 4x its eager time)."""
    torch._dynamo.reset()
    theory = ActionModels(4, 5, 12, angle_dims=(1, 3))
    explainer = ModelJacobianExplainer(theory, max_prediction_error=1.0)
    td = episode()
    inputs = (td["observation"], td["action"], td["next", "observation"], td["next", "reward"])
    compiled = torch.compile(explainer.explain)(*inputs)  # grouped by action: host reads, several graphs
    for key, value in explainer.explain(*inputs).items():
        torch.testing.assert_close(compiled[key], value)
    td = AccuracyWeighting("lob")(explainer(td))
    for lmbda in (0.0, 0.7):  # compiled, g_{t+1} by forward mode; TD(0) in closed form
        estimator = TDLambdaSlopeEstimator(gamma=0.8, lmbda=lmbda, value_network=q_net())
        torch.testing.assert_close(torch.compile(estimator.estimate, fullgraph=True)(td), estimator.estimate(td))
    estimator(td)
    for weighting in ("none", "lob"):
        # Tangent Prop differentiates through an input gradient: eager takes it by double backward,
        # which aot_autograd does not support; compiled, the loss takes it by forward mode (jvp)
        torch.manual_seed(0)  # bearings encoded, as the recipes' networks (its index_select once crashed inductor)
        net = torch.nn.Sequential(
            AngleEncoding(4, (1, 3)), torch.nn.Linear(6, 16), torch.nn.Tanh(), torch.nn.Linear(16, 5)
        )
        loss = EBNNLoss(net, weighting=weighting, delay_value=False)
        loss.make_value_estimator(PrecomputedTargets())
        compiled_loss = torch.compile(loss, fullgraph=True)
        for batch in (td, td[:5]):  # a second size recompiles with dynamic shapes (a slice sampler's batches)
            grads = []
            for fn in (compiled_loss, loss):  # inductor, then eager
                out = fn(batch.clone())
                loss.zero_grad()
                (out["loss_value"] + out["loss_slope"]).backward()
                grads.append((out, [p.grad.clone() for p in loss.parameters()]))
            (out, compiled), (ref, eager) = grads
            torch.testing.assert_close(out["loss_value"], ref["loss_value"])
            torch.testing.assert_close(out["loss_slope"], ref["loss_slope"])
            for a, b in zip(compiled, eager):
                torch.testing.assert_close(a, b)


def test_curvature_targets_and_loss_run_under_torch_compile(monkeypatch):
    """Compiled, the bootstrap's Hessian and the loss's Hessian-vector product are taken by forward
    mode (no double backward under aot_autograd): the same numbers and gradients as eager's."""
    torch._dynamo.reset()
    monkeypatch.setattr(torch._inductor.config, "fallback_random", True)  # the loss's v_t: eager's draws
    explainer = ModelJacobianExplainer(ActionModels(4, 5, 12, angle_dims=(1, 3)), max_prediction_error=1.0,
                                       curvature=True)  # fmt: skip
    td = AccuracyWeighting("lob", curvature=True)(explainer(episode()))
    td[keys.CURVATURE_WEIGHT] = torch.ones_like(td[keys.CURVATURE_WEIGHT])  # trusted: the loss is not 0
    estimator = TDLambdaSlopeEstimator(gamma=0.8, lmbda=0.7, value_network=q_net(), curvature=True)
    for got, want in zip(torch.compile(estimator.estimate, fullgraph=True)(td), estimator.estimate(td)):
        torch.testing.assert_close(got, want, atol=1e-5, rtol=1e-4)
    estimator(td)
    torch.manual_seed(0)
    net = torch.nn.Sequential(AngleEncoding(4, (1, 3)), torch.nn.Linear(6, 16), torch.nn.Tanh(), torch.nn.Linear(16, 5))
    loss = EBNNLoss(net, delay_value=False, curvature_coef=0.1)
    loss.make_value_estimator(PrecomputedTargets())
    results = []
    for fn in (torch.compile(loss, fullgraph=True), loss):  # inductor, then eager
        torch.manual_seed(1)
        out = fn(td.clone())
        loss.zero_grad()
        sum(v for k, v in out.items() if k.startswith("loss_")).backward()
        results.append((out["loss_curvature"].detach(), [p.grad.clone() for p in loss.parameters()]))
    (compiled, compiled_grads), (eager, eager_grads) = results
    assert eager > 0
    torch.testing.assert_close(compiled, eager)
    for a, b in zip(compiled_grads, eager_grads):
        torch.testing.assert_close(a, b)


DEVICES = ["cpu", *(["cuda"] if torch.cuda.is_available() else [])]


@pytest.mark.parametrize("device", DEVICES)
def test_planning_and_refinement_in_the_theorys_device_and_dtype(device):
    from test_planning import library_pieces

    from ebnn_rl.planning import DynaImagination, LookaheadPolicy
    from ebnn_rl.refinement import TheoryRefinement

    theory, q, real = library_pieces(torch.float64, device)
    dyna = DynaImagination(theory, q.action_values, rollouts=4, horizon=3, num_actions=5, terminal_reward=0.5)
    imagined = dyna(real["observation"], epsilon=0.5, first_traj_id=0)  # main: CPU tensors beside the theory's
    assert imagined.device.type == device and imagined["observation"].dtype == torch.float64
    assert all(t.device.type == device for t in imagined.values(True, True))
    policy = LookaheadPolicy(theory, q.action_values, 2, gamma=0.8, num_actions=5, terminal_reward=0.5)
    assert policy(real[:3].select("observation"))["action_value"].dtype == torch.float64
    refinement = TheoryRefinement(theory, real, prior=theory.metadata.get("prior", 1.0), steps=5, batch_size=16)
    before = [w.detach().clone() for w in theory.weights]
    refinement.refine(real)
    assert all(w.dtype == torch.float64 and w.device.type == device for w in theory.weights)
    assert any(not torch.equal(a, w) for a, w in zip(before, theory.weights))  # it refitted
