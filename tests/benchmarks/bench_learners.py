"""LocalQuadraticQ queries per second at several memory sizes (fresh queries, replay's pattern,
acting on one observation), and EBNNLoss forward + backward time per batch against the
value-only loss, in one run.

    python tests/benchmarks/bench_learners.py [--threads 2] [--queries 4096] [--batch 256]
"""

from __future__ import annotations

import argparse
import contextlib
import time

import torch
from _timing import timed
from tensordict import TensorDict

from ebnn_rl import _small_fit, keys
from ebnn_rl.estimators import PrecomputedTargets
from ebnn_rl.instance_q import LocalQuadraticQ
from ebnn_rl.objectives import EBNNLoss

TARGETS = {10_000: 50_000, 50_000: 20_000}  # the speed issue's queries/s per instances per action


def bench_instance_q(sizes, n_queries: int, repeats: int) -> None:
    """Fresh queries (a new set each call, so no fit is kept from before), against the same fits
    on cKDTree's periodic search and on brute-force neighbours, and the fits alone."""
    print(f"LocalQuadraticQ, {n_queries} fresh queries, values and gradients for all 5 actions (l = 3, k = 9)")
    head = ("KD-tree q/s", "boxsize q/s", "brute q/s", "KD / brute", "fits alone q/s", "KD / target")
    print(f"{'instances/action':>17s}" + "".join(f"{h:>16s}" for h in head))
    queries = _states(n_queries, torch.Generator().manual_seed(0))  # the same memories and queries in every run
    for size in sizes:
        q = _memory(size)
        q.evaluate(queries[:1])  # builds the index once, as after every change of the memory
        neighbours = q._brute_force_neighbours(queries)
        fresh = iter(_states(n_queries * (repeats + 1), torch.Generator().manual_seed(size)).split(n_queries))
        kd = timed(lambda q=q, fresh=fresh: q.evaluate(next(fresh)), repeats)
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


def _memory(size: int, seed: int = 0, **kwargs) -> LocalQuadraticQ:
    """A memory of ``size`` random instances per action in the task's state box (seeded)."""
    gen = torch.Generator().manual_seed(seed)
    q = LocalQuadraticQ(4, 5, angle_dims=(1, 3), feature_scale=torch.tensor([0.3, 1.0, 0.3, 1.0]), **kwargs)
    n = size * 5
    q.add(_states(n, gen), torch.arange(n) % 5, torch.randn(n, 1, generator=gen), torch.randn(n, 4, generator=gen),
          torch.rand(n, 1, generator=gen))  # fmt: skip
    return q


def _states(n: int, gen) -> torch.Tensor:
    return torch.rand(n, 4, generator=gen) * torch.tensor([2.0, 6.28, 2.0, 6.28]) - torch.tensor([0.0, 3.14, 0.0, 3.14])


def bench_reuse(sizes, sweeps: int) -> None:
    """Replay's pattern: every stored state queried again after an episode adds 20 instances and
    every target is rewritten (slope weights kept): the kept fits against none kept
    (``cache_size=0``), the same memories side by side."""
    print("\nreplay sweeps: 20 new instances, all targets rewritten, every stored state queried again")
    print(f"{'instances/action':>17s}{'kept q/s':>14s}{'none kept q/s':>16s}{'kept / none':>14s}{'solved':>10s}")
    for size in sizes:
        kept, none = _memory(size), _memory(size, cache_size=0)
        gen = torch.Generator().manual_seed(1)
        times = {"kept": 0.0, "none": 0.0}
        solved = 0
        for sweep in range(sweeps + 1):
            new = (_states(20, gen), torch.randint(5, (20,), generator=gen), torch.randn(20, 1, generator=gen),
                   torch.randn(20, 4, generator=gen), torch.rand(20, 1, generator=gen))  # fmt: skip
            values = torch.randn(len(kept) + 20, 1, generator=gen)
            for name, q in (("kept", kept), ("none", none)):
                q.add(*new)
                q.set_targets(values, q.slopes.clone(), q.weights[:, None].clone())
                valid = int(q._cache.valid[: len(q._cache)].sum()) if len(q._cache) else 0
                start = time.perf_counter()
                q.evaluate(q.states[:4096])
                if sweep:  # the first sweep fills the cache
                    times[name] += time.perf_counter() - start
                    solved += (len(q._cache) * 5 - valid) if name == "kept" else 0
        n = min(len(kept), 4096) * sweeps
        print(f"{size:17,d}{n / times['kept']:14,.0f}{n / times['none']:16,.0f}"
              f"{times['none'] / times['kept']:13.2f}x{solved / (n * 5):10.1%}")  # fmt: skip


def bench_acting(sizes) -> None:
    """One fresh observation (acting), side by side: the small-batch numpy fits (neighbours by
    every distance up to ``BRUTE_FORCE`` instances per action, else the KD-trees) against the
    batched torch fits, with the cache empty, full (8,192 fits kept) and none."""
    brute = _small_fit.BRUTE_FORCE
    print(f"\none fresh observation (acting), ms; target 0.3 ms (numpy: brute force up to {brute} per action)")
    print(f"{'instances/action':>17s}{'numpy':>10s}{'torch':>10s}{'torch, full':>13s}{'none kept':>11s}"
          f"{'torch/numpy':>13s}{'numpy/target':>14s}")  # fmt: skip
    for size in sizes:
        q, full, none = _memory(size), _memory(size), _memory(size, cache_size=0)
        full.evaluate(_states(8192, torch.Generator().manual_seed(3)))  # 8,192 kept fits: the cache is full
        gen = torch.Generator().manual_seed(2)
        ms = {}
        for name, model, small in (("numpy", q, None), ("torch", q, 0), ("full", full, 0), ("none", none, 0)):
            obs = iter(_states(400, gen))
            with _small_batch(small):
                ms[name] = 1e3 * timed(lambda m=model, obs=obs: m.evaluate(next(obs)[None]), 150)
        cells = f"{ms['numpy']:10.3f}{ms['torch']:10.3f}{ms['full']:13.3f}{ms['none']:11.3f}"
        print(f"{size:17,d}{cells}{ms['torch'] / ms['numpy']:12.2f}x{ms['numpy'] / 0.3:13.2f}x")


@contextlib.contextmanager
def _small_batch(size):
    """``_small_fit.SMALL_BATCH`` set to ``size`` for the block (``None``: left as it is)."""
    before = _small_fit.SMALL_BATCH
    _small_fit.SMALL_BATCH = before if size is None else size
    try:
        yield
    finally:
        _small_fit.SMALL_BATCH = before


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
    parser.add_argument("--sweeps", type=int, default=5)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    bench_instance_q((1_000, 10_000, 50_000), args.queries, args.repeats)
    bench_reuse((500, 10_000), args.sweeps)
    bench_acting((240, 1_000, 10_000))
    bench_loss(args.batch, max(args.repeats, 50))


if __name__ == "__main__":
    main()
