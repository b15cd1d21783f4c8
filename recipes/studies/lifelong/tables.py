"""Lifelong EBNN's aggregation: runs by method, refinement, theory and task; the refined theory's
held-out error along the way; transfer totals; the two figures. ``recipes/studies/lifelong/report.py``
composes them; per-run scores and intervals are Fig. 4's (``recipes.studies.common``), grouping the
model-based study's (``model_based.tables``)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml

from recipes.outputs import pyplot, save_figure
from recipes.studies import common as R
from recipes.studies.model_based import tables as M

TASKS_DIR = Path(__file__).resolve().parents[2] / "config" / "task"
ORIGINAL = "navigation"


def task_names() -> dict[str, dict]:
    """``{name: task arguments}`` of every task in ``config/task`` (``navigation`` is ``{}``)."""
    return {p.stem: yaml.safe_load(p.read_text()) or {} for p in sorted(TASKS_DIR.glob("*.yaml"))}


def task_name(run: R.Run, names: dict[str, dict]) -> str:
    """The config/task entry whose arguments are the run's task (refused if none is)."""
    task = run.settings.get("task") or {}
    for name, kwargs in names.items():
        if _same(task, kwargs):
            return name
    raise ValueError(f"run {run.settings.get('run_dir')} has a task in no config/task file: {task}")


def _same(a: dict, b: dict) -> bool:
    return a.keys() == b.keys() and all(np.allclose(a[k], b[k]) for k in a)


def refinement(run: R.Run) -> str:
    return run.settings.get("refinement", {}).get("name", "none")


def key_of(names: dict[str, dict]):
    """The condition of a run: ``(learner, method, refinement, theory or None, task)``."""

    def key(run: R.Run) -> tuple:
        m = M.method(run)
        return (run.learner, m, refinement(run), None if m == "none" else run.theory_size, task_name(run, names))

    return key


@dataclass
class Condition:
    members: list
    scores: R.Scores
    area: R.Estimate
    to80: R.Estimate


def conditions(groups: dict[tuple, list], window: int, reps: int) -> dict[tuple, Condition]:
    out = {}
    for cond, members in groups.items():
        s = R.scores(members, window, interpolate=False)  # first evaluation at x, as its committed study was scored
        out[cond] = Condition(members, s, R.estimate(R.iqm, s.area, reps=reps), R.estimate(R.iqm, s.to80, reps=reps))
    return out


COMPONENTS = ("state", "reward")


def theory_error_at(members: list, episodes, reps: int, component: str = "state") -> dict[int, R.Estimate]:
    """The refined theory's held-out ``component`` error (``state``: mean squared error per
    entry of the next state; ``reward``: of the reward; on the run's own task), at each of
    ``episodes``: IQM over the runs with its interval (``metrics.csv``'s theory columns)."""
    if component not in COMPONENTS:
        raise ValueError(f"component must be one of {COMPONENTS}, got {component!r}")
    column = f"theory_{component}_error"
    by_run = [{int(r["episode"]): r.get(column) for r in _metrics_rows(m)} for m in members]  # each file read once
    out = {}
    for episode in episodes:
        values = [float(rows[episode]) for rows in by_run if rows.get(episode)]
        if values:
            out[episode] = R.estimate(R.iqm, values, reps=reps)
    return out


def _metrics_rows(run: R.Run) -> list[dict]:
    import csv

    with open(run.folder / "metrics.csv") as f:
        return list(csv.DictReader(f))


def total_episodes_to_80(per_task: list[Condition], reps: int) -> R.Estimate:
    """The sum over tasks of each task's IQM episodes to 80%, with a joint interval (each task's
    runs resampled independently)."""
    return R.estimate(lambda *xs: sum(R.iqm(x) for x in xs), *(c.scores.to80 for c in per_task), reps=reps)


def ratio_of_totals(a: list[Condition], b: list[Condition], reps: int) -> R.Estimate:
    """``total(a) / total(b)``, one joint interval over all the tasks' runs of both."""
    k = len(a)

    def stat(*xs):
        return sum(R.iqm(x) for x in xs[:k]) / sum(R.iqm(x) for x in xs[k:])

    return R.estimate(stat, *(c.scores.to80 for c in a), *(c.scores.to80 for c in b), reps=reps)


