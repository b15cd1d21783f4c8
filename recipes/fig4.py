"""The paper's Fig. 4 from sweep run directories: plots, every run's curve, and a summary that
checks the paper's four claims with numbers.

    python recipes/train.py -m +sweep=fig4 && python recipes/train.py -m +sweep=fig4_inductive
    python recipes/fig4.py sweep_dirs=[multirun/fig4]
"""

from __future__ import annotations

import math
from pathlib import Path

import hydra
from omegaconf import DictConfig

from ebnn_rl._utils import atomic_write, flatten, matches
from recipes import fig4_report as R


@hydra.main(config_path="config", config_name="fig4", version_base="1.3")
def main(cfg: DictConfig) -> None:
    runs = R.load_runs(cfg.sweep_dirs)
    groups = R.group(runs)
    curves = {cond: R.aggregate(members, cfg.window, cfg.reps) for cond, members in groups.items()}
    out = Path(cfg.results_dir)
    out.mkdir(parents=True, exist_ok=True)
    R.write_curves_csv(runs, out / "fig4_curves.csv")
    learners = sorted({c[0] for c in curves})
    sections = []
    for learner in learners:
        suffix = "" if learner == "local_quadratic" else "_mlp"
        for weighting, tag, title in (("lob", "a", "with LOB*"), ("uniform", "b", "uniform slope weights")):
            if any(c[0] == learner and c[1] == weighting for c in curves):
                name = f"fig4{tag}.png" if not suffix else f"fig4{suffix}{'' if weighting == 'lob' else '_uniform'}.png"
                R.plot_curves(curves, learner, weighting, out / name, f"EBNN ({learner}), {title}")
        claims = R.check_claims(curves, R.read_theory_errors(Path(cfg.fig3c)), learner=learner)
        sections.append(_section(learner, claims))
    tuning = R.load_runs(cfg.tuning_dirs) if cfg.tuning_dirs else []
    with atomic_write(out / "summary.md") as f:
        f.write(_summary(sections, tuning, runs, list(cfg.get("notes", [])), used_settings(groups)))
    print((out / "summary.md").read_text())


def _section(learner: str, claims: R.Claims) -> str:
    lines = [
        f"## {learner}",
        "",
        "| weighting | theory (examples/action) | seeds | episodes to 50% | episodes to 80% | area | final |",
    ]
    lines.append("|---|---|---|---|---|---|---|")
    for r in claims.rows:
        if r["learner"] != learner:
            continue
        e50, e80 = (R._fmt(r[k]) for k in ("episodes_to_50", "episodes_to_80"))
        cells = (r["weighting"], r["theory_size"], r["seeds"], e50, e80, f"{r['area']:.3f}", f"{r['final']:.2f}")
        lines.append("| " + " | ".join(map(str, cells)) + " |")
    headline = "n/a" if math.isnan(claims.headline) else f"{claims.headline:.2f}"
    lines += [
        "",
        f"**Headline ratio** (episodes to 80%, inductive / EBNN with the most accurate theory): {headline}",
        "",
    ]
    lines += [f"- {t}" for t in claims.text]
    return "\n".join(lines)


_REPORTED = ("learner.", "exploration.", "replay.", "episodes", "gamma", "lmbda", "explain.max_prediction_error")


def used_settings(groups: dict) -> list[str]:
    """One line per learner and weighting: the settings its runs were made with, read from each
    run's saved config (the same within a condition: ``fig4_report.group`` refuses otherwise)."""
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


def _summary(sections, tuning: list[R.Run], runs: list[R.Run], notes: list[str], used: list[str]) -> str:
    head = [
        "# Fig. 4: EBNN against purely inductive learning",
        "",
        f"{len(runs)} runs. Curves: IQM over seeds of each run's test success, window-averaged over 3",
        "evaluation points (centred); areas are the normalised area under that curve; 'episodes to x%' is the",
        "first evaluated episode where it reaches x%. Statistics: rliable (Agarwal et al. 2021).",
        "",
        "",
    ]
    body = "\n\n".join(sections)
    if used:
        body += "\n\n## Settings the aggregated runs used (from each run's saved config)\n\n" + "\n".join(used) + "\n"
    if notes:
        body += "\n\n## Fairness\n\n" + "\n".join(f"- {n}" for n in notes) + "\n"
    if tuning:
        rows = ["", "## Settings tried (validation starts, never the test starts)", "",
                "| learner | weighting | inductive_neighbours | ridge | e_max | theory | seed | mean success (curve) |",
                "|---|---|---|---|---|---|---|---|"]  # fmt: skip
        for r in sorted(
            tuning,
            key=lambda r: (
                r.learner,
                r.weighting,
                r.settings["learner"].get("inductive_neighbours", 0),
                r.settings["learner"].get("ridge", 0),
            ),
        ):
            lr, e_max = r.settings["learner"], r.settings.get("explain", {}).get("max_prediction_error", "-")
            theory = "-" if r.weighting == "none" else r.theory_size
            cells = (
                r.learner,
                r.weighting,
                lr.get("inductive_neighbours", "-"),
                lr.get("ridge", "-"),
                e_max,
                theory,
                r.seed,
            )
            rows.append("| " + " | ".join(map(str, cells)) + f" | {r.success.mean():.3f} |")
        body += "\n".join(rows)
    return "\n".join(head) + body + "\n"


if __name__ == "__main__":
    main()
