"""Synthetic run directories for the report tests: a run's saved config and metrics.csv (and
optionally timing.json), as recipes/train.py writes them."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import yaml

EPISODES = np.arange(0, 101, 10)


def write_run(
    folder: Path, *, learner="local_quadratic", weighting="lob", theory_size=8192, seed=0, success,
    settings=None, columns=None, seconds=None,
):  # fmt: skip
    """``settings`` are extra saved config entries (``planner``, ``task``, ...); ``columns`` extra
    metrics.csv columns, a list of values per evaluation each; ``seconds`` a timing.json."""
    folder.mkdir(parents=True)
    (folder / ".hydra").mkdir()
    cfg = {"learner": {"name": learner}, "weighting": weighting, "theory_size": theory_size, "seed": seed}
    cfg.update({"episodes": int(EPISODES[-1]), **(settings or {})})
    (folder / ".hydra" / "config.yaml").write_text(yaml.safe_dump(cfg))
    columns = columns or {}
    with open(folder / "metrics.csv", "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(["episode", "env_steps", "success_rate", "wall_time_s", *columns])
        for i, (e, s) in enumerate(zip(EPISODES, success)):
            writer.writerow([e, 10 * e, s, 0.1 * e, *(values[i] for values in columns.values())])
    if seconds is not None:
        (folder / "timing.json").write_text(json.dumps(seconds))


def ramp(reach_at: float, top: float = 1.0) -> np.ndarray:
    """Success rising linearly from 0 to ``top`` at episode ``reach_at``, then flat."""
    return np.clip(EPISODES / reach_at, 0, 1) * top
