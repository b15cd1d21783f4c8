"""The model-based study's report: EBNN against Dyna and lookahead on the same nine theories,
deterministic and under actuation noise; ``model_based.md`` and ``model_based.png``.

    bash recipes/studies/model_based/study.sh                # the whole study, then this report
    python recipes/studies/model_based/report.py results_dir=outputs/results
"""

from __future__ import annotations

from pathlib import Path

import hydra
from omegaconf import DictConfig

from ebnn_rl.io import atomic_write
from envs import navigation
from recipes.outputs import refuse_overwrite
from recipes.studies import common as R
from recipes.studies.model_based import tables as M


@hydra.main(config_path="../../config", config_name="model_based", version_base="1.3")
def main(cfg: DictConfig) -> None:
    out = Path(cfg.results_dir)
    if cfg.get("curves_csv"):  # the figure alone, from the committed per-run curves
        refuse_overwrite(out / "model_based.png", cfg.overwrite, "the model-based figure")
        groups = R.group(M.load_curves(cfg.curves_csv), key=M.condition, sort=True)
        table = M.rows(groups, cfg.window, cfg.reps)
        fig3c = {0.0: Path(cfg.fig3c), float(cfg.noise): Path(cfg.noisy_fig3c)}
        errors = {level: R.read_theory_errors(fig3c[level]) for level in sorted({r.noise for r in table})}
        out.mkdir(parents=True, exist_ok=True)
        M.plot(table, errors, out / "model_based.png")
        print(f"wrote {out / 'model_based.png'}")
        return
    refuse_overwrite(out / "model_based.md", cfg.overwrite, "model-based results")
    fig4 = R.load_runs(cfg.fig4_dirs)
    today = R.load_finished([*cfg.sweep_dirs, *cfg.noisy_dirs])
    groups = R.group(fig4 + today, key=M.condition, sort=True)
    table = M.rows(groups, cfg.window, cfg.reps)
    levels = {r.noise for r in table}  # noisy errors and planning only where there are noisy runs
    fig3c = {0.0: Path(cfg.fig3c), float(cfg.noise): Path(cfg.noisy_fig3c)}
    errors = {level: R.read_theory_errors(fig3c[level]) for level in sorted(levels)}
    out.mkdir(parents=True, exist_ok=True)
    M.plot(table, errors, out / "model_based.png")
    M.write_curves(groups, out / "model_based_curves.csv")
    planning = _pure_planning(cfg, errors)
    for noisy, name in ((False, "model_based_trust.png"), (True, "model_based_trust_noisy.png")):
        gated = [r for r in today if M.method(r) == "gated+lob" and r.learner == "local_quadratic"
                 and bool(M.noise(r)) == noisy]  # fmt: skip
        if gated:
            M.plot_trust(gated, out / name)
    lines = _report(cfg, groups, table, errors, planning, M.same_runs(fig4, today))
    with atomic_write(out / "model_based.md") as f:
        f.write("\n".join(lines) + "\n")
    print("\n".join(lines))


def _pure_planning(cfg, errors) -> dict:
    starts = navigation.test_starts(cfg.test_starts, cfg.test_seed)
    kw = dict(gamma=cfg.gamma, terminal_reward=cfg.planning_terminal_reward)
    tasks = {0.0: {}, float(cfg.noise): {"actuation_noise": float(cfg.noise)}}
    return {
        level: M.pure_planning(cfg.theory, sorted(per_theory), tasks[level], starts, cfg.planning_depths, **kw)
        for level, per_theory in errors.items()
    }


def _report(cfg, groups, table, errors, planning, provenance) -> list[str]:
    lines = ["# EBNN against Dyna and model-based lookahead", ""]
    lines += [
        "Area under the learning curve (success on the 100 test starts, every 5 episodes, normalised by the",
        "budget) and episodes to 80% (first evaluation whose 3-point centred average reaches 0.8, censored at",
        "the budget), IQM over seeds with rliable's stratified-bootstrap 95% intervals "
        f"({cfg.reps} repetitions). Dyna and lookahead drive the inductive learner (`weighting=none`, the same",
        "local quadratic Q and shared settings as EBNN); EBNN + Dyna and EBNN + lookahead drive EBNN's (LOB*);",
        "the gated learner (`planner=gated`) is EBNN with the lookahead and Dyna gated by the theory's",
        "measured trust per state. EBNN (LOB*) and its uniform and inductive baselines at the ends are the Fig. 4",
        "runs.",
        "",
    ]
    matched, identical = provenance
    if matched:
        lines += [
            f"Provenance: {matched} runs of the Fig. 4 sweep were rerun with this study's code (same condition and "
            f"seed); {identical} of them have identical success curves.",
            "",
        ]
    for learner in ("local_quadratic", "mlp"):
        for level in sorted({r.noise for r in table}):
            mine = [r for r in table if r.learner == learner and r.noise == level]
            if mine:
                lines += _condition_table(learner, level, mine, errors[level])
                lines += _decisions(mine, cfg.reps)
    lines += _planning_table(planning, errors)
    lines += _cost_table(M.cost_per_episode([*cfg.sweep_dirs, *cfg.noisy_dirs]))
    lines += ["", "## The planners' settings (read from the runs)", ""]
    for (learner, m, _, _), members in sorted(groups.items(), key=str):
        if m in M.PLANNED and (line := f"- {learner}, {M.label(m)}: {M.planner_settings(members)}") not in lines:
            lines.append(line)
    lines += [
        "",
        "## Tuning",
        "",
        "Every setting the planners' and the gated learner's tuning tried, and the one kept: "
        "model_based_tuning.md (written by the study's tuning steps, recipes/studies/tuned.py --table).",
    ]
    return lines


