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
    refuse_overwrite(out / "model_based.md", cfg.overwrite, "model-based results")
    fig4 = R.load_runs(cfg.fig4_dirs)
    today = R.load_finished([*cfg.sweep_dirs, *cfg.noisy_dirs])
    groups = R.group(fig4 + today, key=M.condition, sort=True)
    table = M.rows(groups, cfg.window, cfg.reps)
    errors = {0.0: R.read_theory_errors(Path(cfg.fig3c)), float(cfg.noise): R.read_theory_errors(Path(cfg.noisy_fig3c))}
    out.mkdir(parents=True, exist_ok=True)
    M.plot(table, errors, out / "model_based.png")
    planning = _pure_planning(cfg, errors)
    lines = _report(cfg, groups, table, errors, planning, M.same_runs(fig4, today))
    with atomic_write(out / "model_based.md") as f:
        f.write("\n".join(lines) + "\n")
    print("\n".join(lines))


def _pure_planning(cfg, errors) -> dict:
    starts = navigation.test_starts(cfg.test_starts, cfg.test_seed)
    kw = dict(gamma=cfg.gamma, terminal_reward=cfg.planning_terminal_reward)
    clean = M.pure_planning(cfg.theory, sorted(errors[0.0]), {}, starts, cfg.planning_depths, **kw)
    noisy_task = {"actuation_noise": float(cfg.noise)}
    noisy = M.pure_planning(cfg.theory, sorted(errors[float(cfg.noise)]), noisy_task, starts, cfg.planning_depths, **kw)
    return {0.0: clean, float(cfg.noise): noisy}


def _report(cfg, groups, table, errors, planning, provenance) -> list[str]:
    lines = ["# EBNN against Dyna and model-based lookahead", ""]
    lines += [
        "Area under the learning curve (success on the 100 test starts, every 5 episodes, normalised by the",
        "budget) and episodes to 80% (first evaluation whose 3-point centred average reaches 0.8, censored at",
        "the budget), IQM over seeds with rliable's stratified-bootstrap 95% intervals "
        f"({cfg.reps} repetitions). Dyna and lookahead drive the inductive learner (`weighting=none`, the same",
        "local quadratic Q and shared settings as EBNN); EBNN (LOB*) and its uniform and inductive baselines at the",
        "ends are the Fig. 4 runs.",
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
        if (
            m in ("dyna", "lookahead")
            and (line := f"- {learner}, {M.LABELS[m]}: {M.planner_settings(members)}") not in lines
        ):
            lines.append(line)
    for sweep in cfg.tuning_dirs:
        if Path(sweep).exists():
            lines += ["", f"## Tuning: {sweep}", *R.tuning_table(R.load_runs([sweep]))]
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
        lines.append(f"| {M.LABELS[r.method]} | {theory} | {err} | {r.seeds} | {r.area} | {to80} |")
    return lines


def _decisions(mine, reps) -> list[str]:
    """Per theory: area differences with joint intervals, EBNN against each planner and each
    planner against the inductive learner."""
    by = {(r.method, r.theory): r for r in mine}
    ind = by.get(("none", None))
    pairs = [("lob", "dyna"), ("lob", "lookahead"), ("dyna", "none"), ("lookahead", "none"), ("lob", "none")]
    theories = sorted({t for (_, t) in by if t is not None})
    head = [f"{M.LABELS[a]} − {M.LABELS[b]}" for a, b in pairs]
    lines = ["", "Area differences (IQM of the first minus IQM of the second, joint 95% interval):", ""]
    lines += ["| theory | " + " | ".join(head) + " |", "|---|" + "---|" * len(pairs)]
    for t in theories:
        cells = []
        for a, b in pairs:
            x, y = by.get((a, t)), by.get((b, None if b == "none" else t)) if b != "none" else ind
            if x is None or y is None:
                cells.append("-")
                continue
            e = M.difference(x, y, reps)
            cells.append(f"{e.fmt(3)} {M.decide(e)}")
        lines.append(f"| {t} | " + " | ".join(cells) + " |")
    return lines


def _planning_table(planning, errors) -> list[str]:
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
            f"| {learner} | {M.LABELS[m]} | {level:g} | {c['runs']} | " + " | ".join(cells) + f" | {c['run']:.1f} |"
        )
    return lines


if __name__ == "__main__":
    main()
