"""The model-based study's aggregation: runs by method (EBNN with LOB* or uniform weights, Dyna,
lookahead, the inductive learner), theory and noise; per-run scores with rliable intervals;
pairwise decisions per theory; the pure-planning limit; cost per episode; the figure.
``recipes/model_based.py`` composes them; the per-run scores are Fig. 4's (``fig4_report``)."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import yaml

from ebnn_rl._utils import atomic_write
from recipes import fig4_report as R

METHODS = ("lob", "uniform", "dyna", "lookahead", "none")
LABELS = {
    "lob": "EBNN (LOB*)",
    "uniform": "EBNN (uniform)",
    "dyna": "Dyna",
    "lookahead": "lookahead",
    "none": "inductive",
}
PHASES = ("collect", "explain", "imagine", "replay", "evaluate")


def method(run: R.Run) -> str:
    """``dyna`` / ``lookahead`` for a planner's runs, else the weighting (``lob``, ``uniform``,
    ``none``: the inductive learner). Runs saved before the planner group existed had none."""
    planner = run.settings.get("planner", {}).get("name", "none")
    return run.weighting if planner == "none" else planner


def noise(run: R.Run) -> float:
    return float(run.settings.get("task", {}).get("actuation_noise", 0.0))


def condition(run: R.Run) -> tuple:
    """``(learner, method, theory or None, noise)``: the inductive learner ignores its theory."""
    m = method(run)
    return (run.learner, m, None if m == "none" else run.theory_size, noise(run))


def group(runs: list[R.Run], key=condition) -> dict[tuple, list[R.Run]]:
    """Runs by ``key(run)`` (default: :func:`condition`), one run per seed (a seed run twice, e.g.
    an inductive learner swept over theories, is kept once: its largest theory's), refusing
    conditions whose runs differ in any saved setting or evaluation grid (as
    ``fig4_report.group`` does)."""
    by_seed: dict[tuple, R.Run] = {}
    for run in runs:
        key_ = (*key(run), run.seed)
        if key_ not in by_seed or run.theory_size > by_seed[key_].theory_size:
            by_seed[key_] = run
    groups: dict[tuple, list[R.Run]] = {}
    for key_, run in sorted(by_seed.items(), key=lambda kv: str(kv[0])):
        groups.setdefault(key_[:-1], []).append(run)
    for cond, members in groups.items():
        differing = R.settings_that_differ(members)
        # runs saved before a setting existed lack its key and ran as its neutral default does:
        # a group that is "none" (planner, refinement), or a null (theory.task)
        for group_name in ("planner", "refinement"):
            if flatten_get(members, f"{group_name}.name") <= {"none", None}:
                differing = [d for d in differing if not d.startswith(f"{group_name}.")]
        differing = [d for d in differing if flatten_get(members, d.split(":")[0]) != {None}]
        if differing:
            raise ValueError(f"runs of {cond} differ in {'; '.join(differing)}: not one condition")
        if any(not np.array_equal(m.episodes, members[0].episodes) for m in members):
            raise ValueError(f"runs of {cond} were evaluated at different episodes")
    return groups


def flatten_get(members: list[R.Run], key: str) -> set:
    """The values ``key`` takes over ``members``' saved settings (``None`` where absent)."""
    from ebnn_rl._utils import flatten

    return {flatten(m.settings).get(key) for m in members}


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
    for cond, members in sorted(
        groups.items(), key=lambda kv: (kv[0][0], kv[0][3], METHODS.index(kv[0][1]), kv[0][2] or 0)
    ):
        s = R.scores(members, window, interpolate=False)  # first evaluation at x, as its committed study (#25 item 6)
        area, to80 = (R.estimate(R.iqm, x, reps=reps) for x in (s.area, s.to80))
        out.append(Row(*cond, len(members), area, to80, s.censored80, s))
    return out


def difference(a: Row, b: Row, reps: int) -> R.Estimate:
    """IQM area of ``a`` minus that of ``b``, one joint stratified-bootstrap interval."""
    return R.estimate(lambda x, y: R.iqm(x) - R.iqm(y), a.scores.area, b.scores.area, reps=reps)


def decide(e: R.Estimate) -> str:
    return "better" if e.low > 0 else "worse" if e.high < 0 else "undecided"


def cost_per_episode(sweep_dirs, by_refinement: bool = False) -> dict[tuple, dict[str, float]]:
    """Milliseconds per training episode, by ``(learner, method, noise)`` (and the refinement,
    last, with ``by_refinement``): every run's ``timing.json`` phases and whole time, over the
    runs' episodes, averaged over runs (only runs made by the code being reported should be in
    ``sweep_dirs``)."""
    sums: dict[tuple, dict[str, float]] = {}
    for sweep in sweep_dirs:
        for path in sorted(Path(sweep).rglob("timing.json")):
            cfg = yaml.safe_load((path.parent / ".hydra" / "config.yaml").read_text())
            run = R.Run(cfg["learner"]["name"], cfg["weighting"], int(cfg["theory_size"]), int(cfg["seed"]),
                        np.zeros(1), np.zeros(1), cfg)  # fmt: skip
            key = (run.learner, method(run), noise(run))
            key += (cfg.get("refinement", {}).get("name", "none"),) if by_refinement else ()
            acc = sums.setdefault(key, {"runs": 0})
            acc["runs"] += 1
            for phase, seconds in json.loads(path.read_text()).items():
                acc[phase] = acc.get(phase, 0.0) + 1e3 * seconds / int(cfg["episodes"])
    return {k: {p: (v if p == "runs" else v / acc["runs"]) for p, v in acc.items()} for k, acc in sums.items()}


def same_runs(a: list[R.Run], b: list[R.Run]) -> tuple[int, int]:
    """How many of ``b``'s runs have a run of the same condition and seed in ``a``, and how many
    of those have exactly the same success curve (a rerun of the same code and seed must)."""
    index = {(*condition(r), r.seed): r for r in a}
    matched = [(index[k], r) for r in b if (k := (*condition(r), r.seed)) in index]
    return len(matched), sum(np.array_equal(x.success, y.success) for x, y in matched)


def pure_planning(theory_cfg, sizes, task: dict, starts: np.ndarray, depths, *, gamma: float, terminal_reward: float):
    """Success rate on ``starts`` of the lookahead policy with a zero Q at each depth, per theory:
    what the theory alone can do from episode 0 (``{size: {depth: success}}``)."""
    from ebnn_rl.planning import LookaheadPolicy
    from recipes.domain_theory import NUM_ACTIONS, load_theory
    from recipes.evaluation import Evaluator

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
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = sorted({(r.learner, r.noise) for r in table}, key=lambda p: (p[0] != "local_quadratic", p[1]))
    fig, axes = plt.subplots(1, len(panels), figsize=(4.6 * len(panels), 4.0), squeeze=False)
    colors = {"lob": "C0", "uniform": "C9", "dyna": "C3", "lookahead": "C2"}
    for ax, (learner, level) in zip(axes[0], panels):
        mine = [r for r in table if r.learner == learner and r.noise == level]
        xs = [errors[level][r.theory] for r in mine if r.theory is not None]
        ind = next((r for r in mine if r.method == "none"), None)
        if ind is not None and xs:
            span = [min(xs) / 1.3, max(xs) * 1.3]
            ax.fill_between(span, ind.area.low, ind.area.high, color="0.5", alpha=0.25, lw=0)
            ax.plot(span, [ind.area.point] * 2, color="0.4", lw=2.5, label="inductive")
        for m in ("lob", "uniform", "dyna", "lookahead"):
            pts = sorted((errors[level][r.theory], r.area) for r in mine if r.method == m)
            if not pts:
                continue
            x = np.array([p[0] for p in pts])
            y = np.array([p[1].point for p in pts])
            err = np.array([[p[1].point - p[1].low for p in pts], [p[1].high - p[1].point for p in pts]])
            ax.errorbar(x, y, yerr=err, color=colors[m], marker="o", ms=4, lw=1.4, capsize=2, label=LABELS[m])
            if m == "lob":  # which theory each point is
                sizes = sorted((errors[level][r.theory], r.theory) for r in mine if r.method == m)
                for (xi, size), yi in zip(sizes, y):
                    ax.annotate(str(size), (xi, yi), textcoords="offset points", xytext=(2, 5), fontsize=6, color="C0")
        ax.set_xscale("log")
        ax.set_xlabel("theory's held-out error (state + reward MSE)")
        ax.set_ylabel("area under the learning curve (IQM)")
        name = "local quadratic Q" if learner == "local_quadratic" else "neural Q"
        ax.set_title(f"{name}, actuation noise {level:g}", fontsize=10)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="lower left")
    fig.tight_layout()
    with atomic_write(path, "wb") as f:
        fig.savefig(f, format="png", dpi=120)
    plt.close(fig)
