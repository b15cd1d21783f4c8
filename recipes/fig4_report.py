"""Aggregation of training-run directories into the paper's Fig. 4: curves, statistics, claims.

Pure functions over run records; ``recipes/fig4.py`` reads the config and writes the files.
Statistics across seeds follow Agarwal et al. (2021): ``rliable``'s interquartile mean with
stratified-bootstrap confidence intervals.
"""

from __future__ import annotations

import csv
import math
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml

from ebnn_rl._utils import atomic_write, flatten, matches


@dataclass
class Run:
    learner: str
    weighting: str
    theory_size: int
    seed: int
    episodes: np.ndarray
    success: np.ndarray
    settings: dict = field(default_factory=dict)

    @property
    def condition(self) -> tuple:
        # the inductive learner ignores its theory: all its runs are one condition
        return (self.learner, self.weighting, None if self.weighting == "none" else self.theory_size)


def load_runs(sweep_dirs) -> list[Run]:
    """Every ``<dir>/**/metrics.csv`` with its ``.hydra/config.yaml`` (or ``config.yaml``) beside it."""
    runs = []
    for sweep in sweep_dirs:
        for metrics in sorted(Path(sweep).rglob("metrics.csv")):
            folder = metrics.parent
            config_path = folder / ".hydra" / "config.yaml"
            if not config_path.exists():
                config_path = folder / "config.yaml"
            if not config_path.exists():
                raise FileNotFoundError(f"{folder} has metrics.csv but no .hydra/config.yaml")
            cfg = yaml.safe_load(config_path.read_text())
            with open(metrics) as f:
                rows = list(csv.DictReader(f))
            runs.append(
                Run(
                    learner=cfg["learner"]["name"],
                    weighting=cfg["weighting"],
                    theory_size=int(cfg["theory_size"]),
                    seed=int(cfg["seed"]),
                    episodes=np.array([int(r["episode"]) for r in rows]),
                    success=np.array([float(r["success_rate"]) for r in rows]),
                    settings=cfg,
                )
            )
    if not runs:
        raise FileNotFoundError(f"no run directories (metrics.csv) under {list(map(str, sweep_dirs))}")
    return runs


def window_average(curve: np.ndarray, window: int) -> np.ndarray:
    """Centred moving average over ``window`` evaluation points, truncated at the ends.

    Centred, not trailing: a trailing window lags a fast-rising curve and so would penalise the
    faster learner in 'episodes to x%'.
    """
    if window <= 1:
        return curve.astype(float)
    half = window // 2
    values = curve.astype(float)
    return np.array([values[max(0, i - half) : i + half + 1].mean() for i in range(len(values))])


def group(runs: list[Run]) -> dict[tuple, list[Run]]:
    """Runs by condition. The inductive learner ignores its theory, so a sweep that ran it with
    several theories ran the same seeds more than once: one run per seed is kept (the largest
    theory's), lest duplicates pass for more seeds."""
    groups = defaultdict(list)
    inductive = {}
    for run in runs:
        if run.weighting == "none":
            key = (run.learner, run.seed)
            if key not in inductive or run.theory_size > inductive[key].theory_size:
                inductive[key] = run
        else:
            groups[run.condition].append(run)
    for run in inductive.values():
        groups[run.condition].append(run)
    for condition, members in groups.items():
        differing = settings_that_differ(members)
        if differing:
            raise ValueError(
                f"runs of {condition} were made with different settings ({'; '.join(differing)}): they are not one "
                "condition; aggregate them apart (one fig4.py call per setting)"
            )
        grid = members[0].episodes
        if any(not np.array_equal(m.episodes, grid) for m in members):
            raise ValueError(f"runs of {condition} were evaluated at different episodes")
    return dict(groups)


# Settings that do not change what a run computes, and the inductive learner's unused theory.
_NOT_A_CONDITION = ("seed", "run_dir", "resume", "progress", "checkpoint_every", "logging.", "hydra.")
_UNUSED_BY_INDUCTIVE = ("theory_size", "theory.", "explain.")


