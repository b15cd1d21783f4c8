"""The real-valued-action runs' report (issue 28): ``recipes/td3_ebnn.py`` run directories (their
``.hydra/config.yaml`` and TorchRL's CSV log ``scalars/eval/score.csv``) grouped by method and
theory, the curve's area and the frames to a score threshold per run, IQM over seeds with
rliable's stratified-bootstrap 95% intervals, and each method's area minus TD3's.

    python recipes/studies/continuous/report.py RUN_DIR [RUN_DIR ...] --out DIR [--threshold 0.8]
"""

from __future__ import annotations

import argparse
import csv
from pathlib import Path

import numpy as np
import yaml

from ebnn_rl.io import atomic_write
from recipes.studies import common as R


def method(cfg: dict) -> str:
    """``TD3``, ``EBNN-TD3`` (with its theory size; ``state slopes`` for the ablation), ``Dyna-TD3``, ``MAGE-TD3``."""
    e = cfg["ebnn"]
    if e["enabled"]:
        ablation = " (state slopes)" if e.get("action_slope_coef") == 0 else ""
        return f"EBNN-TD3{ablation}, theory {e['theory_size']}"
    for name, label in (("mage", "MAGE-TD3"), ("dyna", "Dyna-TD3")):
        if cfg.get(name, {}).get("enabled"):
            return f"{label}, theory {e['theory_size']}"
    return "TD3"


def load(run_dirs) -> dict[str, list[R.Run]]:
    """Every run below ``run_dirs`` as a :class:`recipes.studies.common.Run` over frames, by method."""
    out: dict[str, list[R.Run]] = {}
    for root in run_dirs:
        for config in sorted(Path(root).rglob(".hydra/config.yaml")):
            folder = config.parent.parent
            scores = list(folder.glob("*/scalars/eval/score.csv"))
            if len(scores) != 1:
                raise FileNotFoundError(
                    f"{folder} has {len(scores)} scalars/eval/score.csv, not one: not a finished run"
                )
            rows = [line.split(",") for line in scores[0].read_text().split()]
            cfg = yaml.safe_load(config.read_text())
            frames, score = (np.array([float(r[i]) for r in rows]) for i in (0, 1))
            if not len(frames) or frames[-1] < cfg["collector"]["total_frames"]:
                raise ValueError(
                    f"{folder} is unfinished (evaluated to {frames[-1:]} of {cfg['collector']['total_frames']} frames)"
                )
            run = R.Run(
                cfg["env"]["name"], method(cfg), cfg["ebnn"]["theory_size"], cfg["seed"], frames, score, cfg, folder
            )
            out.setdefault(method(cfg), []).append(run)
    return out


def report(by_method: dict[str, list[R.Run]], out: Path, threshold: float, reps: int = 2000) -> Path:
    """``continuous.md`` and ``continuous_curves.csv`` in ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    lines = [f"| method | seeds | area | frames to {threshold:g} | final score |", "|---|---|---|---|---|"]
    areas = {}
    for name, runs in sorted(by_method.items()):
        s = R.scores(runs, window=1)
        to = [R.run_episodes_to(r, threshold, 1) for r in runs]
        frames, censored = np.array([f for f, _ in to]), sum(c for _, c in to)
        areas[name] = s.area
        lines.append(
            f"| {name} | {len(runs)} | {R.estimate(R.iqm, s.area, reps=reps)} | "
            f"{R.fmt_episodes(R.estimate(R.iqm, frames, reps=reps), censored)} | "
            f"{R.estimate(R.iqm, s.final, reps=reps).fmt(2)} |"
        )
    if "TD3" in areas:
        lines += ["", "Area minus TD3's (IQM difference, joint 95% interval):", ""]
        for name, area in sorted(areas.items()):
            if name != "TD3":
                diff = R.estimate(lambda a, b: R.iqm(a) - R.iqm(b), area, areas["TD3"], reps=reps)
                lines.append(f"- {name}: {diff}")
    with atomic_write(out / "continuous.md") as f:
        f.write("\n".join(lines) + "\n")
    with atomic_write(out / "continuous_curves.csv", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(["method", "task", "theory_size", "seed", "frames", "score"])
        for name, runs in sorted(by_method.items()):
            for r in sorted(runs, key=lambda r: r.seed):
                writer.writerows(
                    [name, r.learner, r.theory_size, r.seed, int(x), y] for x, y in zip(r.episodes, r.success)
                )
    return out / "continuous.md"


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run_dirs", nargs="+")
    parser.add_argument("--out", required=True)
    parser.add_argument("--threshold", type=float, default=0.8)
    args = parser.parse_args(argv)
    print((report(load(args.run_dirs), Path(args.out), args.threshold)).read_text())


if __name__ == "__main__":
    main()
