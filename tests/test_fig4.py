"""Fig. 4 aggregation on synthetic run directories with known curves, and a quick sweep end to end."""

from __future__ import annotations

import csv
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml
from _runs import ramp, write_run

from recipes.studies import common as R

ROOT = Path(__file__).resolve().parents[1]
FIG4_REPORT = ROOT / "recipes" / "studies" / "fig4" / "report.py"


SIZES_AND_REACH = ((5, 100), (13, 90), (80, 60), (510, 40), (8192, 20))


@pytest.fixture
def synthetic(tmp_path):
    # inductive reaches 100% at episode 100; EBNN faster the more accurate the theory (five
    # theories); without LOB* the weak theory is worse than inductive
    seeds = (0, 1, 2)
    for seed in seeds:
        write_run(tmp_path / f"none/{seed}", weighting="none", seed=seed, success=ramp(100))
        for size, reach in SIZES_AND_REACH:
            write_run(tmp_path / f"lob/{size}/{seed}", theory_size=size, seed=seed, success=ramp(reach))
        write_run(
            tmp_path / f"uniform/5/{seed}", weighting="uniform", theory_size=5, seed=seed, success=ramp(100, top=0.5)
        )
        write_run(tmp_path / f"uniform/8192/{seed}", weighting="uniform", theory_size=8192, seed=seed, success=ramp(30))
    return tmp_path


def scored_of(folder, window=1):
    runs = R.load_runs([folder])
    return {cond: R.scores(members, window) for cond, members in R.group(runs).items()}, runs


ERRORS = {5: 0.2, 13: 0.15, 80: 0.1, 510: 0.05, 8192: 0.01}


def test_per_run_scores_and_censoring(synthetic):
    scored, runs = scored_of(synthetic)
    assert len(runs) == 3 * 8
    inductive = scored[("local_quadratic", "none", None)]
    np.testing.assert_array_equal(inductive.to50, [50, 50, 50])
    np.testing.assert_array_equal(inductive.to80, [80, 80, 80])
    np.testing.assert_allclose(inductive.area, 0.5)
    best = scored[("local_quadratic", "lob", 8192)]
    np.testing.assert_array_equal(best.to80, [16, 16, 16])  # the line reaches 80% at 16, between evaluations 15 and 20
    on_the_grid = R.scores(R.group(runs)[("local_quadratic", "lob", 8192)], 1, interpolate=False)
    np.testing.assert_array_equal(on_the_grid.to80, [20, 20, 20])  # the next evaluation
    weak_uniform = scored[("local_quadratic", "uniform", 5)]
    assert weak_uniform.censored80 == 3 and weak_uniform.censored50 == 0
    np.testing.assert_array_equal(weak_uniform.to80, [100, 100, 100])  # censored at the budget
    assert {len(s.area) for s in scored.values()} == {3}
    curve = R.aggregate(R.group(runs)[("local_quadratic", "none", None)], window=1, reps=50)
    np.testing.assert_allclose(curve.iqm, ramp(100))  # identical seeds: the IQM is the curve, no spread
    np.testing.assert_allclose(curve.low, curve.high)


def verdicts(claims) -> list[str]:
    return claims.verdicts


def test_claims_give_the_known_answers(synthetic):
    scored, _ = scored_of(synthetic)
    claims = R.check_claims(scored, ERRORS, reps=200)
    assert claims.headline.point == pytest.approx(80 / 16)
    assert verdicts(claims) == ["holds", "holds", "holds", "holds"]
    # reversing the accuracy ordering breaks claim (2) and only it
    reversed_errors = {s: 1 - e for s, e in ERRORS.items()}
    assert verdicts(R.check_claims(scored, reversed_errors, reps=200)) == ["holds", "does not hold", "holds", "holds"]
    # fewer than five theories: claim (2) is not decided from a handful of points
    few = {k: v for k, v in scored.items() if k[2] not in (13, 510)}
    assert verdicts(R.check_claims(few, ERRORS, reps=200))[1] == "undecided"
    row = next(r for r in claims.rows if r["weighting"] == "uniform" and r["theory_size"] == 5)
    assert row["censored80"] == 3 and row["poi"].point == 0.0  # every uniform run below every inductive one


