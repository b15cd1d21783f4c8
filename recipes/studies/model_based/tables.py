"""The model-based study's aggregation: runs by method (EBNN with LOB* or uniform weights, Dyna,
lookahead, the inductive learner), theory and noise; per-run scores with rliable intervals;
pairwise decisions per theory; the pure-planning limit; cost per episode; the figure.
``recipes/studies/model_based/report.py`` composes them; per-run scores are ``recipes.studies.common``'s."""

from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from ebnn_rl.io import atomic_write
from recipes.outputs import pyplot, save_figure
from recipes.studies import common as R

METHODS = ("lob", "uniform", "dyna", "lookahead", "dyna+lob", "lookahead+lob", "gated+lob", "none")
LABELS = {
    "lob": "EBNN (LOB*)",
    "uniform": "EBNN (uniform)",
    "dyna": "Dyna",
    "lookahead": "lookahead",
    "dyna+lob": "EBNN + Dyna",
    "lookahead+lob": "EBNN + lookahead",
    "gated+lob": "gated (LOB*)",
    "none": "inductive",
}
PLANNED = ("dyna", "lookahead", "dyna+lob", "lookahead+lob", "gated+lob")  # methods with a planner's settings
RIVALS = ("lob", "dyna", "lookahead", "dyna+lob", "lookahead+lob")  # what the gated learner must match at each theory
TRUST_COLUMNS = 5  # plot_trust's panels per row (nine theories: two rows)
PHASES = ("collect", "explain", "trust", "imagine", "replay", "evaluate")


def method(run: R.Run) -> str:
    """The weighting (``lob``, ``uniform``, ``none``: the inductive learner) for runs without a
    planner, the planner's name for a planner driving the inductive learner (``dyna``,
    ``lookahead``), ``<planner>+<weighting>`` for one driving EBNN (``dyna+lob``, ``gated+lob``).
    Runs saved before the planner group existed had none."""
    planner = run.settings.get("planner", {}).get("name", "none")
    if planner == "none":
        return run.weighting
    return planner if run.weighting == "none" else f"{planner}+{run.weighting}"


def label(m: str) -> str:
    return LABELS.get(m, m)


def order(m: str) -> int:
    return METHODS.index(m) if m in METHODS else len(METHODS)


def noise(run: R.Run) -> float:
    return float(run.settings.get("task", {}).get("actuation_noise", 0.0))


def condition(run: R.Run) -> tuple:
    """``(learner, method, theory or None, noise)``: the inductive learner ignores its theory."""
    m = method(run)
    return (run.learner, m, None if m == "none" else run.theory_size, noise(run))


def planner_settings(members: list[R.Run]) -> str:
    planner = members[0].settings.get("planner", {})
    return ", ".join(f"{k}={v}" for k, v in planner.items() if k != "name")


@dataclass
class Row:
    """One condition: IQM area and episodes to 80% with 95% intervals, seeds, censored runs."""

    learner: str
    method: str
    theory: int | None
    noise: float
    seeds: int
    area: R.Estimate
    to80: R.Estimate
    censored80: int
    scores: R.Scores


def rows(groups: dict[tuple, list[R.Run]], window: int, reps: int) -> list[Row]:
    out = []
    for cond, members in sorted(groups.items(), key=lambda kv: (kv[0][0], kv[0][3], order(kv[0][1]), kv[0][2] or 0)):
        s = R.scores(members, window, interpolate=False)  # first evaluation at x, as its committed study was scored
        area, to80 = (R.estimate(R.iqm, x, reps=reps) for x in (s.area, s.to80))
        out.append(Row(*cond, len(members), area, to80, s.censored80, s))
    return out


def difference(a: Row, b: Row, reps: int) -> R.Estimate:
    """IQM area of ``a`` minus that of ``b``, one joint stratified-bootstrap interval."""
    return R.estimate(lambda x, y: R.iqm(x) - R.iqm(y), a.scores.area, b.scores.area, reps=reps)


def decide(e: R.Estimate) -> str:
    return "better" if e.low > 0 else "worse" if e.high < 0 else "undecided"


def cost_per_episode(sweep_dirs, by_refinement: bool = False) -> dict[tuple, dict[str, float]]:
    """Milliseconds per training episode (:func:`common.time_profile`), by ``(learner, method,
    noise)`` (and the refinement, last, with ``by_refinement``), averaged over runs (only runs
    made by the code being reported should be in ``sweep_dirs``)."""

    def key(run: R.Run) -> tuple:
        refined = (run.settings.get("refinement", {}).get("name", "none"),) if by_refinement else ()
        return (run.learner, method(run), noise(run), *refined)

    return R.time_profile(sweep_dirs, key, per_episode=True)


def same_runs(a: list[R.Run], b: list[R.Run]) -> tuple[int, int]:
    """How many of ``b``'s runs have a run of the same condition and seed in ``a``, and how many
    of those have exactly the same success curve (a rerun of the same code and seed must)."""
    index = {(*condition(r), r.seed): r for r in a}
    matched = [(index[k], r) for r in b if (k := (*condition(r), r.seed)) in index]
    return len(matched), sum(np.array_equal(x.success, y.success) for x, y in matched)


