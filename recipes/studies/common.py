"""Aggregation of training-run directories into the paper's Fig. 4: curves, statistics, claims.

Pure functions over run records; ``recipes/studies/fig4/report.py`` reads the config and writes the files.
Statistics across seeds follow Agarwal et al. (2021): per-run scores (area under the curve,
episodes to 50% and 80%, censored at the budget), ``rliable``'s interquartile mean over seeds and
stratified-bootstrap 95% intervals, also for the statistics that compare conditions (the headline
ratio, area differences, probability of improvement, the rank correlation with theory error).
"""

from __future__ import annotations

import csv
import json
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml

from ebnn_rl.io import atomic_write, flatten, matches
from recipes.outputs import pyplot, save_figure


@dataclass
class Run:
    learner: str
    weighting: str
    theory_size: int
    seed: int
    episodes: np.ndarray
    success: np.ndarray
    settings: dict = field(default_factory=dict)
    folder: Path | None = None  # the run directory it was read from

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
                    folder=folder,
                )
            )
    if not runs:
        raise FileNotFoundError(f"no run directories (metrics.csv) under {list(map(str, sweep_dirs))}")
    return runs


def finished(runs: list[Run]) -> tuple[list[Run], list[Run]]:
    """``(finished, unfinished)``: a run is finished when its last evaluation is at its budget
    (``episodes``); a report made while a sweep is still running leaves the others out, and says so."""
    done, unfinished = [], []
    for r in runs:
        whole = len(r.episodes) and int(r.episodes[-1]) == int(r.settings.get("episodes", -1))
        (done if whole else unfinished).append(r)
    return done, unfinished


def load_finished(sweep_dirs) -> list[Run]:
    """The finished runs (:func:`finished`) under those of ``sweep_dirs`` that exist, saying how
    many unfinished ones were left out."""
    runs, unfinished = finished(load_runs([d for d in sweep_dirs if Path(d).exists()]))
    if unfinished:
        print(f"left out {len(unfinished)} unfinished runs (their sweep is still running?)")
    return runs


def time_profile(sweep_dirs, key=None, *, per_episode: bool = False) -> dict:
    """Every run's ``timing.json`` under ``sweep_dirs`` (seconds per phase: collect, explain,
    replay, evaluate, ..., and ``run``, the whole run), by ``key(run)`` (default: the learner);
    ``runs`` counts them. Summed seconds, or with ``per_episode`` milliseconds per training
    episode averaged over the runs."""
    key = key or (lambda run: run.learner)
    out: dict = {}
    for sweep in sweep_dirs:
        for path in sorted(Path(sweep).rglob("timing.json")):
            cfg = yaml.safe_load((path.parent / ".hydra" / "config.yaml").read_text())
            run = Run(cfg["learner"]["name"], cfg["weighting"], int(cfg["theory_size"]), int(cfg["seed"]),
                      np.zeros(1), np.zeros(1), cfg, path.parent)  # fmt: skip
            acc = out.setdefault(key(run), {"runs": 0})
            acc["runs"] += 1
            scale = 1e3 / int(cfg["episodes"]) if per_episode else 1.0
            for phase, seconds in json.loads(path.read_text()).items():
                acc[phase] = acc.get(phase, 0.0) + scale * seconds
    if per_episode:
        return {k: {p: (v if p == "runs" else v / acc["runs"]) for p, v in acc.items()} for k, acc in out.items()}
    return out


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