def test_intervals_widen_with_seed_noise_and_straddling_is_undecided(tmp_path):
    # the weakest theory's seeds fall either side of the inductive curve: no verdict on (3)
    for seed in range(6):
        write_run(tmp_path / f"none/{seed}", weighting="none", seed=seed, success=ramp(60 + 10 * (seed % 3)))
        reach = (30, 100, 100)[seed % 3]
        write_run(tmp_path / f"lob5/{seed}", theory_size=5, seed=seed, success=ramp(reach, top=0.6 + 0.4 * (seed % 2)))
        for size, reach in SIZES_AND_REACH[1:]:
            write_run(tmp_path / f"lob/{size}/{seed}", theory_size=size, seed=seed, success=ramp(reach))
    scored, _ = scored_of(tmp_path)
    claims = R.check_claims(scored, ERRORS, reps=500)
    assert claims.verdicts[2] == "undecided", claims.text[2]
    area = next(r for r in claims.rows if r["theory_size"] == 5)["area"]
    assert area.low < area.point < area.high and area.high - area.low > 0.05
    assert len(claims.verdicts) == 3  # no uniform runs: claim (4) is not made up


def test_estimate_resamples_conditions_independently():
    a, b = np.array([1.0, 2.0, 3.0, 4.0]), np.array([2.0, 2.0])
    est = R.estimate(lambda x, y: x.mean() / y.mean(), a, b, reps=300)
    assert est.point == pytest.approx(1.25) and est.low < 1.25 < est.high
    assert R.estimate(np.mean, b, reps=50).low == 2.0  # no spread, no interval


def test_iqm_and_probability_of_improvement_are_bitwise_rliables():
    """The reports' per-resample statistics, written without scipy's per-call overhead, give
    rliable's numbers exactly: continuous samples and tied, discrete ones (success rates,
    censored episode counts), of every size the studies use."""
    import scipy.stats
    from rliable import metrics

    rng = np.random.default_rng(0)

    def sample(n):
        return rng.normal(size=n) if rng.random() < 0.5 else rng.integers(0, 5, n) / 4  # ties

    for n in list(range(1, 31)) * 20:
        x, y = sample(n), sample(int(rng.integers(1, 31)))
        assert R.iqm(x) == float(metrics.aggregate_iqm(x))
        assert R.probability_of_improvement(x, y) == float(metrics.probability_of_improvement(x[:, None], y[:, None]))
        table = rng.normal(size=(n, 25)) if rng.random() < 0.5 else rng.integers(0, 10, (n, 25)) / 10
        np.testing.assert_array_equal(R.trimmed_mean(table, axis=0), scipy.stats.trim_mean(table, 0.25, axis=0))
    same = sample(7)
    assert R.probability_of_improvement(same, same.copy()) == 0.5  # rliable's convention for identical samples
    assert np.isnan(R.iqm([])) and np.isnan(R.probability_of_improvement([np.nan, 1.0], [0.0]))


def test_tuning_table_lists_every_setting_and_the_one_kept(tmp_path):
    for k, reach in ((9, 80), (40, 30)):
        for seed in (100, 101, 102):
            folder = tmp_path / f"k{k}/{seed}"
            write_run(folder, weighting="none", seed=seed, success=ramp(reach))
            path = folder / ".hydra" / "config.yaml"
            cfg = yaml.safe_load(path.read_text())
            cfg["learner"]["inductive_neighbours"] = k
            path.write_text(yaml.safe_dump(cfg))
    lines = R.tuning_table(R.load_runs([tmp_path]))
    rows = [x for x in lines if x.startswith("| 9 ") or x.startswith("| 40 ")]
    assert len(rows) == 2 and rows[1].endswith("| yes |") and not rows[0].endswith("| yes |")
    assert "| 3 |" in rows[0]  # three seeds behind each setting
    assert R.kept_setting(R.load_runs([tmp_path])) == {"learner.inductive_neighbours": 40}
    out = subprocess.run(
        [sys.executable, str(ROOT / "recipes" / "studies" / "tuned.py"), str(tmp_path)],
        capture_output=True,
        text=True,
        cwd=ROOT,
    )
    assert out.stdout.strip() == "learner.inductive_neighbours=40"  # the override the study's next step gets


