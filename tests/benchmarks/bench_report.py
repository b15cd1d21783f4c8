"""The reports' bootstrap statistics: the recipes' IQM and probability of improvement against
rliable's own functions, inside the same rliable stratified bootstrap, side by side in one run.

    python tests/benchmarks/bench_report.py [--reps 2000] [--runs 10]

Each report (Fig. 4, model-based, lifelong) draws hundreds of 2,000-resample intervals, and the
statistic is called once per resample; the script checks that both give the same interval.
"""

from __future__ import annotations

import argparse

import numpy as np
from _timing import timed
from rliable import metrics

from recipes.studies import common as R


def rliable_iqm(x) -> float:
    return float(metrics.aggregate_iqm(np.asarray(x, float)))


def rliable_poi(x, y) -> float:
    return float(metrics.probability_of_improvement(np.asarray(x)[:, None], np.asarray(y)[:, None]))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--reps", type=int, default=2000)
    parser.add_argument("--runs", type=int, default=10)
    args = parser.parse_args()
    rng = np.random.default_rng(0)
    a, b = rng.uniform(0.6, 0.9, args.runs), rng.uniform(0.6, 0.9, args.runs)  # two conditions' areas
    cases = {
        "IQM difference": ((lambda x, y: R.iqm(x) - R.iqm(y)), (lambda x, y: rliable_iqm(x) - rliable_iqm(y))),
        "probability of improvement": (R.probability_of_improvement, rliable_poi),
    }
    print(f"one stratified-bootstrap interval ({args.reps} resamples, {args.runs} runs per condition), ms")
    print(f"{'statistic':28s}{'recipes':>10s}{'rliable':>10s}{'speed-up':>10s}")
    for name, (ours, theirs) in cases.items():
        results = [R.estimate(f, a, b, reps=args.reps) for f in (ours, theirs)]
        assert results[0] == results[1], f"{name}: {results}"
        fast, slow = (timed(lambda f=f: R.estimate(f, a, b, reps=args.reps), 3) for f in (ours, theirs))
        print(f"{name:28s}{1e3 * fast:10.1f}{1e3 * slow:10.1f}{slow / fast:9.1f}x")


if __name__ == "__main__":
    main()