def pure_planning(theory_cfg, sizes, task: dict, starts: np.ndarray, depths, *, gamma: float, terminal_reward: float):
    """Success rate on ``starts`` of the lookahead policy with a zero Q at each depth, per theory:
    what the theory alone can do from episode 0 (``{size: {depth: success}}``; no depths: no
    theory is loaded, none trained)."""
    if not len(depths):
        return {size: {} for size in sizes}
    from ebnn_rl.planning import LookaheadPolicy
    from envs.evaluation import Evaluator
    from envs.navigation import NUM_ACTIONS
    from recipes.theories import load_theory

    def zero(obs):
        return torch.zeros(*obs.shape[:-1], NUM_ACTIONS)

    evaluator = Evaluator(task, starts)
    out = {}
    for size in sizes:
        theory = load_theory(theory_cfg, size, task)
        out[size] = {
            depth: evaluator.success_rate(
                LookaheadPolicy(
                    theory, zero, depth, gamma=gamma, num_actions=NUM_ACTIONS, terminal_reward=terminal_reward
                ).values
            )
            for depth in depths
        }
    return out


def plot(table: list[Row], errors: dict[float, dict[int, float]], path: Path) -> None:
    """Area (IQM, 95% interval) against the theory's held-out error, a line per method, the
    inductive learner as a band; one panel per (learner, noise)."""
    plt = pyplot()

    panels = sorted({(r.learner, r.noise) for r in table}, key=lambda p: (p[0] != "local_quadratic", p[1]))
    fig, axes = plt.subplots(1, len(panels), figsize=(4.6 * len(panels), 4.0), squeeze=False)
    colors = {"lob": "C0", "uniform": "C9", "dyna": "C3", "lookahead": "C2", "dyna+lob": "C5", "lookahead+lob": "C8",
              "gated+lob": "C1"}  # fmt: skip
    for ax, (learner, level) in zip(axes[0], panels):
        mine = [r for r in table if r.learner == learner and r.noise == level]
        xs = [errors[level][r.theory] for r in mine if r.theory is not None]
        ind = next((r for r in mine if r.method == "none"), None)
        if ind is not None and xs:
            span = [min(xs) / 1.3, max(xs) * 1.3]
            ax.fill_between(span, ind.area.low, ind.area.high, color="0.5", alpha=0.25, lw=0)
            ax.plot(span, [ind.area.point] * 2, color="0.4", lw=2.5, label="inductive")
        for m in (m for m in METHODS if m != "none"):
            pts = sorted((errors[level][r.theory], r.area) for r in mine if r.method == m)
            if not pts:
                continue
            x = np.array([p[0] for p in pts])
            y = np.array([p[1].point for p in pts])
            err = np.array([[p[1].point - p[1].low for p in pts], [p[1].high - p[1].point for p in pts]])
            lw = 2.4 if m == "gated+lob" else 1.4
            ax.errorbar(x, y, yerr=err, color=colors[m], marker="o", ms=4, lw=lw, capsize=2, label=label(m))
        ax.set_xscale("log")
        _theory_axis(ax, sorted({(errors[level][r.theory], r.theory) for r in mine if r.theory is not None}))
        ax.set_xlabel("theory's held-out error (state + reward MSE)")
        ax.set_ylabel("area under the learning curve (IQM)")
        name = "local quadratic Q" if learner == "local_quadratic" else "neural Q"
        ax.set_title(f"{name}, actuation noise {level:g}", fontsize=10)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="lower left")
    fig.tight_layout()
    save_figure(fig, path)


def _theory_axis(ax, theories: list[tuple[float, int]]) -> None:
    """Which theory each error is, on a top axis: theories whose errors lie within 5% of each other
    share one label (``3243, 8192``) instead of printing over each other."""
    groups: list[list[tuple[float, int]]] = []
    for error, size in theories:
        if groups and error / groups[-1][0][0] < 1.05:
            groups[-1].append((error, size))
        else:
            groups.append([(error, size)])
    top = ax.secondary_xaxis("top")
    top.set_xticks([float(np.exp(np.mean(np.log([e for e, _ in g])))) for g in groups])
    top.set_xticklabels([", ".join(str(s) for _, s in sorted(g, key=lambda x: x[1])) for g in groups], fontsize=6,
                        rotation=90)  # fmt: skip
    top.minorticks_off()
    top.set_xlabel("theory (examples per action)", fontsize=7)


def load_curves(path) -> list[R.Run]:
    """The runs of a committed ``model_based_curves.csv`` (:func:`write_curves`), with the settings
    :func:`condition` reads (the planner's name, the actuation noise) rebuilt from its columns."""
    import csv
    from collections import defaultdict

    points = defaultdict(list)
    with open(path) as f:
        for r in csv.DictReader(f):
            key = (r["method"], r["learner"], float(r["noise"]), int(r["theory_size"]), int(r["seed"]))
            points[key].append((int(r["episode"]), float(r["success_rate"])))
    runs = []
    for (m, learner, level, size, seed), rows in points.items():
        planner, _, weighting = m.partition("+") if "+" in m else (m, "", "none")
        if planner in ("lob", "uniform", "none"):
            planner, weighting = "none", m
        episodes, success = map(np.array, zip(*sorted(rows)))
        settings = {"planner": {"name": planner}, "task": {"actuation_noise": level}}
        runs.append(R.Run(learner, weighting, size, seed, episodes, success, settings))
    return runs