def group(runs: list[Run], key=None, *, sort: bool = False) -> dict[tuple, list[Run]]:
    """Runs by condition, ``key(run)`` (default :attr:`Run.condition`), one run per seed: a seed
    run twice in one condition is kept once, its largest theory's (the inductive learner ignores
    its theory, so a sweep that ran it with several theories ran the same seeds more than once,
    and duplicates must not pass for more seeds). Conditions and members come in the order they
    are first met, or, with ``sort``, ordered by ``str(condition + (seed,))``. Conditions whose
    runs differ in a saved setting (:func:`settings_that_differ`) or in their evaluation grid are
    refused."""
    key = key or (lambda run: run.condition)
    if sort:
        runs = sorted(runs, key=lambda run: str((*key(run), run.seed)))
    by_seed: dict[tuple, Run] = {}
    for run in runs:
        k = (*key(run), run.seed)
        if k not in by_seed or run.theory_size > by_seed[k].theory_size:
            by_seed[k] = run
    groups: dict[tuple, list[Run]] = {}
    for k, run in by_seed.items():
        groups.setdefault(k[:-1], []).append(run)
    for condition, members in groups.items():
        differing = settings_that_differ(members)
        if differing:
            raise ValueError(
                f"runs of {condition} were made with different settings ({'; '.join(differing)}): they are not one "
                "condition; aggregate them apart (one report per setting)"
            )
        grid = members[0].episodes
        if any(not np.array_equal(m.episodes, grid) for m in members):
            raise ValueError(f"runs of {condition} were evaluated at different episodes")
    return groups


# Settings that do not change what a run computes, and the inductive learner's unused theory.
_NOT_A_CONDITION = (
    *("seed", "run_dir", "resume", "progress", "checkpoint_every", "logging.", "hydra."),
    "learner.cache_size",  # the local quadratic Q's kept fits: the same values either way
    # recipes/td3_ebnn.py's: a checkpointed run resumes exactly the run it would have been
    *("checkpoint.", "logger.backend", "logger.exp_name"),
)
_UNUSED_BY_INDUCTIVE = ("theory_size", "theory.", "explain.")
_INERT_UNLESS = {"planner.terminal_full_trust_error": "planner.terminal_trust_error"}  # the gate's terminal factor


def settings_that_differ(members: list[Run]) -> list[str]:
    """``"key: v1, v2"`` for every saved setting in which runs of one condition differ."""
    flat = [flatten(m.settings) for m in members]
    ignored = _NOT_A_CONDITION + (_UNUSED_BY_INDUCTIVE if members[0].weighting == "none" else ())
    keys = sorted({k for f in flat for k in f if not matches(k, ignored)})
    # runs saved before a setting existed lack its key and ran as its neutral default does: a
    # group that is "none" (planner, refinement), or a null (theory.task)
    for name in ("planner", "refinement"):
        if {f.get(f"{name}.name") for f in flat} <= {"none", None}:
            keys = [k for k in keys if not k.startswith(f"{name}.")]
    keys = [k for k in keys if {repr(f.get(k)) for f in flat} != {repr(None)}]
    # a setting that acts only with another one set: inert where that one is null in every run
    keys = [k for k in keys if k not in _INERT_UNLESS or {repr(f.get(_INERT_UNLESS[k])) for f in flat} != {repr(None)}]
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

    scores = np.stack([window_average(m.success, window) for m in members])  # [seeds, evals]

    def iqm_per_point(x):  # rliable's aggregate_iqm of each column, in one call
        return trimmed_mean(x, axis=0)

    np.random.seed(seed)  # noqa: NPY002  (rliable draws its bootstrap from numpy's global generator)
    point, interval = rly.get_interval_estimates({"c": scores}, iqm_per_point, reps=reps)
    return Curve(members[0].episodes, point["c"], interval["c"][0], interval["c"][1], len(members))


# ------------------------------------------------------------------------------ tuning


def by_kind(runs: list[Run]) -> dict[tuple, list[Run]]:
    """Runs by (learner, weighting): one tuning step each."""
    kinds: dict[tuple, list[Run]] = {}
    for run in runs:
        kinds.setdefault((run.learner, run.weighting), []).append(run)
    return kinds