def _condition_table(learner, level, mine, errors) -> list[str]:
    lines = [
        "",
        f"## {learner}, actuation noise {level:g}",
        "",
        "| method | theory | held-out error | seeds | area | episodes to 80% |",
        "|---|---|---|---|---|---|",
    ]
    for r in mine:
        theory = "-" if r.theory is None else str(r.theory)
        err = "-" if r.theory is None else f"{errors[r.theory]:.4f}"
        to80 = R.fmt_episodes(r.to80, r.censored80)
        lines.append(f"| {M.label(r.method)} | {theory} | {err} | {r.seeds} | {r.area} | {to80} |")
    return lines


def _decisions(mine, reps) -> list[str]:
    """Per theory: area differences with joint intervals, EBNN against each planner and each
    planner against the inductive learner."""
    by = {(r.method, r.theory): r for r in mine}
    ind = by.get(("none", None))
    pairs = [("lob", "dyna"), ("lob", "lookahead"), ("dyna", "none"), ("lookahead", "none"), ("lob", "none")]
    theories = sorted({t for (_, t) in by if t is not None})
    pairs += [(a, b) for a, b in (("gated+lob", "best"), ("gated+lob", "none")) if any(m == a for m, _ in by)]
    head = [f"{M.label(a)} − {'the best other' if b == 'best' else M.label(b)}" for a, b in pairs]
    lines = ["", "Area differences (IQM of the first minus IQM of the second, joint 95% interval):", ""]
    lines += ["| theory | " + " | ".join(head) + " |", "|---|" + "---|" * len(pairs)]
    for t in theories:
        cells = []
        for a, b in pairs:
            x, y = by.get((a, t)), ind if b == "none" else _best_rival(by, t) if b == "best" else by.get((b, t))
            if x is None or y is None:
                cells.append("-")
                continue
            e = M.difference(x, y, reps)
            rival = f" ({M.label(y.method)})" if b == "best" else ""
            cells.append(f"{e.fmt(3)} {M.decide(e)}{rival}")
        lines.append(f"| {t} | " + " | ".join(cells) + " |")
    return lines


def _best_rival(by: dict, theory):
    """The condition with the highest IQM area at ``theory`` among the gated learner's rivals."""
    rivals = [by[(m, theory)] for m in M.RIVALS if (m, theory) in by]
    return max(rivals, key=lambda r: r.area.point) if rivals else None


def _planning_table(planning, errors) -> list[str]:
    if not any(depths for per_theory in planning.values() for depths in per_theory.values()):
        return [""]  # planning_depths=[]: no column, no section (the blank line that ends the tables above)
    lines = ["", "## Pure planning: lookahead with a zero Q (the theory alone, from episode 0)", ""]
    for level, per_theory in planning.items():
        depths = sorted(next(iter(per_theory.values())))
        lines += [f"Actuation noise {level:g}, success on the test starts:", ""]
        lines += ["| theory | " + " | ".join(f"depth {d}" for d in depths) + " |", "|---|" + "---|" * len(depths)]
        for size, by_depth in sorted(per_theory.items()):
            lines.append(f"| {size} | " + " | ".join(f"{by_depth[d]:.2f}" for d in depths) + " |")
        lines.append("")
    return lines


def _cost_table(costs) -> list[str]:
    lines = [
        "## Cost per training episode (ms; runs of this study's code, mean over runs, evaluation included)",
        "",
        "| learner | method | noise | runs | " + " | ".join(M.PHASES) + " | total |",
        "|---|---|---|---|" + "---|" * (len(M.PHASES) + 1),
    ]
    for (learner, m, level), c in sorted(costs.items()):
        cells = [f"{c.get(p, 0.0):.1f}" for p in M.PHASES]
        lines.append(
            f"| {learner} | {M.label(m)} | {level:g} | {c['runs']} | " + " | ".join(cells) + f" | {c['run']:.1f} |"
        )
    return lines


if __name__ == "__main__":
    main()
