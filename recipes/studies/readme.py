"""The README's results figures, computed from the committed per-run curves: every number in the
block between ``<!-- results -->`` and ``<!-- /results -->`` comes from here, and
``tests/test_readme_results.py`` fails when the README and this computation drift apart.

    python recipes/studies/readme.py           # print the block
    python recipes/studies/readme.py --write   # write it into README.md

Statistics (the studies' own): a run's *area* is the trapezoid area under its curve divided by
the span of episodes (or frames), :func:`recipes.studies.common.run_area`; across runs the IQM
with rliable's 95% stratified-bootstrap interval (2,000 repetitions, numpy seed 0); a
difference of two conditions is the difference of their IQMs, with one joint interval.
"""

from __future__ import annotations

import argparse
import csv
import functools
from collections import defaultdict
from pathlib import Path

import numpy as np

from recipes.studies import common as R

ROOT = Path(__file__).resolve().parents[2]
RESULTS = ROOT / "recipes" / "results"
README = ROOT / "README.md"
BEGIN, END = "<!-- results: written by recipes/studies/readme.py from the committed curves -->", "<!-- /results -->"
REPS, WINDOW = 2000, 3

est = functools.partial(R.estimate, reps=REPS)


def difference(a, b) -> R.Estimate:
    """IQM of ``a`` minus IQM of ``b``, one joint interval."""
    return est(lambda x, y: R.iqm(x) - R.iqm(y), a, b)


def signed(e: R.Estimate, digits: int = 3) -> str:
    return f"{e.point:+.{digits}f} [{e.low:+.{digits}f}, {e.high:+.{digits}f}]"


def fig4_lines() -> list[str]:
    """The paper's four claims per learner, from ``fig4_curves.csv`` (and the theories' errors)."""
    runs = R.load_curves(RESULTS / "fig4_curves.csv")
    errors = R.read_theory_errors(RESULTS / "fig3c.csv")
    scored = {c: R.scores(m, WINDOW) for c, m in R.group(runs).items()}
    unseen = R.load_curves(RESULTS / "unseen_seeds" / "fig4_curves.csv")
    u = R.group(unseen)
    unseen_gap = difference(*(R.scores(u[c], WINDOW).area for c in (("local_quadratic", "lob", 8192),
                                                                     ("local_quadratic", "none", None))))  # fmt: skip
    head = "| Fig. 4 (10 seeds at the ends, 5 between; areas IQM [95%]) | local quadratic Q (the paper's) | neural Q |"
    lines = [head, "|---|---|---|"]
    cells = defaultdict(list)
    for learner in ("local_quadratic", "mlp"):
        claims = R.check_claims(scored, errors, learner=learner, reps=REPS)
        inductive = scored[(learner, "none", None)]
        sizes = sorted(s for (lrn, w, s) in scored if lrn == learner and w == "lob")
        lob = {s: scored[(learner, "lob", s)] for s in sizes}
        best, weakest = sizes[-1], sizes[0]
        v = claims.verdicts
        theory_errors = [errors[s] for s in sizes]
        rho = est(lambda *a, e=theory_errors: R.spearman(e, [R.iqm(x) for x in a]), *(lob[s].area for s in sizes))
        cells["(1) area, best theory − inductive"].append(
            f"{v[0]}: **{signed(difference(lob[best].area, inductive.area))}**"
        )
        cells["episodes to 80%, inductive / EBNN (best theory)"].append(claims.headline.fmt(2))
        cells["(2) Spearman(theory error, area), 9 theories"].append(f"{v[1]}: {signed(rho, 2)}")
        cells["(3) area, weakest theory − inductive (holds above −0.05)"].append(
            f"{v[2]}: {signed(difference(lob[weakest].area, inductive.area))}"
        )
        uniform = scored[(learner, "uniform", weakest)]
        cells["(4) area, uniform weights, weakest theory − inductive"].append(
            f"{v[3]}: {signed(difference(uniform.area, inductive.area))}"
        )
    cells["(1) on 20 seeds the study never used"] = [signed(unseen_gap), "-"]
    order = ["(1) area, best theory − inductive", "(1) on 20 seeds the study never used",
             "episodes to 80%, inductive / EBNN (best theory)", "(2) Spearman(theory error, area), 9 theories",
             "(3) area, weakest theory − inductive (holds above −0.05)",
             "(4) area, uniform weights, weakest theory − inductive"]  # fmt: skip
    return lines + [f"| {row} | {' | '.join(cells[row])} |" for row in order]