def setting_scores(members: list[Run]) -> tuple[list[str], dict[tuple, list[float]], tuple]:
    """The tuned keys (the saved settings in which ``members`` differ, seeds and theories aside),
    each setting's scores (one per run: mean validation success over its curve) and the setting
    kept: the largest mean score, i.e. the mean over seeds and, for EBNN, over the theories.
    Settings run on different seeds or theories are refused: their means would not compare."""
    tuned = [d.split(":")[0] for d in settings_that_differ(members) if not d.startswith("theory_size:")]
    scores: dict[tuple, list[float]] = {}
    runs: dict[tuple, list[tuple[int, int]]] = {}
    for m in members:
        flat = flatten(m.settings)
        setting = tuple(flat.get(k) for k in tuned)
        scores.setdefault(setting, []).append(float(m.success.mean()))
        runs.setdefault(setting, []).append((m.seed, m.theory_size))
    if len({tuple(sorted(r)) for r in runs.values()}) > 1:
        raise ValueError(
            f"the tuned settings ({', '.join(tuned)}) were run on different (seed, theory) pairs: "
            + "; ".join(f"{dict(zip(tuned, k))}: {sorted(r)}" for k, r in runs.items())
        )
    best = max(scores, key=lambda k: np.mean(scores[k]))
    return tuned, scores, best


def kept_setting(runs: list[Run]) -> dict:
    """``{key: value}`` of the setting kept by one tuning step (its runs: one learner and weighting)."""
    kinds = by_kind(runs)
    if len(kinds) != 1:
        raise ValueError(f"one tuning step at a time (one learner and weighting), got {sorted(kinds)}")
    tuned, _, best = setting_scores(next(iter(kinds.values())))
    return dict(zip(tuned, best))


# ------------------------------------------------------------------------------ per-run scores


def tuning_table(runs: list[Run]) -> list[str]:
    """Every setting tried, per learner and weighting: the settings in which the tuning runs
    differ (seeds and theories aside), the mean validation success over each run's curve, the
    runs behind it, and the setting kept (:func:`kept_setting`)."""
    lines = []
    for (learner, weighting), members in sorted(by_kind(runs).items()):
        tuned, scores, best = setting_scores(members)
        theories = sorted({m.theory_size for m in members})  # one, unused, for the inductive learner alone
        theories = theories if weighting != "none" or len(theories) > 1 else ["-"]
        seeds = sorted({m.seed for m in members})
        lines += [
            "",
            f"### {learner}, weighting={weighting}: {', '.join(tuned) or 'one setting'} "
            f"(theories {', '.join(map(str, theories))}; seeds {', '.join(map(str, seeds))})",
            "",
            "| " + " | ".join(tuned) + " | runs | mean validation success | kept |",
            "|" + "---|" * (len(tuned) + 3),
        ]
        for key in sorted(
            scores, key=lambda k: [(0, v, "") if isinstance(v, int | float) else (1, 0, str(v)) for v in k]
        ):
            cells = [*map(str, key), str(len(scores[key])), f"{np.mean(scores[key]):.3f}", "yes" if key == best else ""]
            lines.append("| " + " | ".join(cells) + " |")
    return lines


@dataclass
class Scores:
    """One condition's scores, one entry per run (seed). Episodes to ``x`` are censored at the
    budget (the last evaluated episode) for the runs that never reach ``x``: ``censored`` counts
    them, and a statistic over censored values is a lower bound on the true one."""

    area: np.ndarray
    to50: np.ndarray
    to80: np.ndarray
    censored50: int
    censored80: int
    final: np.ndarray
    budget: int


def late_gain(curve: Curve, fraction: float = 0.25) -> float:
    """How much the aggregate curve still rose over the last ``fraction`` of the budget: the mean
    of its last three points minus the mean of the three points ending where that stretch starts
    (near 0: the curve has flattened within the budget)."""
    start = curve.episodes[-1] - fraction * (curve.episodes[-1] - curve.episodes[0])
    cut = int(np.searchsorted(curve.episodes, start, side="right"))
    return float(curve.iqm[-3:].mean() - curve.iqm[max(0, cut - 3) : cut].mean())


def run_area(run: Run) -> float:
    """Area under one run's success curve, normalised by the span of its episodes (in [0, 1])."""
    x, y = run.episodes.astype(float), run.success.astype(float)
    return float(np.trapezoid(y, x) / (x[-1] - x[0])) if len(x) > 1 else float(y[0])