def trust_on_visited(run: R.Run) -> tuple[np.ndarray, np.ndarray]:
    """A gated run's real steps (from its final checkpoint): each step's E2 error ``e_t`` (the
    theory's true error on that transition) and the trust ``c(s_t)`` its final
    :class:`~ebnn_rl.gating.TheoryTrust` gives that state (the step itself among its
    ``k`` neighbours; times the terminal factor where the run had one); ``([n], [n])``."""
    from ebnn_rl.gating import TheoryTrust
    from ebnn_rl.transforms import ModelJacobianExplainer
    from envs.navigation import ANGLE_DIMS

    replay = torch.load(Path(run.folder) / "checkpoint.pt", weights_only=False)["replay"]
    if ("dyna", "imagined") in replay.keys(True):
        replay = replay[~replay["dyna", "imagined"].reshape(-1)]
    explain, planner = run.settings["explain"], run.settings["planner"]
    scales = ModelJacobianExplainer(  # its scales, angles and keys only: the theory is never called
        lambda *_: None, max_prediction_error=explain["max_prediction_error"],
        state_scale=torch.tensor(explain["state_scale"]), reward_scale=explain["reward_scale"], angle_dims=ANGLE_DIMS,
    )  # fmt: skip
    trust = TheoryTrust(
        scales, max_error=planner["trust_error"], full_trust_error=planner["full_trust_error"],
        neighbours=planner["trust_neighbours"], feature_scale=torch.tensor(planner["trust_scale"]),
        terminal_max_error=planner.get("terminal_trust_error"),
        terminal_full_trust_error=planner.get("terminal_full_trust_error", 0.0),
        prior_trust=planner.get("prior_trust", 0.0), measure=planner.get("trust_measure", "error"),
    ).fit(replay)  # fmt: skip
    return trust.errors.numpy(), trust(replay["observation"]).reshape(-1).double().numpy()


def plot_trust(runs: list[R.Run], path: Path) -> None:
    """Per theory (one panel each, ``TRUST_COLUMNS`` a row), the gated runs' visited states: the
    trust ``c(s_t)`` against the theory's true error ``e_t`` on the step taken there, with the
    trust's ramp (``e_full``, ``e_gate``) marked. Runs of one noise level (its title says which)."""
    if len({noise(r) for r in runs}) > 1:
        raise ValueError("plot_trust takes the runs of one actuation noise level; plot each level apart")
    plt = pyplot()

    sizes = sorted({r.theory_size for r in runs})
    cols = min(len(sizes), TRUST_COLUMNS)
    rows = -(-len(sizes) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(3.2 * cols, 3.0 * rows), squeeze=False, sharey=True)
    for ax in axes.flat[len(sizes) :]:  # a last row not filled
        ax.set_visible(False)
    for ax, size in zip(axes.flat, sizes):
        for i, run in enumerate(r for r in runs if r.theory_size == size):
            error, trust = trust_on_visited(run)
            ax.scatter(np.maximum(error, 1e-4), trust, s=3, alpha=0.3, color=f"C{i % 10}", lw=0)
        planner = runs[0].settings["planner"]
        for x in (planner["full_trust_error"], planner["trust_error"]):
            ax.axvline(x, color="0.3", lw=0.8, ls="--")
        ax.set_xscale("log")
        level = noise(runs[0])
        ax.set_title(f"theory {size}/action" + (f", actuation noise {level:g}" if level else ""), fontsize=9)
        ax.set_xlabel("true error of the step taken (E2)")
        ax.grid(alpha=0.3)
    for ax in axes[:, 0]:
        ax.set_ylabel("trust c(s) of its state")
    fig.tight_layout()
    save_figure(fig, path)


def write_curves(groups: dict[tuple, list[R.Run]], path: Path) -> None:
    """Every run's success curve, one row per evaluation: ``method, learner, noise, theory_size,
    seed, episode, success_rate`` (``method`` as :func:`method` names it; the inductive learner's
    ``theory_size`` is the one its run loaded and ignored), so that every area and interval of the
    report can be recomputed without its code."""
    rows = [(m, lrn, level, r.theory_size, r.seed, r) for (lrn, m, _, level), runs in groups.items() for r in runs]
    rows.sort(key=lambda row: (row[1], row[2], order(row[0]), *row[3:5]))
    with atomic_write(path, newline="") as f:
        writer = csv.writer(f)
        writer.writerow(["method", "learner", "noise", "theory_size", "seed", "episode", "success_rate"])
        for m, learner, level, size, seed, run in rows:
            for e, s in zip(run.episodes, run.success):
                writer.writerow([m, learner, level, size, seed, int(e), float(s)])