def settings_that_differ(members: list[Run]) -> list[str]:
    """``"key: v1, v2"`` for every saved setting in which runs of one condition differ."""
    flat = [flatten(m.settings) for m in members]
    ignored = _NOT_A_CONDITION + (_UNUSED_BY_INDUCTIVE if members[0].weighting == "none" else ())
    keys = sorted({k for f in flat for k in f if not matches(k, ignored)})
    out = []
    for key in keys:
        values = {repr(f.get(key, "<absent>")) for f in flat}
        if len(values) > 1:
            out.append(f"{key}: {', '.join(sorted(values))}")
    return out


@dataclass
class Curve:
    episodes: np.ndarray
    iqm: np.ndarray
    low: np.ndarray
    high: np.ndarray
    seeds: int


def aggregate(members: list[Run], window: int, reps: int, seed: int = 0) -> Curve:
    """IQM over seeds of the window-averaged curves, with 95% stratified-bootstrap intervals."""
    from rliable import library as rly
    from rliable import metrics

    scores = np.stack([window_average(m.success, window) for m in members])  # [seeds, evals]

    def iqm_per_point(x):
        return np.array([metrics.aggregate_iqm(x[:, [t]]) for t in range(x.shape[1])])

    np.random.seed(seed)  # noqa: NPY002  (rliable draws its bootstrap from numpy's global generator)
    point, interval = rly.get_interval_estimates({"c": scores}, iqm_per_point, reps=reps)
    return Curve(members[0].episodes, point["c"], interval["c"][0], interval["c"][1], len(members))


def episodes_to(curve: Curve, threshold: float) -> float:
    """First evaluated episode at which the aggregate curve reaches ``threshold`` (NaN if never)."""
    hits = np.flatnonzero(curve.iqm >= threshold)
    return float(curve.episodes[hits[0]]) if len(hits) else math.nan


def area(curve: Curve) -> float:
    """Area under the success curve over the episodes, normalised by their span (in [0, 1])."""
    x, y = curve.episodes.astype(float), curve.iqm
    return float(np.trapezoid(y, x) / (x[-1] - x[0])) if len(x) > 1 else float(y[0])


def spearman(x, y) -> float:
    from scipy.stats import spearmanr

    return float(spearmanr(x, y).statistic)


@dataclass
class Claims:
    rows: list[dict]
    headline: float
    text: list[str]


def check_claims(
    curves: dict[tuple, Curve], theory_error: dict[int, float], learner: str = "local_quadratic"
) -> Claims:
    """The paper's four claims, each as numbers and a verdict."""
    inductive = curves[(learner, "none", None)]
    sizes = sorted(s for (lrn, w, s) in curves if lrn == learner and w == "lob")
    best, weakest = sizes[-1], sizes[0]
    lob = {s: curves[(learner, "lob", s)] for s in sizes}
    uniform = {s: curves[(learner, "uniform", s)] for s in sizes if (learner, "uniform", s) in curves}
    a_ind = area(inductive)
    text = []
    # (1) EBNN beats inductive learning
    beats = [s for s in sizes if area(lob[s]) > a_ind]
    e80_ind, e80_best = episodes_to(inductive, 0.8), episodes_to(lob[best], 0.8)
    headline = e80_ind / e80_best if e80_best > 0 else math.nan
    holds1 = area(lob[best]) > a_ind and (math.isnan(e80_ind) or e80_best < e80_ind)
    text.append(
        f"(1) EBNN beats inductive learning: {_verdict(holds1)}. With the most accurate "
        f"theory ({best}/action) EBNN reaches 80% after {_fmt(e80_best)} episodes against {_fmt(e80_ind)} "
        f"(ratio {headline:.2f}); area under the curve {area(lob[best]):.3f} against {a_ind:.3f}; "
        f"{len(beats)} of {len(sizes)} theories have a larger area than the inductive learner."
    )
    # (2) more accurate theories do better
    errors = [theory_error[s] for s in sizes]
    rho = spearman(errors, [area(lob[s]) for s in sizes])
    text.append(
        f"(2) More accurate theories do better: {_verdict(rho < -0.5)}. Spearman rank "
        f"correlation between held-out theory error and area under the LOB* curve: {rho:.2f} "
        f"(negative: lower error, larger area)."
    )
    # (3) with LOB*, the weakest theories end near the inductive curve
    gap = float(lob[weakest].iqm[-1] - inductive.iqm[-1])
    text.append(
        f"(3) With LOB*, EBNN degrades gracefully to the inductive curve: {_verdict(abs(gap) <= 0.1)}. "
        f"Final success with the weakest theory ({weakest}/action) {lob[weakest].iqm[-1]:.2f} against "
        f"inductive {inductive.iqm[-1]:.2f} (difference {gap:+.2f}; 'near' means within 0.10); area "
        f"{area(lob[weakest]):.3f} against {a_ind:.3f}."
    )
    # (4) without LOB*, weak theories mislead
    if weakest in uniform:
        worse = area(uniform[weakest]) < a_ind
        text.append(
            f"(4) Without LOB*, weak theories do worse than inductive learning: {_verdict(worse)}. "
            f"Area with uniform weights and the weakest theory {area(uniform[weakest]):.3f} against "
            f"inductive {a_ind:.3f} (with LOB*: {area(lob[weakest]):.3f})."
        )
    rows = []
    for (lrn, weighting, size), curve in sorted(curves.items(), key=lambda kv: (kv[0][0], kv[0][1], kv[0][2] or 0)):
        rows.append(
            {
                "learner": lrn,
                "weighting": weighting,
                "theory_size": "-" if size is None else size,
                "seeds": curve.seeds,
                "episodes_to_50": episodes_to(curve, 0.5),
                "episodes_to_80": episodes_to(curve, 0.8),
                "area": area(curve),
                "final": float(curve.iqm[-1]),
            }
        )
    return Claims(rows, headline, text)


