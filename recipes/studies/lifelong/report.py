"""Lifelong EBNN's report: weak theories refined online (study A) and one theory carried to new
tasks (study B); ``lifelong.md``, ``lifelong.png`` and ``transfer.png``.

    bash recipes/studies/lifelong/study.sh                 # the studies, then this report
    python recipes/studies/lifelong/report.py results_dir=outputs/results
"""

from __future__ import annotations

from pathlib import Path

import hydra
from omegaconf import DictConfig

from ebnn_rl.io import atomic_write
from recipes.outputs import refuse_overwrite
from recipes.studies import common as R
from recipes.studies.lifelong import tables as L
from recipes.studies.model_based import tables as M

METHODS = {("none", "none"): "inductive", ("lob", "none"): "EBNN, frozen theory", ("lob", "online"): "EBNN, refined"}


@hydra.main(config_path="../../config", config_name="lifelong", version_base="1.3")
def main(cfg: DictConfig) -> None:
    out = Path(cfg.results_dir)
    refuse_overwrite(out / "lifelong.md", cfg.overwrite, "lifelong results")
    dirs = [*cfg.fig4_dirs, *cfg.lifelong_dirs, *cfg.model_based_dirs, *cfg.transfer_dirs]
    runs = [r for r in R.load_finished(dirs) if r.learner == "local_quadratic"]
    runs = [r for r in runs if not (r.settings.get("task") or {}).get("actuation_noise")]  # the noisy study aside
    names = L.task_names()
    conds = L.conditions(R.group(runs, key=L.key_of(names), sort=True), cfg.window, cfg.reps)
    out.mkdir(parents=True, exist_ok=True)
    frozen = R.read_theory_errors(Path(cfg.fig3c), by_component=True)
    lines = ["# Lifelong EBNN: theories refined online, and carried to new tasks", ""]
    lines += _study_a(cfg, conds, frozen, out)
    lines += _study_b(cfg, conds, names, out)
    lines += _cost(dirs)
    with atomic_write(out / "lifelong.md") as f:
        f.write("\n".join(lines) + "\n")
    print("\n".join(lines))


def _study_a(cfg, conds, frozen, out) -> list[str]:
    theories, episodes = list(cfg.weak_theories), list(cfg.error_episodes)
    ind = conds.get(("local_quadratic", "none", "none", None, L.ORIGINAL))
    lines = [
        "## Study A: weak theories refined online (local quadratic Q, original task, test starts)",
        "",
        "Area under the curve and episodes to 80%: IQM over seeds, rliable stratified-bootstrap 95% intervals.",
        "",
        "| method | theory | seeds | area | episodes to 80% |",
        "|---|---|---|---|---|",
    ]
    curves, errors, error_rows = {}, {}, []
    for size in theories:
        references = {
            c: {size: frozen[size][c], cfg.reference_theory: frozen[cfg.reference_theory][c]} for c in L.COMPONENTS
        }
        errors[size] = {"references": references}
        for method in ("lob", "dyna"):
            for ref in ("none", "online"):
                c = conds.get(("local_quadratic", method, ref, size, L.ORIGINAL))
                if c is None:
                    continue
                label = f"{'EBNN (LOB*)' if method == 'lob' else 'Dyna'}, {'refined' if ref == 'online' else 'frozen'}"
                to80 = R.fmt_episodes(c.to80, c.scores.censored80)
                lines.append(f"| {label} | {size} | {len(c.members)} | {c.area} | {to80} |")
                if method == "lob":  # the curves drawn: EBNN frozen and refined
                    curves[("lob", ref, size)] = R.aggregate(c.members, cfg.window, cfg.reps)
                if ref != "online":
                    continue
                if method == "lob":
                    every = sorted({int(e) for m in c.members for e in m.episodes if e > 0})
                    errors[size].update({k: L.theory_error_at(c.members, every, cfg.reps, k) for k in L.COMPONENTS})
                for k in L.COMPONENTS:
                    at = L.theory_error_at(c.members, episodes, cfg.reps, k)
                    cells = [at[e].fmt(4) if e in at else "-" for e in episodes]
                    error_rows.append(f"| {label} | {size} | {k} | {frozen[size][k]:.4f} | " + " | ".join(cells) + " |")
    if ind is not None:
        curves[("none", "none", None)] = R.aggregate(ind.members, cfg.window, cfg.reps)
        lines.append(
            f"| inductive | - | {len(ind.members)} | {ind.area} | {R.fmt_episodes(ind.to80, ind.scores.censored80)} |"
        )
    ref = frozen[cfg.reference_theory]
    lines += [
        "",
        "The refined theory's held-out errors (mean squared error per next-state entry, and of the reward, on",
        "10,000 held-out transitions of the task; IQM over the runs) against the frozen theory's, and the",
        f"frozen {cfg.reference_theory}-example theory's: state {ref['state']:.4f}, reward {ref['reward']:.4f}.",
        "",
        "| method | theory | error | frozen | after " + " | after ".join(map(str, episodes)) + " episodes |",
        "|---|---|---|---|" + "---|" * len(episodes),
        *error_rows,
        "",
        "Area differences (joint 95% intervals):",
        "",
        "| theory | refined − frozen (EBNN) | refined EBNN − inductive | refined − frozen (Dyna) |",
        "|---|---|---|---|",
    ]
    pairs = (("lob", "online", "lob", "none"), ("lob", "online", "none", "none"), ("dyna", "online", "dyna", "none"))
    for size in theories:
        cells = []
        for m1, r1, m2, r2 in pairs:
            a = conds.get(("local_quadratic", m1, r1, size, L.ORIGINAL))
            b = ind if m2 == "none" else conds.get(("local_quadratic", m2, r2, size, L.ORIGINAL))
            if a is None or b is None:
                cells.append("-")
                continue
            e = R.estimate(lambda x, y: R.iqm(x) - R.iqm(y), a.scores.area, b.scores.area, reps=cfg.reps)
            cells.append(f"{e.fmt(3)} {M.decide(e)}")
        lines.append(f"| {size} | " + " | ".join(cells) + " |")
    L.plot_lifelong(curves, errors, theories, out / "lifelong.png")
    return [*lines, ""]


