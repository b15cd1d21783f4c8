"""Explained transitions per second: the batched explainer against the way a TorchRL user would
write the Jacobians (``torch.func.vmap(jacfwd(functional_call(...)))`` over the stacked
per-action parameters), a per-transition autograd loop, and a plain forward pass of the
models, side by side in one run.

    python tests/benchmarks/bench_explainer.py [--batch 65536] [--threads 2] [--repeats 5]

The models are an untrained 12-hidden-unit theory (speed does not depend on the weights). The
loop is timed on ``--loop`` transitions and reported per transition. The ``torch.func`` line
computes the same E1 (prediction and Jacobians) and E2 (accuracy) as the explainer. "any
model" is the explainer's general path, for a model it has no closed form for: the same theory
passed as a plain ``model(observation, action)``, its Jacobians by one ``torch.func.jvp`` per
state entry.
"""

from __future__ import annotations

import argparse

import torch
from _timing import timed
from tensordict import TensorDict
from torch.func import jacfwd, vmap

from ebnn_rl import functional as F
from ebnn_rl.models import ActionModels
from ebnn_rl.transforms import ModelJacobianExplainer


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batch", type=int, default=65536)
    parser.add_argument("--loop", type=int, default=1000)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    models = ActionModels(4, 5, 12, angle_dims=(1, 3))
    n = args.batch
    obs, nxt = torch.randn(n, 4), torch.randn(n, 4)
    action = torch.nn.functional.one_hot(torch.randint(5, (n,)), 5)
    td = TensorDict(
        observation=obs, action=action, next=TensorDict(observation=nxt, reward=torch.zeros(n, 1)), batch_size=[n]
    )
    explainer = ModelJacobianExplainer(models, max_prediction_error=1.0)
    index = action.argmax(-1)

    def forward():
        with torch.no_grad():
            models(obs, action)

    def torch_func():
        # one sample's network, from its action's slice of the stacked parameters and normalisers
        def one(w0, b0, w1, b1, in_mean, in_std, out_mean, out_std, s):
            hidden = torch.tanh(((models.encode(s) - in_mean) / in_std) @ w0 + b0)
            out = (hidden @ w1 + b1) * out_std + out_mean
            nxt = s + out[:4]
            nxt = torch.where(models.angle_mask, F.wrap_angle(nxt), nxt)
            return torch.cat([nxt, out[4:]]), (nxt, out[4:])

        stacked = [*models.weights[:1], *models.biases[:1], *models.weights[1:], *models.biases[1:]]
        stacked += [models.in_mean, models.in_std, models.out_mean, models.out_std]
        with torch.no_grad():
            per_sample = [p.detach()[index] for p in stacked]
            jac, (pred, reward) = vmap(jacfwd(one, argnums=8, has_aux=True))(*per_sample, obs)
            F.one_step_accuracy((pred, reward), (nxt, td["next", "reward"]), 1.0, angle_dims=(1, 3))
        return jac

    def loop():
        for i in range(args.loop):
            a = action[i : i + 1]
            torch.autograd.functional.jacobian(lambda s, a=a: torch.cat(models(s, a), -1), obs[i : i + 1])

    # the explainer's general path: any model(observation, action) -> (next, reward), by jvp
    generic = ModelJacobianExplainer(lambda s, a: models(s, a), max_prediction_error=1.0, angle_dims=(1, 3))

    explained = explainer(td.clone(False))  # the ways agree before any is timed
    torch.testing.assert_close(torch_func()[:, :4], explained["ebnn", "model_jacobian"], atol=1e-5, rtol=1e-4)
    jac = generic(td.clone(False))["ebnn", "model_jacobian"]
    torch.testing.assert_close(jac, explained["ebnn", "model_jacobian"], atol=1e-5, rtol=1e-4)
    rates = {
        "explainer (E1 + E2, batched)": n / timed(lambda: explainer(td.clone(False)), args.repeats),
        "explainer, any model (jvp)": n / timed(lambda: generic(td.clone(False)), args.repeats),
        "torch.func vmap(jacfwd)": n / timed(torch_func, args.repeats),
        "per-transition autograd loop": args.loop / timed(loop, max(1, args.repeats // 2)),
        "forward pass only": n / timed(forward, args.repeats),
    }
    explained = rates["explainer (E1 + E2, batched)"]
    print(f"batch {n:,} mixed-action transitions, {args.threads} threads")
    print(f"{'':32s} {'transitions/s':>14s} {'explainer / this':>17s}")
    for name, rate in rates.items():
        print(f"{name:32s} {rate:14,.0f} {explained / rate:17.2f}x")
    print(f"explainer time / forward time: {rates['forward pass only'] / explained:.2f}x (target <= 4x)")


if __name__ == "__main__":
    main()
