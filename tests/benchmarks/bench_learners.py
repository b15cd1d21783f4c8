"""LocalQuadraticQ queries per second at several memory sizes, and EBNNLoss forward + backward
time per batch against the value-only loss, in one run.

    python tests/benchmarks/bench_learners.py [--threads 2] [--queries 4096] [--batch 256]
"""

from __future__ import annotations

import argparse

import torch
from _timing import timed
from tensordict import TensorDict

from ebnn_rl import keys
from ebnn_rl.estimators import PrecomputedTargets
from ebnn_rl.instance_q import LocalQuadraticQ
from ebnn_rl.objectives import EBNNLoss

TARGETS = {10_000: 50_000, 50_000: 20_000}  # the speed issue's queries/s per instances per action


def bench_instance_q(sizes, n_queries: int, repeats: int) -> None:
    print(f"LocalQuadraticQ, {n_queries} queries, values and gradients for all 5 actions (l = 3, k = 9)")
    head = ("KD-tree q/s", "boxsize q/s", "brute q/s", "KD / brute", "fits alone q/s", "KD / target")
    print(f"{'instances/action':>17s}" + "".join(f"{h:>16s}" for h in head))
    torch.manual_seed(0)  # the same memories and queries in every run
    queries = torch.rand(n_queries, 4) * torch.tensor([2.0, 6.28, 2.0, 6.28]) - torch.tensor([0.0, 3.14, 0.0, 3.14])
    for size in sizes:
        q = LocalQuadraticQ(4, 5, angle_dims=(1, 3), feature_scale=torch.tensor([0.3, 1.0, 0.3, 1.0]))
        n = size * 5
        obs = torch.rand(n, 4) * torch.tensor([2.0, 6.28, 2.0, 6.28]) - torch.tensor([0.0, 3.14, 0.0, 3.14])
        q.add(obs, torch.arange(n) % 5, torch.randn(n, 1), torch.randn(n, 4), torch.rand(n, 1))
        q.evaluate(queries[:1])  # builds the index once, as after every change of the memory
        neighbours = q._brute_force_neighbours(queries)
        kd = timed(lambda q=q: q.evaluate(queries), repeats)
        coords = q._search_coordinates(queries)
        assert torch.equal(q._neighbours(coords), q._neighbours(coords, periodic=True)), "the copies are not exact"
        periodic = timed(  # the same fits on cKDTree's own periodic search (boxsize) instead of the copies
            lambda q=q: q._fit_all(queries, q._neighbours(q._search_coordinates(queries), periodic=True)), repeats
        )
        brute = timed(
            lambda q=q: q._fit_all(queries, q._brute_force_neighbours(queries)), 1 if size > 1000 else repeats
        )
        fits = timed(lambda q=q, nb=neighbours: q._fit_all(queries, nb), repeats)
        rates = (f"{n_queries / kd:,.0f}", f"{n_queries / periodic:,.0f}", f"{n_queries / brute:,.0f}")
        target = f"{n_queries / kd / TARGETS[size]:.2f}x of {TARGETS[size]:,}" if size in TARGETS else "-"
        cells = (*rates, f"{brute / kd:.2f}x", f"{n_queries / fits:,.0f}", target)
        print(f"{size:17,d}" + "".join(f"{c:>16s}" for c in cells))
        build = timed(lambda q=q: (setattr(q, "_trees", None), q._index()), repeats)
        print(f"{'':17s} index rebuild after a change of the memory: {1e3 * build:.1f} ms")


def bench_loss(batch: int, repeats: int) -> None:
    torch.manual_seed(0)
    net = torch.nn.Sequential(
        torch.nn.Linear(4, 64), torch.nn.Tanh(), torch.nn.Linear(64, 64), torch.nn.Tanh(), torch.nn.Linear(64, 5)
    )
    td = TensorDict(
        {
            "observation": torch.randn(batch, 4),
            "action": torch.nn.functional.one_hot(torch.randint(5, (batch,)), 5),
            keys.VALUE_TARGET: torch.randn(batch, 1),
            keys.SLOPE_TARGET: torch.randn(batch, 4),
            keys.SLOPE_WEIGHT: torch.rand(batch, 1),
        },
        batch_size=[batch],
    )
    results = {}
    for weighting in ("none", "lob"):
        loss = EBNNLoss(net, weighting=weighting, delay_value=False)
        loss.make_value_estimator(PrecomputedTargets())  # targets given: only E6 itself is timed

        def step(loss=loss):
            out = loss(td)
            (out["loss_value"] + out["loss_slope"]).backward()

        results[weighting] = timed(step, repeats)
    print(f"\nEBNNLoss forward + backward, batch {batch}, MLP 4-64-64-5")
    print(f"{'value only (weighting=none)':32s} {results['none'] * 1e3:8.3f} ms")
    ratio = results["lob"] / results["none"]
    print(f"{'value + slope (weighting=lob)':32s} {results['lob'] * 1e3:8.3f} ms   ({ratio:.2f}x)")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--queries", type=int, default=4096)
    parser.add_argument("--batch", type=int, default=256)
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    bench_instance_q((1_000, 10_000, 50_000), args.queries, args.repeats)
    bench_loss(args.batch, max(args.repeats, 50))


if __name__ == "__main__":
    main()