def _study_b(cfg, conds, names, out) -> list[str]:
    table = {}
    for task in [L.ORIGINAL, *sorted(n for n in names if n != L.ORIGINAL)]:
        row = {}
        for (method, ref), label in METHODS.items():
            c = conds.get(("local_quadratic", method, ref, None if method == "none" else 8192, task))
            if c is not None:
                row[label] = c
        if len(row) > 1:
            table[task] = row
    if not table:
        return ["## Study B: transfer (not run)", ""]
    lines = [
        "## Study B: one theory (8192/action, trained on the original task) carried to new tasks",
        "",
        "Each task learned from scratch on its own test starts. Episodes to 80%: IQM [95% interval]; the",
        "headline ratio is inductive / EBNN (joint interval).",
        "",
        "| task | " + " | ".join(METHODS.values()) + " | ratio, frozen | ratio, refined |",
        "|---|" + "---|" * (len(METHODS) + 2),
    ]
    ratio = lambda a, b: R.estimate(lambda x, y: R.iqm(x) / R.iqm(y), a.scores.to80, b.scores.to80, reps=cfg.reps)  # noqa: E731
    for task, row in table.items():
        cells = [R.fmt_episodes(row[m].to80, row[m].scores.censored80) if m in row else "-" for m in METHODS.values()]
        ind = row.get("inductive")
        for m in ("EBNN, frozen theory", "EBNN, refined"):
            cells.append(ratio(ind, row[m]).fmt(2) if ind is not None and m in row else "-")
        lines.append(f"| {task} | " + " | ".join(cells) + " |")
    complete = [t for t, row in table.items() if len(row) == len(METHODS)]
    if complete:
        lines += [
            "",
            f"Over the {len(complete)} tasks with every method ({', '.join(complete)}): total episodes to 80%",
            "",
        ]
        totals = {m: L.total_episodes_to_80([table[t][m] for t in complete], cfg.reps) for m in METHODS.values()}
        for m, e in totals.items():
            lines.append(f"- {m}: {e.fmt(0)}")
        for m in ("EBNN, frozen theory", "EBNN, refined"):
            r = L.ratio_of_totals([table[t]["inductive"] for t in complete], [table[t][m] for t in complete], cfg.reps)
            lines.append(f"- inductive / {m}: {r.fmt(2)}")
    L.plot_transfer(table, out / "transfer.png")
    return [*lines, ""]


def _cost(dirs) -> list[str]:
    costs = M.cost_per_episode([d for d in dirs[1:] if Path(d).exists()], by_refinement=True)  # not Fig. 4's runs
    lines = ["## Cost per training episode (ms, mean over runs; refine: the refit and the re-explanation)", ""]
    lines += ["| method | refinement | runs | refine | replay | evaluate | total |", "|---|---|---|---|---|---|---|"]
    for (learner, m, noise, ref), c in sorted(costs.items()):
        if learner == "local_quadratic" and not noise:
            lines.append(
                f"| {M.LABELS[m]} | {ref} | {c['runs']} | {c.get('refine', 0):.1f} | {c.get('replay', 0):.1f} | "
                f"{c.get('evaluate', 0):.1f} | {c['run']:.1f} |"
            )
    return lines


if __name__ == "__main__":
    main()