def run_episodes_to(run: Run, threshold: float, window: int, interpolate: bool = True) -> tuple[float, bool]:
    """Episodes until the run's window-averaged curve ``v`` (evaluated at episodes ``e``) first
    reaches ``threshold``: ``(episode, False)``, or ``(budget, True)`` (censored) if it never does.

    Interpolated (the default): where ``v_{i−1} < threshold <= v_i``, the episode
    ``e_{i−1} + (threshold − v_{i−1}) / (v_i − v_{i−1}) · (e_i − e_{i−1})`` on the straight line
    between the two evaluations; ``e_0`` if the first evaluation reaches it. Otherwise the first
    evaluated episode ``e_i`` itself, a statistic on the grid of evaluations (every 5 episodes),
    too coarse for a ratio of two such counts over ten seeds.
    """
    curve = window_average(run.success, window)
    hits = np.flatnonzero(curve >= threshold)
    if not len(hits):
        return float(run.episodes[-1]), True
    i = int(hits[0])
    if not interpolate or i == 0:
        return float(run.episodes[i]), False
    (e0, e1), (v0, v1) = run.episodes[i - 1 : i + 1].astype(float), curve[i - 1 : i + 1]
    return float(e0 + (threshold - v0) / (v1 - v0) * (e1 - e0)), False


def load_curves(paths) -> list[Run]:
    """The runs of per-run curves CSVs (one path or several; :func:`write_curves_csv`: learner,
    weighting, theory_size, seed, episode, success_rate), without their settings: everything a
    run's scores and the claims need. A run in more than one file is refused (it would count twice)."""
    rows = defaultdict(list)
    for path in [paths] if isinstance(paths, str | Path) else paths:
        here = defaultdict(list)
        with open(path) as f:
            for r in csv.DictReader(f):
                here[(r["learner"], r["weighting"], int(r["theory_size"]), int(r["seed"]))].append(
                    (int(r["episode"]), float(r["success_rate"]))
                )
        if not here:
            raise ValueError(f"{path} holds no curves")
        twice = sorted(set(here) & set(rows))
        if twice:
            raise ValueError(f"{path} repeats runs already given (learner, weighting, theory, seed): {twice[:3]}")
        rows.update(here)
    runs = []
    for (learner, weighting, size, seed), points in rows.items():
        episodes, success = map(np.array, zip(*sorted(points)))
        runs.append(Run(learner, weighting, size, seed, episodes, success))
    return runs


def scores(members: list[Run], window: int, interpolate: bool = True) -> Scores:
    to = {t: [run_episodes_to(m, t, window, interpolate) for m in members] for t in (0.5, 0.8)}
    return Scores(
        area=np.array([run_area(m) for m in members]),
        to50=np.array([e for e, _ in to[0.5]]),
        to80=np.array([e for e, _ in to[0.8]]),
        censored50=sum(c for _, c in to[0.5]),
        censored80=sum(c for _, c in to[0.8]),
        final=np.array([m.success[-window:].mean() for m in members]),
        budget=int(members[0].episodes[-1]),
    )


def fmt_episodes(e: Estimate, censored: int, digits: int = 0) -> str:
    """``"21 [19, 24]"``, with ``" (n censored)"`` when runs never reached the threshold."""
    text = e.fmt(digits)
    return text + (f" ({censored} censored)" if censored else "")


def iqm(x) -> float:
    """Interquartile mean of a sample: rliable's ``aggregate_iqm``, bitwise (tested)."""
    return float(trimmed_mean(np.asarray(x, float).reshape(-1), axis=0))


def trimmed_mean(a: np.ndarray, axis: int) -> np.ndarray:
    """The 25% trimmed mean along ``axis``, as ``scipy.stats.trim_mean(a, 0.25, axis)`` computes it
    (rliable's IQM): the same partition, then the mean of the middle half, so bitwise its result.
    Without scipy's per-call argument handling (0.15 ms a call, against 0.01 ms for the arithmetic),
    which the bootstrap pays on every resample: the reports' hundreds of thousands of calls."""
    n = a.shape[axis]
    if n == 0:
        return np.full(a.shape[:axis] + a.shape[axis + 1 :], np.nan)  # as scipy gives
    low = int(0.25 * n)
    high = n - low
    middle = [slice(None)] * a.ndim
    middle[axis] = slice(low, high)
    return np.mean(np.partition(a, (low, high - 1), axis)[tuple(middle)], axis=axis)


