"""The paper's Fig. 4 from sweep run directories: plots, every run's curve, and a summary that
checks the paper's four claims with numbers.

    python recipes/train.py -m +sweep=fig4 && python recipes/train.py -m +sweep=fig4_inductive
    python recipes/studies/fig4/report.py sweep_dirs=[multirun/fig4]
"""

from __future__ import annotations

import functools
from pathlib import Path

import hydra
import numpy as np
from omegaconf import DictConfig

from ebnn_rl.io import atomic_write, flatten, matches
from recipes.outputs import refuse_overwrite
from recipes.studies import common as R


@hydra.main(config_path="../../config", config_name="fig4", version_base="1.3")
def main(cfg: DictConfig) -> None:
    out = Path(cfg.results_dir)
    if cfg.get("curves_csv"):  # the headline alone, from per-run curves (the committed fig4_curves.csv)
        refuse_overwrite(out / "headline.md", cfg.overwrite, "a headline")
        paths = [cfg.curves_csv] if isinstance(cfg.curves_csv, str) else list(cfg.curves_csv)
        runs = R.load_curves(paths)
        out.mkdir(parents=True, exist_ok=True)
        with atomic_write(out / "headline.md") as f:
            f.write(headline(R.group(runs), cfg.window, cfg.reps, " + ".join(paths)))
        if cfg.get("figures"):  # the Fig. 4 figures too, from the same curves
            groups = R.group(runs)
            write_figures(groups, {c: R.scores(m, cfg.window) for c, m in groups.items()}, cfg, out)
        print((out / "headline.md").read_text())
        return
    refuse_overwrite(out / "summary.md", cfg.overwrite, "Fig. 4 results")
    runs = R.load_runs(cfg.sweep_dirs)
    groups = R.group(runs)
    curves = {cond: R.aggregate(members, cfg.window, cfg.reps) for cond, members in groups.items()}
    scored = {cond: R.scores(members, cfg.window) for cond, members in groups.items()}
    out.mkdir(parents=True, exist_ok=True)
    R.write_curves_csv(runs, out / "fig4_curves.csv")
    with atomic_write(out / "headline.md") as f:
        f.write(headline(groups, cfg.window, cfg.reps, "fig4_curves.csv"))
    write_figures(groups, scored, cfg, out, curves)
    sections = []
    for learner in sorted({c[0] for c in curves}):
        claims = R.check_claims(scored, R.read_theory_errors(Path(cfg.fig3c)), learner=learner, reps=cfg.reps)
        gains = {c: R.late_gain(curve) for c, curve in curves.items() if c[0] == learner}
        sections.append(_section(learner, claims, gains))
    tuning = R.tuning_table(R.load_runs(cfg.tuning_dirs)) if cfg.tuning_dirs else []
    profile = profile_table(R.time_profile(cfg.sweep_dirs))
    with atomic_write(out / "summary.md") as f:
        f.write(_summary(sections, tuning, runs, list(cfg.get("notes", [])), used_settings(groups), profile))
    print((out / "summary.md").read_text())


def write_figures(groups: dict, scored: dict, cfg: DictConfig, out: Path, curves: dict | None = None) -> None:
    """Fig. 4a/4b per learner (``fig4a.png``, ``fig4b.png``; ``fig4_mlp.png``, ``fig4_mlp_uniform.png``):
    the curves, and each theory's area against its held-out error beside them."""
    curves = curves or {cond: R.aggregate(members, cfg.window, cfg.reps) for cond, members in groups.items()}
    errors = R.read_theory_errors(Path(cfg.fig3c))
    for learner in sorted({c[0] for c in curves}):
        suffix = "" if learner == "local_quadratic" else "_mlp"
        for weighting, tag, title in (("lob", "a", "with LOB*"), ("uniform", "b", "uniform slope weights")):
            if not any(c[0] == learner and c[1] == weighting for c in curves):
                continue
            name = f"fig4{tag}.png" if not suffix else f"fig4{suffix}{'' if weighting == 'lob' else '_uniform'}.png"
            areas = {s: R.estimate(R.iqm, sc.area, reps=cfg.reps) for (lrn, w, s), sc in scored.items()
                     if lrn == learner and w == weighting}  # fmt: skip
            if (learner, "none", None) in scored:
                areas[None] = R.estimate(R.iqm, scored[(learner, "none", None)].area, reps=cfg.reps)
            R.plot_curves(curves, learner, weighting, out / name, f"EBNN ({learner}), {title}", areas, errors)


