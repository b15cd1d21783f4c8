"""The curvature study's report on synthetic run directories with known curves."""

from __future__ import annotations

import csv
import subprocess
import sys
from pathlib import Path

import pytest
from _runs import ramp, write_run

from recipes.studies import common as R
from recipes.studies.curvature import report

ROOT = Path(__file__).resolve().parents[1]
CURVED = {"learner": {"name": "local_quadratic", "curvature_coef": 0.1}}


@pytest.fixture
def study(tmp_path):
    # slopes only reaches 100% at 40 (best theory), 80 (middle) and 100 (weakest), inductive at 100;
    # with curvature: faster at the best theory, the same at the weakest, slower at the middle one
    base, curv = tmp_path / "fig4", tmp_path / "curvature"
    for seed in (0, 1, 2):
        write_run(base / f"none/{seed}", weighting="none", seed=seed, success=ramp(100))
        for size, slopes, curved in ((5, 100, 100), (202, 80, 95 + seed), (8192, 40, 20 + seed)):
            write_run(base / f"lob/{size}/{seed}", theory_size=size, seed=seed, success=ramp(slopes))
            write_run(curv / f"{size}/{seed}", theory_size=size, seed=seed, success=ramp(curved), settings=CURVED)
    return tmp_path


def test_verdicts_and_the_answer_are_decided_from_intervals(study):
    runs = [*report.curvature_runs([study / "curvature"]), *report.baseline_runs([str(study / "fig4")])]
    scored = {c: R.scores(m, 1) for c, m in R.group(runs).items()}
    rows = {r["theory"]: r for r in report.comparisons(scored, reps=200)}
    assert [rows[s]["verdict"] for s in (5, 202, 8192)] == ["undecided", "worse", "better"]
    assert rows[5]["vs_slopes"].point == 0 and rows[8192]["vs_slopes"].low > 0
    assert rows[8192]["vs_inductive"].point > rows[8192]["vs_slopes"].point > 0
    sentence = report.answer(list(rows.values()))
    assert "help in 1 of 3 conditions and hurt in 1" in sentence
    assert f"local_quadratic {rows[8192]['vs_slopes']} with the best theory (1 better, 1 undecided, 1 worse" in sentence


def test_a_run_without_curvature_is_refused(study):
    write_run(study / "curvature" / "plain", theory_size=5, seed=9, success=ramp(50))
    with pytest.raises(ValueError, match="not a curvature run"):
        report.curvature_runs([study / "curvature"])


def test_the_report_end_to_end(study):
    out = study / "results"
    subprocess.run([sys.executable, str(ROOT / "recipes" / "studies" / "curvature" / "report.py"),
                    f"sweep_dirs=[{study / 'curvature'}]", f"baseline_curves={study / 'fig4'}", "tuning_dirs=[]",
                    f"results_dir={out}", "reps=200", f"fig3c={ROOT / 'recipes' / 'results' / 'fig3c.csv'}",
                    f"hydra.run.dir={study / 'hydra'}"], check=True, capture_output=True, cwd=ROOT)  # fmt: skip
    text = (out / "curvature.md").read_text()
    assert "**Answer to open question (d).**" in text and "| local_quadratic | 8192 | 3, 3 |" in text
    with open(out / "curvature_curves.csv") as f:
        rows = list(csv.DictReader(f))
    assert {r["weighting"] for r in rows} == {report.CURVATURE} and len(rows) == 9 * 11
    assert (out / "curvature.png").stat().st_size > 0