@dataclass
class Estimate:
    point: float
    low: float
    high: float

    def __str__(self) -> str:
        return self.fmt()

    def fmt(self, digits: int = 3) -> str:
        return f"{self.point:.{digits}f} [{self.low:.{digits}f}, {self.high:.{digits}f}]"


def estimate(statistic, *samples, reps: int, seed: int = 0) -> Estimate:
    """``statistic(*samples)`` with its 95% stratified-bootstrap interval: rliable resamples each
    condition's runs independently (``StratifiedIndependentBootstrap``), so statistics that
    compare conditions with different seed counts (ratios, differences, rank correlations) get
    one joint interval."""
    from rliable import library as rly

    arrays = [np.asarray(x, float)[:, None] for x in samples]  # [runs, 1 task] each

    def func(*xs):
        return np.array([statistic(*(x[:, 0] for x in xs))])

    np.random.seed(seed)  # noqa: NPY002  (rliable draws its bootstrap from numpy's global generator)
    point, interval = rly.get_interval_estimates({"x": arrays}, func, reps=reps)
    return Estimate(float(point["x"][0]), float(interval["x"][0][0]), float(interval["x"][1][0]))


def probability_of_improvement(x, y) -> float:
    """P(a run of X scores above a run of Y), ties counting a half: rliable's
    ``probability_of_improvement`` for one task (the Mann-Whitney ``U`` over ``n m``, 0.5 for
    identical samples), counted pair by pair. ``U`` is a multiple of 1/2, exact in float64, so the
    result is bitwise rliable's (tested), in 0.016 ms a call against 0.70 ms through ``mannwhitneyu``."""
    x, y = np.asarray(x, float), np.asarray(y, float)
    if not (np.isfinite(x).all() and np.isfinite(y).all()):
        return float("nan")  # as mannwhitneyu propagates it
    if np.array_equal(x, y):
        return 0.5
    u = (x[:, None] > y).sum() + 0.5 * (x[:, None] == y).sum()
    return float(u / (len(x) * len(y)))


def spearman(x, y) -> float:
    from scipy.stats import spearmanr

    return float(spearmanr(x, y).statistic)


# ------------------------------------------------------------------------------ the claims


@dataclass
class Claims:
    rows: list[dict]
    headline: Estimate
    text: list[str]
    verdicts: list[str]


MARGIN = 0.05  # "near the inductive curve": within 0.05 of its area


