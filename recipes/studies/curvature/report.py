"""Curvature from explanations (the paper's open question d): EBNN with curvature targets against
EBNN with slopes only and the purely inductive learner, per learner and theory, from run
directories; every run's curve, a figure, and a summary whose verdicts are decided from intervals.

    bash recipes/studies/curvature/study.sh           # tuning, runs, this report
    python recipes/studies/curvature/report.py sweep_dirs=[multirun/curvature]

The slopes-only and inductive runs are Fig. 4's (``baseline_curves``: the committed
``fig4_curves.csv``, or a Fig. 4 sweep directory), made with the same protocol, seeds and budgets.
"""

from __future__ import annotations

import functools
from pathlib import Path

import hydra
import numpy as np
from omegaconf import DictConfig

from ebnn_rl.io import atomic_write
from recipes.outputs import pyplot, refuse_overwrite, save_figure
from recipes.studies import common as R

CURVATURE = "lob_curvature"  # the condition's weighting label: LOB* slopes and LOB*² curvature


@hydra.main(config_path="../../config", config_name="curvature", version_base="1.3")
def main(cfg: DictConfig) -> None:
    out = Path(cfg.results_dir)
    refuse_overwrite(out / "curvature.md", cfg.overwrite, "the curvature study's results")
    runs = curvature_runs(cfg.sweep_dirs)
    baseline = baseline_runs(cfg.baseline_curves)
    groups = R.group([*runs, *baseline], sort=True)
    scored = {cond: R.scores(members, cfg.window) for cond, members in groups.items()}
    out.mkdir(parents=True, exist_ok=True)
    R.write_curves_csv(runs, out / "curvature_curves.csv")
    tuning = R.tuning_table(R.load_runs(cfg.tuning_dirs)) if cfg.tuning_dirs else []
    rows = comparisons(scored, cfg.reps)
    plot(rows, R.read_theory_errors(Path(cfg.fig3c)), out / "curvature.png")
    with atomic_write(out / "curvature.md") as f:
        f.write(summary(rows, tuning, len(runs), cfg))
    print((out / "curvature.md").read_text())


def curvature_runs(sweep_dirs) -> list[R.Run]:
    """The curvature sweeps' finished runs, labelled :data:`CURVATURE` (their own condition beside
    Fig. 4's LOB* runs); a run without curvature among them is refused."""
    runs, unfinished = R.finished(R.load_runs(sweep_dirs))
    if unfinished:  # a report made while the sweep runs: the finished runs, and it says so
        print(f"left out {len(unfinished)} unfinished runs (their sweep is still running?)")
    for run in runs:
        coef = run.settings["learner"].get("curvature_coef", 0.0)
        if not coef or run.weighting != "lob":
            raise ValueError(f"{run.folder}: not a curvature run (weighting {run.weighting}, curvature_coef {coef})")
        run.weighting = CURVATURE
    return runs


def baseline_runs(paths) -> list[R.Run]:
    """Fig. 4's slopes-only (LOB*) and inductive runs: from curves CSVs or sweep directories."""
    paths = [paths] if isinstance(paths, str) else list(paths)
    runs = []
    for path in map(Path, paths):
        runs += R.load_curves([path]) if path.suffix == ".csv" else R.load_runs([path])
    return [r for r in runs if r.weighting in ("lob", "none")]


def comparisons(scored: dict, reps: int, *, full: bool = True) -> list[dict]:
    """Per learner and theory: curvature − slopes only with its 95% interval and verdict; with
    ``full`` also the three conditions' areas, curvature − inductive and episodes to 80%."""
    est = functools.partial(R.estimate, reps=reps)
    gap = lambda x, y: est(lambda a, b: R.iqm(a) - R.iqm(b), x.area, y.area)  # noqa: E731
    rows = []
    for learner, _, size in sorted(k for k in scored if k[1] == CURVATURE):
        curv, slopes = scored[(learner, CURVATURE, size)], scored.get((learner, "lob", size))
        inductive = scored.get((learner, "none", None))
        if slopes is None or inductive is None:
            raise ValueError(f"no slopes-only or inductive runs of {learner} (theory {size}) to compare with")
        row = dict(learner=learner, theory=size, seeds=(len(curv.area), len(slopes.area)), vs_slopes=gap(curv, slopes))
        row["verdict"] = verdict(row["vs_slopes"])
        if full:
            row.update(curvature=est(R.iqm, curv.area), slopes=est(R.iqm, slopes.area),
                       inductive=est(R.iqm, inductive.area), vs_inductive=gap(curv, inductive),
                       to80=R.fmt_episodes(est(R.iqm, curv.to80), curv.censored80, 1),
                       to80_slopes=R.fmt_episodes(est(R.iqm, slopes.to80), slopes.censored80, 1))  # fmt: skip
        rows.append(row)
    return rows


def verdict(difference: R.Estimate) -> str:
    """Three-valued, from the interval: ``better``, ``worse``, or ``undecided`` where it straddles 0."""
    return "better" if difference.low > 0 else "worse" if difference.high < 0 else "undecided"