def model_based_lines() -> list[str]:
    """EBNN against the planners and the gated learner, local quadratic Q, no noise."""
    areas = defaultdict(dict)  # (method, theory) -> {seed: area}
    curves = defaultdict(list)
    with open(RESULTS / "model_based_curves.csv") as f:
        for r in csv.DictReader(f):
            if r["learner"] == "local_quadratic" and float(r["noise"]) == 0:
                curves[(r["method"], int(r["theory_size"]), int(r["seed"]))].append(
                    (int(r["episode"]), float(r["success_rate"])))  # fmt: skip
    for (m, size, seed), points in curves.items():
        episodes, success = map(np.array, zip(*sorted(points)))
        areas[(m, None if m == "none" else size)][seed] = R.run_area(R.Run("", m, size, seed, episodes, success))

    def a(m, size):
        return np.array(list(areas[(m, None if m == "none" else size)].values()))

    lines = ["| model-based (local quadratic Q; areas IQM [95%]) | weakest theory (5/action) | best theory (8192) |",
             "|---|---|---|"]  # fmt: skip
    for label, x, y in (("EBNN (LOB*) − Dyna", "lob", "dyna"), ("EBNN (LOB*) − lookahead", "lob", "lookahead"),
                        ("gated − EBNN (LOB*)", "gated+lob", "lob"), ("gated − lookahead", "gated+lob", "lookahead"),
                        ("gated − inductive", "gated+lob", "none")):  # fmt: skip
        lines.append(
            f"| {label} | {signed(difference(a(x, 5), a(y, 5)))} | {signed(difference(a(x, 8192), a(y, 8192)))} |"
        )
    return lines


def continuous_lines() -> list[str]:
    """EBNN-TD3 with the strong and the weak theory against TD3, on both continuous tasks."""
    lines = ["| EBNN-TD3 − TD3 (10 seeds each; areas IQM [95%]) | strong theory (16,384) | weakest (64) |",
             "|---|---|---|"]  # fmt: skip
    for task, folder, digits in (("continuous navigation (success)", "continuous", 3),
                                 ("dm_control point_mass (return)", "continuous_point_mass", 0)):  # fmt: skip
        curves = defaultdict(list)
        with open(RESULTS / folder / "continuous_curves.csv") as f:
            for r in csv.DictReader(f):
                curves[(r["method"], int(r["seed"]))].append((int(r["frames"]), float(r["score"])))
        areas = defaultdict(list)
        for (m, seed), points in sorted(curves.items()):
            frames, score = map(np.array, zip(*sorted(points)))
            areas[m].append(R.run_area(R.Run("", m, 0, seed, frames, score)))
        strong, weak = (difference(areas[f"EBNN-TD3, theory {n}"], areas["TD3"]) for n in (16384, 64))
        lines.append(f"| {task} | {signed(strong, digits)} | {signed(weak, digits)} |")
    return lines


def curvature_lines() -> list[str]:
    """Curvature targets against slopes only at the two ends, per learner, and the one-sentence
    answer to the paper's open question (d) over all nine theories (the curvature report's own)."""
    from recipes.studies.curvature import report as curvature

    baseline = [r for r in R.load_curves(RESULTS / "fig4_curves.csv") if r.weighting in ("lob", "none")]
    runs = [*R.load_curves(RESULTS / "curvature_curves.csv"), *baseline]
    scored = {c: R.scores(m, WINDOW) for c, m in R.group(runs, sort=True).items()}
    rows = {(r["learner"], r["theory"]): r for r in curvature.comparisons(scored, REPS, full=False)}
    lines = ["| curvature − slopes only (LOB*; areas IQM [95%]) | weakest theory (5/action) | best theory (8192) |",
             "|---|---|---|"]  # fmt: skip
    for learner, label in (("local_quadratic", "local quadratic Q"), ("mlp", "neural Q")):
        ends = (rows[(learner, size)] for size in (5, 8192))
        lines.append(f"| {label} | " + " | ".join(f"{r['verdict']}: {signed(r['vs_slopes'])}" for r in ends) + " |")
    return [*lines, "", f"Open question (d). {curvature.answer(list(rows.values()))}"]


def block() -> str:
    body = [*fig4_lines(), "", *model_based_lines(), "", *continuous_lines(), "", *curvature_lines()]
    return "\n".join([BEGIN, *body, END])


def replace_block(text: str, new: str) -> str:
    if text.count(BEGIN) != 1 or text.count(END) != 1:
        raise ValueError(f"README.md must hold the results block's markers once each: {BEGIN} ... {END}")
    head, rest = text.split(BEGIN)
    return head + new + rest.split(END, 1)[1]


def current_block(text: str) -> str:
    return BEGIN + text.split(BEGIN)[1].split(END)[0] + END


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--write", action="store_true", help="write the block into README.md")
    args = parser.parse_args(argv)
    new = block()
    if args.write:
        README.write_text(replace_block(README.read_text(), new))
    print(new)


if __name__ == "__main__":
    main()