def check_claims(
    scored: dict[tuple, Scores], theory_error: dict[int, float], learner: str = "local_quadratic", reps: int = 2000
) -> Claims:
    """The paper's four claims, each decided from 95% bootstrap intervals over whole curves
    (areas), never from a final point: ``holds``, ``does not hold``, or ``undecided`` when the
    interval straddles the line."""
    inductive = scored[(learner, "none", None)]
    sizes = sorted(s for (lrn, w, s) in scored if lrn == learner and w == "lob")
    best, weakest = sizes[-1], sizes[0]
    lob = {s: scored[(learner, "lob", s)] for s in sizes}
    uniform = {s: scored[(learner, "uniform", s)] for s in sizes if (learner, "uniform", s) in scored}

    def area_gap(x: Scores, y: Scores = inductive) -> Estimate:
        return estimate(lambda a, b: iqm(a) - iqm(b), x.area, y.area, reps=reps)

    text, verdicts = [], []
    # (1) EBNN beats inductive learning
    headline = estimate(lambda a, b: iqm(a) / iqm(b), inductive.to80, lob[best].to80, reps=reps)
    gap1 = area_gap(lob[best])
    poi = estimate(probability_of_improvement, lob[best].area, inductive.area, reps=reps)
    v1 = _decide(gap1.low > 0 and headline.low > 1, gap1.high < 0 or headline.high < 1)
    censored = ""
    if inductive.censored80:
        censored = f" ({inductive.censored80} of {len(inductive.to80)} inductive runs never reached 80%: censored at "
        censored += f"{inductive.budget}, so the ratio is a lower bound)"
    text.append(
        f"(1) EBNN beats inductive learning: {v1}. With the most accurate theory ({best}/action) the ratio of "
        f"episodes to 80% (inductive / EBNN, IQM over seeds) is {headline.fmt(2)}{censored}; "
        f"area difference {gap1}; probability that an EBNN run's area exceeds an inductive run's {poi.fmt(2)}."
    )
    verdicts.append(v1)
    # (2) more accurate theories do better
    if len(sizes) < 5:
        v2, line = "undecided", f"only {len(sizes)} theories (at least five are needed)"
    else:
        errors = [theory_error[s] for s in sizes]
        rho = estimate(lambda *a: spearman(errors, [iqm(x) for x in a]), *(lob[s].area for s in sizes), reps=reps)
        v2 = _decide(rho.high < 0, rho.low > 0)
        line = f"Spearman rank correlation of held-out theory error with LOB* area, {len(sizes)} theories: {rho.fmt(2)}"
    text.append(f"(2) More accurate theories do better: {v2}. {line} (negative: lower error, larger area).")
    verdicts.append(v2)
    # (3) with LOB*, the weakest theory degrades gracefully to the inductive curve
    gap3 = area_gap(lob[weakest])
    v3 = _decide(gap3.low >= -MARGIN, gap3.high < -MARGIN)
    text.append(
        f"(3) With LOB*, EBNN degrades gracefully to the inductive curve: {v3}. Area with the weakest theory "
        f"({weakest}/action) minus inductive area {gap3} ('holds': the interval lies above -{MARGIN}; 'does not "
        f"hold': below it)."
    )
    verdicts.append(v3)
    # (4) without LOB*, weak theories mislead
    if weakest in uniform:
        gap4 = area_gap(uniform[weakest])
        lob_vs_uniform = area_gap(lob[weakest], uniform[weakest])
        v4 = _decide(gap4.high < 0, gap4.low > 0)
        text.append(
            f"(4) Without LOB*, weak theories do worse than inductive learning: {v4}. Area with uniform weights "
            f"and the weakest theory minus inductive area {gap4}; LOB* minus uniform at that theory {lob_vs_uniform}."
        )
        verdicts.append(v4)
    rows = []
    for (lrn, weighting, size), sc in sorted(scored.items(), key=lambda kv: (kv[0][0], kv[0][1], kv[0][2] or 0)):
        row = {"learner": lrn, "weighting": weighting, "theory_size": "-" if size is None else size}
        row.update(seeds=len(sc.area), censored50=sc.censored50, censored80=sc.censored80, budget=sc.budget)
        for name, values in (("to50", sc.to50), ("to80", sc.to80), ("area", sc.area), ("final", sc.final)):
            row[name] = estimate(iqm, values, reps=reps)
        if weighting != "none":
            row["poi"] = estimate(probability_of_improvement, sc.area, inductive.area, reps=reps)
        rows.append(row)
    return Claims(rows, headline, text, verdicts)


def _decide(holds: bool, fails: bool) -> str:
    return "holds" if holds else "does not hold" if fails else "undecided"