def plot_lifelong(curves: dict[tuple, R.Curve], errors: dict[tuple, dict], theories, path: Path) -> None:
    """Per theory: EBNN's curve with the frozen and the refined theory and the inductive curve
    (top); the refined theory's held-out error over the episodes against the frozen one (bottom)."""
    plt = pyplot()

    fig, axes = plt.subplots(2, len(theories), figsize=(3.6 * len(theories), 6.0), squeeze=False, sharex=True)
    styles = {"none": ("C0", "frozen theory"), "online": ("C1", "refined online")}
    for col, size in enumerate(theories):
        ax = axes[0][col]
        for ref, (color, label) in styles.items():
            c = curves.get(("lob", ref, size))
            if c is not None:
                ax.plot(c.episodes, c.iqm, color=color, lw=1.6, label=f"EBNN, {label} ({c.seeds} seeds)")
                ax.fill_between(c.episodes, c.low, c.high, color=color, alpha=0.15)
        ind = curves.get(("none", "none", None))
        if ind is not None:
            ax.plot(ind.episodes, ind.iqm, color="0.45", lw=2.5, label="inductive")
            ax.fill_between(ind.episodes, ind.low, ind.high, color="0.45", alpha=0.15)
        ax.set_title(f"theory of {size} examples/action", fontsize=10)
        ax.set_ylim(-0.02, 1.02)
        ax.grid(alpha=0.3)
        if col == 0:
            ax.set_ylabel("success on the test starts (IQM)")
            ax.legend(fontsize=7, loc="lower right")
        ax = axes[1][col]
        for component, color in zip(COMPONENTS, ("C1", "C3")):
            refined = errors.get(size, {}).get(component, {})
            if refined:
                eps = sorted(refined)
                ax.plot(
                    eps, [refined[e].point for e in eps], color=color, marker="o", ms=3, label=f"{component}, refined"
                )
                ax.fill_between(
                    eps, [refined[e].low for e in eps], [refined[e].high for e in eps], color=color, alpha=0.2
                )
            for name, value in errors.get(size, {}).get("references", {}).get(component, {}).items():
                ax.axhline(value, ls="--" if name == size else ":", lw=1, color=color)
        ax.set_yscale("log")
        ax.set_xlabel("training episodes")
        ax.grid(alpha=0.3)
        if col == 0:
            ax.set_ylabel("held-out error (IQM)")
            ax.legend(fontsize=6, loc="upper right", title="dashed: frozen; dotted: frozen 202", title_fontsize=6)
    fig.tight_layout()
    save_figure(fig, path)


def plot_transfer(table: dict[str, dict[str, Condition]], path: Path) -> None:
    """Episodes to 80% per task (IQM, 95% interval), a bar per method."""
    plt = pyplot()

    tasks = list(table)
    methods = [m for m in ("inductive", "EBNN, frozen theory", "EBNN, refined") if any(m in table[t] for t in tasks)]
    fig, ax = plt.subplots(figsize=(1.6 * len(tasks) + 2, 3.8))
    width = 0.8 / len(methods)
    for i, m in enumerate(methods):
        xs = [j + (i - (len(methods) - 1) / 2) * width for j, t in enumerate(tasks) if m in table[t]]
        cs = [table[t][m] for t in tasks if m in table[t]]
        y = [c.to80.point for c in cs]
        err = [[c.to80.point - c.to80.low for c in cs], [c.to80.high - c.to80.point for c in cs]]
        ax.bar(xs, y, width, yerr=err, capsize=2, label=m, color=("0.55", "C0", "C1")[i])
    ax.set_xticks(range(len(tasks)), tasks, fontsize=8)
    ax.set_ylabel("episodes to 80% success (IQM)")
    ax.set_title("transfer: one theory, trained on the original task", fontsize=10)
    ax.grid(alpha=0.3, axis="y")
    ax.legend(fontsize=7)
    fig.tight_layout()
    save_figure(fig, path)
