"""Explained transitions per second: the batched explainer against a per-transition autograd
loop and against a plain forward pass of the models, side by side in one run.

    python tests/benchmarks/bench_explainer.py [--batch 65536] [--threads 2] [--repeats 5]

The models are an untrained 12-hidden-unit theory (speed does not depend on the weights). The
loop is timed on ``--loop`` transitions and reported per transition.
"""

from __future__ import annotations

import argparse

import torch
from _timing import timed
from tensordict import TensorDict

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

    def forward():
        with torch.no_grad():
            models(obs, action)

    def loop():
        for i in range(args.loop):
            a = action[i : i + 1]
            torch.autograd.functional.jacobian(lambda s, a=a: torch.cat(models(s, a), -1), obs[i : i + 1])

    rates = {
        "explainer (E1 + E2, batched)": n / timed(lambda: explainer(td.clone(False)), args.repeats),
        "per-transition autograd loop": args.loop / timed(loop, max(1, args.repeats // 2)),
        "forward pass only": n / timed(forward, args.repeats),
    }
    explained = rates["explainer (E1 + E2, batched)"]
    print(f"batch {n:,} mixed-action transitions, {args.threads} threads")
    print(f"{'':32s} {'transitions/s':>14s} {'explainer / this':>17s}")
    for name, rate in rates.items():
        print(f"{name:32s} {rate:14,.0f} {explained / rate:17.2f}x")


if __name__ == "__main__":
    main()