def _verdict(holds: bool) -> str:
    return "holds" if holds else "does not hold"


def _fmt(x: float) -> str:
    return "never" if math.isnan(x) else f"{x:.0f}"


def plot_curves(curves: dict[tuple, Curve], learner: str, weighting: str, path: Path, title: str) -> None:
    """One curve per theory (colour: log training size), the inductive curve bold grey, bands:
    95% bootstrap intervals of the IQM."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    sizes = sorted(s for (lrn, w, s) in curves if lrn == learner and w == weighting)
    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    cmap = plt.get_cmap("viridis")
    logs = np.log([s for s in sizes]) if sizes else np.array([])
    span = (logs.max() - logs.min()) or 1.0 if len(logs) else 1.0
    for s, log in zip(sizes, logs):
        c = curves[(learner, weighting, s)]
        color = cmap((log - logs.min()) / span)
        ax.plot(c.episodes, c.iqm, color=color, lw=1.4, label=f"EBNN, {s}/action")
        ax.fill_between(c.episodes, c.low, c.high, color=color, alpha=0.12)
    ind = curves.get((learner, "none", None))
    if ind is not None:
        ax.plot(ind.episodes, ind.iqm, color="0.45", lw=3.5, label="inductive (no slopes)")
        ax.fill_between(ind.episodes, ind.low, ind.high, color="0.45", alpha=0.15)
    ax.set_xlabel("training episodes")
    ax.set_ylabel("success on the test starts (IQM over seeds)")
    ax.set_ylim(-0.02, 1.02)
    ax.set_title(title, fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="lower right", ncol=2)
    fig.tight_layout()
    with atomic_write(path, "wb") as f:
        fig.savefig(f, format="png", dpi=120)
    plt.close(fig)


def write_curves_csv(runs: list[Run], path: Path) -> None:
    with atomic_write(path, newline="") as f:
        writer = csv.writer(f)
        writer.writerow(["learner", "weighting", "theory_size", "seed", "episode", "success_rate"])
        for r in sorted(runs, key=lambda r: (r.learner, r.weighting, r.theory_size, r.seed)):
            for e, s in zip(r.episodes, r.success):
                writer.writerow([r.learner, r.weighting, r.theory_size, r.seed, int(e), float(s)])


def read_theory_errors(fig3c_csv: Path) -> dict[int, float]:
    """Held-out error of each theory, state + reward (``fig3c.csv``)."""
    with open(fig3c_csv) as f:
        return {
            int(r["examples_per_action"]): float(r["state_error"]) + float(r["reward_error"]) for r in csv.DictReader(f)
        }