def answer(rows: list[dict]) -> str:
    """Open question (d) in one sentence: what the verdicts over every (learner, theory) say, and
    each learner's best-theory difference from slopes only with its interval."""
    counts = {v: sum(r["verdict"] == v for r in rows) for v in ("better", "undecided", "worse")}
    n = len(rows)
    if not counts["better"]:
        lead = "do not measurably help" + (f", and hurt in {counts['worse']} of {n} conditions" if counts["worse"]
                                           else f" in any of {n} conditions")  # fmt: skip
    else:
        lead = f"help in {counts['better']} of {n} conditions and hurt in {counts['worse']}"
    parts = []
    for learner in sorted({r["learner"] for r in rows}):
        mine = [r for r in rows if r["learner"] == learner]
        best = max(mine, key=lambda r: r["theory"])
        tally = ", ".join(f"{sum(r['verdict'] == v for r in mine)} {v}" for v in ("better", "undecided", "worse"))
        parts.append(f"{learner} {best['vs_slopes']} with the best theory ({tally} over its {len(mine)} theories)")
    return (f"Curvature targets extracted by explanation {lead} (learner x theory): against slopes only, IQM area "
            f"difference, 95% interval, " + "; ".join(parts) + ".")  # fmt: skip


def summary(rows: list[dict], tuning: list[str], n_runs: int, cfg: DictConfig) -> str:
    lines = [
        "# Curvature from explanations: EBNN with curvature targets against slopes only",
        "",
        f"{n_runs} curvature runs, beside Fig. 4's slopes-only (LOB*) and inductive runs ({cfg.baseline_curves}).",
        "Per run the normalised area under its test-success curve; per condition the IQM over seeds with its 95%",
        f"stratified-bootstrap interval ({cfg.reps:,} repetitions, each condition's seeds resampled on their own).",
        "A difference is 'better' or 'worse' where its interval excludes 0, 'undecided' where it straddles it.",
        "",
        f"**Answer to open question (d).** {answer(rows)}",
        "",
        "| learner | theory | seeds (curvature, slopes) | area, curvature | area, slopes only | area, inductive "
        "| curvature − slopes | verdict | curvature − inductive | episodes to 80%, curvature | slopes only |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        seeds = f"{r['seeds'][0]}, {r['seeds'][1]}"
        cells = [r["learner"], r["theory"], seeds, r["curvature"], r["slopes"], r["inductive"], r["vs_slopes"],
                 r["verdict"], r["vs_inductive"], r["to80"], r["to80_slopes"]]  # fmt: skip
        lines.append("| " + " | ".join(map(str, cells)) + " |")
    lines += ["", "## Protocol", "", *(f"- {n}" for n in cfg.get("notes", []))]
    if tuning:
        lines += ["", "## Settings tried (validation starts, never the test starts)", *tuning]
    return "\n".join(lines) + "\n"


def plot(rows: list[dict], errors: dict[int, float], path: Path) -> None:
    """Per learner, each theory's area against its held-out error: curvature, slopes only, and the
    inductive learner as a band (95% intervals throughout)."""
    plt = pyplot()
    learners = sorted({r["learner"] for r in rows})
    fig, axes = plt.subplots(1, len(learners), figsize=(5.8 * len(learners), 4.4), squeeze=False)
    for ax, learner in zip(axes[0], learners):
        mine = sorted((r for r in rows if r["learner"] == learner), key=lambda r: errors[r["theory"]])
        x = np.array([errors[r["theory"]] for r in mine])
        ind = mine[0]["inductive"]
        band = [x.min() / 1.3, x.max() * 1.3]
        ax.fill_between(band, ind.low, ind.high, color="0.45", alpha=0.2, lw=0)
        ax.plot(band, [ind.point] * 2, color="0.45", lw=3.0, label="inductive (no slopes)")
        for key, label, color, shift in (("slopes", "EBNN, slopes only", "tab:blue", 1 / 1.04),
                                         ("curvature", "EBNN, slopes + curvature", "tab:red", 1.04)):  # fmt: skip
            est = [r[key] for r in mine]
            y = np.array([e.point for e in est])
            err = np.array([[e.point - e.low for e in est], [e.high - e.point for e in est]])
            ax.errorbar(x * shift, y, yerr=err, color=color, marker="o", capsize=3, lw=1.2, label=label)
        below, previous = False, None  # a label close to the last one's error goes under its whisker instead
        for r, xi in zip(mine, x):
            below = previous is not None and xi / previous < 1.06 and not below
            at, offset, va = (min(r["curvature"].low, r["slopes"].low), -3, "top") if below else (
                max(r["curvature"].high, r["slopes"].high), 3, "bottom")  # fmt: skip
            ax.annotate(str(r["theory"]), (xi, at), textcoords="offset points", xytext=(0, offset), ha="center",
                        va=va, fontsize=7)  # fmt: skip
            previous = xi
        ax.set_xscale("log")
        ax.set_xlabel("theory's held-out error (state + reward MSE)")
        ax.set_ylabel("area under the curve (IQM, 95% interval)")
        ax.set_title(f"{learner}: curvature targets against slopes only (labels: examples per action)", fontsize=9)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="lower left")
    fig.tight_layout()
    save_figure(fig, path)


if __name__ == "__main__":
    main()