def headline(groups: dict, window: int, reps: int, source: str) -> str:
    """The study's headline per learner, its most accurate theory's EBNN (LOB*) against the
    inductive learner: the whole-curve areas and their difference (the stable statistic), and
    episodes to 80% interpolated between evaluations, with their ratio; beside it the ratio of
    first evaluations at 80% (the grid statistic reported before)."""
    lines = [
        f"# Fig. 4 headline (from {source})",
        "",
        "The most accurate theory's EBNN (LOB*) against the purely inductive learner: IQM over seeds, 95%",
        f"stratified-bootstrap intervals ({reps:,} repetitions, each condition's seeds resampled on their own).",
        "Area: the normalised area under a run's test-success curve. Episodes to 80%: where the run's curve",
        f"(window-averaged over {window} evaluation points) first reaches 80%, interpolated between evaluations;",
        "the last column takes the first evaluated episode at 80% instead (evaluations every 5 episodes).",
        "",
        "| learner | theory | seeds (EBNN, inductive) | area, EBNN | area, inductive | area difference "
        "| P(EBNN area > inductive) | episodes to 80%, EBNN | inductive | ratio | ratio, first evaluation |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for learner in sorted({c[0] for c in groups}):
        sizes = sorted(s for (lrn, w, s) in groups if lrn == learner and w == "lob")
        if not sizes or (learner, "none", None) not in groups:
            continue
        ebnn, inductive = groups[(learner, "lob", sizes[-1])], groups[(learner, "none", None)]
        e, i = R.scores(ebnn, window), R.scores(inductive, window)
        e_grid, i_grid = R.scores(ebnn, window, interpolate=False), R.scores(inductive, window, interpolate=False)
        est = functools.partial(R.estimate, reps=reps)
        ratio = est(lambda a, b: R.iqm(a) / R.iqm(b), i.to80, e.to80)
        grid = est(lambda a, b: R.iqm(a) / R.iqm(b), i_grid.to80, e_grid.to80)
        cells = [
            learner, sizes[-1], f"{len(ebnn)}, {len(inductive)}", est(R.iqm, e.area), est(R.iqm, i.area),
            est(lambda a, b: R.iqm(a) - R.iqm(b), e.area, i.area),
            est(R.probability_of_improvement, e.area, i.area).fmt(2),
            R.fmt_episodes(est(R.iqm, e.to80), e.censored80, 1), R.fmt_episodes(est(R.iqm, i.to80), i.censored80, 1),
            ratio.fmt(2), grid.fmt(2),
        ]  # fmt: skip
        lines.append("| " + " | ".join(map(str, cells)) + " |")
    return "\n".join(lines) + "\n"


def _section(learner: str, claims: R.Claims, gains: dict) -> str:
    lines = [
        f"## {learner}",
        "",
        "| weighting | theory | seeds | episodes to 50% | episodes to 80% | area | final | P(area > inductive) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in claims.rows:
        if r["learner"] != learner:
            continue
        to50, to80 = (R.fmt_episodes(r[k], r[f"censored{k[2:]}"]) for k in ("to50", "to80"))
        poi = r["poi"].fmt(2) if "poi" in r else "-"
        cells = (r["weighting"], r["theory_size"], r["seeds"], to50, to80, r["area"], r["final"].fmt(2), poi)
        lines.append("| " + " | ".join(map(str, cells)) + " |")
    lines += [
        "",
        f"**Headline ratio** (episodes to 80% interpolated, inductive / EBNN with the most accurate theory, "
        f"IQM over seeds, "
        f"95% interval): {claims.headline.fmt(2)}",
        "",
    ]
    lines += [f"- {t}" for t in claims.text]
    if gains:
        worst = max(gains, key=gains.get)
        lines += [
            "",
            f"Budget check: over the last quarter of the budget the IQM curves rose by at most {gains[worst]:+.2f} "
            f"({worst[1]}, theory {worst[2] or '-'}); median {np.median(list(gains.values())):+.2f}.",
        ]
    return "\n".join(lines)


_REPORTED = ("learner.", "exploration.", "replay.", "episodes", "gamma", "lmbda", "explain.max_prediction_error")


def used_settings(groups: dict) -> list[str]:
    """One line per learner and weighting: the settings its runs were made with, read from each
    run's saved config (the same within a condition: ``common.group`` refuses otherwise)."""
    seen: dict[tuple, set] = {}
    for (learner, weighting, _), members in groups.items():
        flat = flatten(members[0].settings)
        kept = {k: v for k, v in flat.items() if matches(k, _REPORTED)}
        if weighting == "none":
            kept.pop("explain.max_prediction_error", None)  # the inductive learner explains nothing
        seen.setdefault((learner, weighting), set()).add(tuple(sorted((k, str(v)) for k, v in kept.items())))
    return [
        f"- {learner}, {weighting}: " + ", ".join(f"{k}={v}" for k, v in variant)
        for (learner, weighting), variants in sorted(seen.items())
        for variant in sorted(variants)
    ]


def profile_table(totals: dict[str, dict[str, float]]) -> list[str]:
    """Where the runs' time went, per learner: seconds per phase summed over runs, and shares."""
    if not totals:
        return []
    phases = [
        p for p in ("collect", "explain", "imagine", "replay", "evaluate") if any(p in t for t in totals.values())
    ]
    lines = ["| learner | runs | run time (s) | " + " | ".join(phases) + " | other |", "|" + "---|" * (len(phases) + 4)]
    for learner, t in sorted(totals.items()):
        other = t["run"] - sum(t.get(p, 0.0) for p in phases)
        shares = [f"{t.get(p, 0.0):.0f} ({t.get(p, 0.0) / t['run']:.0%})" for p in phases]
        lines.append(
            f"| {learner} | {t['runs']} | {t['run']:.0f} | "
            + " | ".join(shares)
            + f" | {other:.0f} ({other / t['run']:.0%}) |"
        )
    return lines


def _summary(sections, tuning, runs: list[R.Run], notes: list[str], used: list[str], profile=()) -> str:
    head = [
        "# Fig. 4: EBNN against purely inductive learning",
        "",
        f"{len(runs)} runs. Per run: the normalised area under its test-success curve, and the episode where its",
        "curve (window-averaged over 3 evaluation points, centred) first reaches 50% / 80%, interpolated between",
        "evaluations; runs that never do are censored at the budget (their count is given; a statistic over them",
        "is then a lower bound).",
        "Per condition: the interquartile mean over seeds with its 95% stratified-bootstrap interval (rliable,",
        "Agarwal et al. 2021); comparisons (ratio, differences, probability of improvement, rank correlation)",
        "resample each condition's seeds independently. Claims are decided from the intervals of whole-curve",
        "areas: 'undecided' where an interval straddles the line.",
        "",
        "",
    ]
    body = "\n\n".join(sections)
    if used:
        body += "\n\n## Settings the aggregated runs used (from each run's saved config)\n\n" + "\n".join(used) + "\n"
    if notes:
        body += "\n\n## Protocol\n\n" + "\n".join(f"- {n}" for n in notes) + "\n"
    if profile:
        body += "\n## Where the runs' time went (seconds summed over runs, from each run's timing.json)\n\n"
        body += "\n".join(profile) + "\n"
    if tuning:
        body += "\n## Settings tried (validation starts, never the test starts)\n" + "\n".join(tuning) + "\n"
    return "\n".join(head) + body + "\n"


if __name__ == "__main__":
    main()