def test_interpolated_crossings_golden():
    """By hand: the curve 0, 0.2, 0.5, 0.9, 1.0 at episodes 0, 5, 10, 15, 20 crosses 0.8 three
    quarters of the way from 10 to 15 (0.5 + 0.75 x 0.4 = 0.8), 0.5 at 10 exactly, 0 at once."""
    run = R.Run("local_quadratic", "lob", 5, 0, np.array([0, 5, 10, 15, 20]), np.array([0.0, 0.2, 0.5, 0.9, 1.0]))
    assert R.run_episodes_to(run, 0.8, 1) == (13.75, False)
    assert R.run_episodes_to(run, 0.8, 1, interpolate=False) == (15.0, False)
    assert R.run_episodes_to(run, 0.5, 1) == (10.0, False)
    assert R.run_episodes_to(run, 0.0, 1) == (0.0, False)
    assert R.run_episodes_to(run, 1.01, 1) == (20.0, True)  # never: censored at the budget


def test_the_headline_from_per_run_curves_equals_the_one_from_run_directories(synthetic, tmp_path):
    runs = R.load_runs([synthetic])
    R.write_curves_csv(runs, tmp_path / "curves.csv")
    again = R.load_curves(tmp_path / "curves.csv")
    with pytest.raises(ValueError, match="repeats runs already given"):  # pooled twice: counted twice
        R.load_curves([tmp_path / "curves.csv", tmp_path / "curves.csv"])
    assert sorted((r.condition, r.seed) for r in again) == sorted((r.condition, r.seed) for r in runs)
    scored = {c: R.scores(m, 3) for c, m in R.group(runs).items()}
    from_csv = {c: R.scores(m, 3) for c, m in R.group(again).items()}
    for cond in scored:
        np.testing.assert_array_equal(from_csv[cond].area, scored[cond].area)
        np.testing.assert_array_equal(from_csv[cond].to80, scored[cond].to80)
    out = subprocess.run(
        [sys.executable, str(FIG4_REPORT), f"curves_csv={tmp_path / 'curves.csv'}", "reps=100",
         "window=1", f"results_dir={tmp_path / 'results'}", f"hydra.run.dir={tmp_path / 'fig4_out'}"],
        cwd=ROOT, capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert out.returncode == 0, out.stderr[-3000:]
    row = next(x for x in (tmp_path / "results" / "headline.md").read_text().splitlines() if x.startswith("| local"))
    cells = [c.strip() for c in row.strip("|").split("|")]
    assert cells[-2].startswith("5.00") and cells[-1].startswith("4.00")  # 80 / 16 interpolated, 80 / 20 on the grid


def test_window_average():
    np.testing.assert_allclose(R.window_average(np.array([0.0, 1.0, 0.0, 1.0]), 3), [0.5, 1 / 3, 2 / 3, 0.5])
    np.testing.assert_allclose(R.window_average(np.array([0.2, 0.4]), 1), [0.2, 0.4])


def test_mismatched_evaluation_grids_are_refused(synthetic):
    runs = R.load_runs([synthetic])
    runs[0].episodes = runs[0].episodes + 1
    with pytest.raises(ValueError, match="different episodes"):
        R.group(runs)


@pytest.mark.slow
def test_quick_sweep_end_to_end(tmp_path):
    """Two theories, one seed, a few episodes: the joblib launcher, then the aggregation."""
    theories, sweep = tmp_path / "theories", tmp_path / "multirun"
    common = [
        f"theory.dir={theories}", "theory.steps=200", "theory.selection_steps=100", "theory.held_out_per_action=100",
        "episodes=4", "evaluation.eval_every=2", "evaluation.test_starts=10", "seed=0", "hydra.launcher.n_jobs=2",
    ]  # fmt: skip
    env = dict(os.environ, MUJOCO_GL="disable")
    train = [sys.executable, str(ROOT / "recipes" / "train.py"), "-m"]
    for overrides in (
        ["+sweep=fig4", "theory_size=5,80", "weighting=lob,uniform", f"hydra.sweep.dir={sweep}/grid"],
        ["+sweep=fig4_inductive", "theory_size=80", f"hydra.sweep.dir={sweep}/inductive"],
    ):
        out = subprocess.run(
            [*train, *overrides, *common], env=env, cwd=ROOT, capture_output=True, text=True, timeout=300
        )
        assert out.returncode == 0, out.stderr[-3000:]
    fig3c = tmp_path / "fig3c.csv"
    fig3c.write_text("examples_per_action,state_error,reward_error\n5,0.02,0.15\n80,0.007,0.12\n")
    results = tmp_path / "results"
    out = subprocess.run(
        [sys.executable, str(FIG4_REPORT), f"sweep_dirs=[{sweep}]", f"results_dir={results}",
         f"fig3c={fig3c}", "reps=100", "tuning_dirs=[]", f"hydra.run.dir={tmp_path / 'fig4_out'}"],
        env=env, cwd=ROOT, capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert out.returncode == 0, out.stderr[-3000:]
    for name in ("fig4a.png", "fig4b.png", "fig4_curves.csv", "summary.md"):
        assert (results / name).stat().st_size > 0
    summary = (results / "summary.md").read_text()
    assert "Headline ratio" in summary and "(1) EBNN beats inductive learning" in summary
    assert "## Where the runs' time went" in summary  # every run's timing.json, summed
    again = subprocess.run(
        [sys.executable, str(FIG4_REPORT), f"sweep_dirs=[{sweep}]", f"results_dir={results}",
         f"fig3c={fig3c}", "reps=100", "tuning_dirs=[]", f"hydra.run.dir={tmp_path / 'fig4_out2'}"],
        env=env, cwd=ROOT, capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert again.returncode != 0 and "overwrite=true" in again.stderr  # committed results are never replaced
    used = summary.split("## Settings the aggregated runs used")[1]  # read from the runs, not from config text
    # one inductive component: the same neighbourhood and ridge for EBNN and the inductive learner
    for weighting in ("lob", "none"):
        line = next(x for x in used.splitlines() if x.startswith(f"- local_quadratic, {weighting}: "))
        assert "learner.inductive_neighbours=20" in line and "learner.ridge=0.1" in line
    with open(results / "fig4_curves.csv") as f:
        assert len(list(csv.DictReader(f))) == 5 * 3  # five runs, three evaluations each


def test_inductive_runs_repeated_per_theory_count_once(synthetic, tmp_path):
    for seed in (0, 1, 2):
        write_run(tmp_path / f"none_again/{seed}", weighting="none", theory_size=5, seed=seed, success=ramp(50))
    groups = R.group(R.load_runs([synthetic]))
    members = groups[("local_quadratic", "none", None)]
    assert len(members) == 3 and {m.theory_size for m in members} == {8192}


def test_runs_with_different_settings_are_never_merged(synthetic, tmp_path):
    other = tmp_path / "other_k"
    for seed in (3, 4):
        write_run(other / str(seed), theory_size=8192, seed=seed, success=ramp(40))
        path = other / str(seed) / ".hydra" / "config.yaml"
        cfg = yaml.safe_load(path.read_text())
        cfg["learner"]["inductive_neighbours"] = 40
        path.write_text(yaml.safe_dump(cfg))
    with pytest.raises(ValueError, match=r"learner\.inductive_neighbours"):
        R.group(R.load_runs([synthetic, other]))
    R.group(R.load_runs([other]))  # alone they are one condition
    # a setting that changes no number (the kept fits' cache) does not split a condition
    path = other / "4" / ".hydra" / "config.yaml"
    cfg = yaml.safe_load(path.read_text())
    cfg["learner"]["cache_size"] = 0
    path.write_text(yaml.safe_dump(cfg))
    assert len(R.group(R.load_runs([other]))[("local_quadratic", "lob", 8192)]) == 2
    # the gate's terminal e_T,full acts only with its e_T set: absent or 0.5, one condition while e_T is null ...
    for seed, planner in ((3, {"name": "gated"}), (4, {"name": "gated", "terminal_trust_error": None,
                                                      "terminal_full_trust_error": 0.5})):  # fmt: skip
        path = other / str(seed) / ".hydra" / "config.yaml"
        cfg = yaml.safe_load(path.read_text())
        cfg["planner"] = planner
        path.write_text(yaml.safe_dump(cfg))
    assert len(R.group(R.load_runs([other]))[("local_quadratic", "lob", 8192)]) == 2
    cfg["planner"]["terminal_trust_error"] = 1.0  # ... two once it is set
    path.write_text(yaml.safe_dump(cfg))
    with pytest.raises(ValueError, match=r"planner\.terminal_trust_error"):
        R.group(R.load_runs([other]))


def test_late_gain_says_whether_a_curve_has_flattened():
    episodes = np.arange(0, 101, 10)
    flat = R.Curve(episodes, np.clip(episodes / 40, 0, 1), None, None, 3)
    rising = R.Curve(episodes, episodes / 100, None, None, 3)
    assert R.late_gain(flat) == pytest.approx(0.0)
    assert R.late_gain(rising) == pytest.approx(0.3)  # mean of 0.8-1.0 minus mean of 0.5-0.7 (up to episode 75)