def plot_curves(curves: dict[tuple, Curve], learner: str, weighting: str, path: Path, title: str,
                areas: dict | None = None, errors: dict[int, float] | None = None) -> None:  # fmt: skip
    """Left: one curve per theory (colour: log training size; bands, the 95% bootstrap intervals of
    the IQM, on the weakest and the best theory only, so the middle ones stay readable), the
    inductive curve bold grey. Right, with ``areas`` (``{theory or None: Estimate}``, ``None`` the
    inductive learner's) and ``errors`` (the theories' held-out errors): each theory's area
    against its error, the inductive learner's as a band: claims 2-4 at a glance."""
    plt = pyplot()

    sizes = sorted(s for (lrn, w, s) in curves if lrn == learner and w == weighting)
    both = areas is not None and errors is not None
    fig, axes = plt.subplots(1, 2 if both else 1, figsize=(11.5 if both else 6.4, 4.4), squeeze=False)
    ax = axes[0][0]
    cmap = plt.get_cmap("viridis")
    logs = np.log([s for s in sizes]) if sizes else np.array([])
    span = (logs.max() - logs.min()) or 1.0 if len(logs) else 1.0
    colors = {s: cmap(0.9 * (log - logs.min()) / span) for s, log in zip(sizes, logs)}
    for s in sizes:
        c = curves[(learner, weighting, s)]
        ends = s in (sizes[0], sizes[-1])
        ax.plot(c.episodes, c.iqm, color=colors[s], lw=2.0 if ends else 1.0, alpha=1.0 if ends else 0.8,
                label=f"EBNN, {s}/action")  # fmt: skip
        if ends:
            ax.fill_between(c.episodes, c.low, c.high, color=colors[s], alpha=0.15)
    ind = curves.get((learner, "none", None))
    if ind is not None:
        ax.plot(ind.episodes, ind.iqm, color="0.45", lw=3.0, label="inductive (no slopes)")
        ax.fill_between(ind.episodes, ind.low, ind.high, color="0.45", alpha=0.15)
    ax.set_xlabel("training episodes")
    ax.set_ylabel("success on the test starts (IQM over seeds)")
    ax.set_ylim(-0.02, 1.02)
    ax.set_title(title, fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="lower right", ncol=2)
    if both:
        ax = axes[0][1]
        known = [s for s in sizes if s in areas and s in errors]
        x = np.array([errors[s] for s in known])
        if areas.get(None) is not None and len(x):
            band = [x.min() / 1.3, x.max() * 1.3]
            ax.fill_between(band, areas[None].low, areas[None].high, color="0.45", alpha=0.2, lw=0)
            ax.plot(band, [areas[None].point] * 2, color="0.45", lw=3.0, label="inductive (no slopes)")
        below = False  # a label close to the last one's error goes under its whisker instead
        previous = None
        for s, xi in sorted(zip(known, x), key=lambda p: p[1]):
            a = areas[s]
            ax.errorbar([xi], [a.point], yerr=[[a.point - a.low], [a.high - a.point]], color=colors[s], marker="o",
                        capsize=3, lw=1.5)  # fmt: skip
            below = previous is not None and xi / previous < 1.06 and not below
            at, offset, va = (a.low, -3, "top") if below else (a.high, 3, "bottom")
            ax.annotate(str(s), (xi, at), textcoords="offset points", xytext=(0, offset), ha="center", va=va,
                        fontsize=7)
            previous = xi
        ax.set_xscale("log")
        ax.set_xlabel("theory's held-out error (state + reward MSE)")
        ax.set_ylabel("area under the curve (IQM, 95% interval)")
        ax.set_title("each theory's area against its error (labels: examples per action)", fontsize=10)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="lower left")
    fig.tight_layout()
    save_figure(fig, path)


def write_curves_csv(runs: list[Run], path: Path) -> None:
    with atomic_write(path, newline="") as f:
        writer = csv.writer(f)
        writer.writerow(["learner", "weighting", "theory_size", "seed", "episode", "success_rate"])
        for r in sorted(runs, key=lambda r: (r.learner, r.weighting, r.theory_size, r.seed)):
            for e, s in zip(r.episodes, r.success):
                writer.writerow([r.learner, r.weighting, r.theory_size, r.seed, int(e), float(s)])


def read_theory_errors(fig3c_csv: Path, by_component: bool = False) -> dict[int, float] | dict[int, dict]:
    """Held-out error of each theory (``fig3c.csv``): state + reward, or with ``by_component``
    ``{"state": ..., "reward": ...}``."""
    with open(fig3c_csv) as f:
        errors = {
            int(r["examples_per_action"]): {c: float(r[f"{c}_error"]) for c in ("state", "reward")}
            for r in csv.DictReader(f)
        }
    return errors if by_component else {size: e["state"] + e["reward"] for size, e in errors.items()}
