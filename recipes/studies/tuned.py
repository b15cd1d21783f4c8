"""The setting a tuning sweep kept, as Hydra overrides for the next step of the study.

python recipes/studies/tuned.py multirun/tune_inductive    # -> learner.inductive_neighbours=40 learner.ridge=0.1
"""

from __future__ import annotations

import sys

from recipes.studies import common as R


def main(argv: list[str]) -> None:
    if len(argv) != 1:
        raise SystemExit("usage: python recipes/studies/tuned.py <tuning sweep directory>")
    kept = R.kept_setting(R.load_runs(argv))
    print(" ".join(f"{key}={value}" for key, value in kept.items()))


if __name__ == "__main__":
    main(sys.argv[1:])
