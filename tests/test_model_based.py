"""The model-based study's aggregation on synthetic run directories with known curves."""

from __future__ import annotations

import _runs
import numpy as np
import pytest
from _runs import EPISODES, ramp

from recipes.studies import common as R
from recipes.studies.model_based import tables as M


def write_run(folder, *, planner=None, noise=None, **kwargs):
    # Fig. 4-era runs have no planner key; today's also save theory.task (null: the run's own task)
    settings = {} if planner is None else {"planner": planner, "theory": {"task": None}}
    if noise is not None:
        settings["task"] = {"actuation_noise": noise}
    _runs.write_run(folder, settings=settings, **kwargs)


DYNA = {"name": "dyna", "rollouts": 4, "horizon": 5, "terminal_reward": 0.5}
NONE = {"name": "none"}


@pytest.fixture
def study(tmp_path):
    """Fig. 4-era runs (no planner key): EBNN reaches 100% at 20 episodes with the best theory,
    40 with the weak one, inductive at 80. Today's runs: Dyna at 30 (best) and 90 (weak), a
    rerun of two inductive seeds, and the noisy task's EBNN."""
    fig4, today = tmp_path / "fig4", tmp_path / "today"
    for seed in range(4):
        write_run(fig4 / f"none/{seed}", weighting="none", seed=seed, success=ramp(80))
        for size, reach in ((5, 40), (8192, 20)):
            write_run(fig4 / f"lob/{size}/{seed}", theory_size=size, seed=seed, success=ramp(reach))
        for size, reach in ((5, 90), (8192, 30)):
            seconds = {"collect": 1.0, "imagine": 2.0, "replay": 3.0, "evaluate": 4.0, "run": 11.0}
            write_run(
                today / f"dyna/{size}/{seed}", weighting="none", planner=DYNA, theory_size=size, seed=seed,
                success=ramp(reach), seconds=seconds,
            )  # fmt: skip
        write_run(today / f"noisy/{seed}", planner=NONE, seed=seed, noise=0.2, success=ramp(60))
    for seed in range(2):
        write_run(today / f"none/{seed}", weighting="none", planner=NONE, seed=seed, success=ramp(80))
    return fig4, today


def test_conditions_split_by_method_theory_and_noise(study):
    fig4, today = (R.load_runs([d]) for d in study)
    groups = R.group(fig4 + today, key=M.condition, sort=True)
    assert set(groups) == {
        ("local_quadratic", "none", None, 0.0),
        ("local_quadratic", "lob", 5, 0.0),
        ("local_quadratic", "lob", 8192, 0.0),
        ("local_quadratic", "dyna", 5, 0.0),  # Dyna drives the inductive learner but keeps its theory
        ("local_quadratic", "dyna", 8192, 0.0),
        ("local_quadratic", "lob", 8192, 0.2),
    }
    # a seed rerun today counts once; its saved planner=none and theory.task=null are the old runs' defaults
    assert len(groups[("local_quadratic", "none", None, 0.0)]) == 4
    assert M.same_runs(fig4, today) == (2, 2)  # and its curves are those of the Fig. 4 runs


def test_a_planner_run_with_other_settings_is_refused(study, tmp_path):
    other = {**DYNA, "rollouts": 8}
    write_run(tmp_path / "other", weighting="none", planner=other, theory_size=5, seed=9, success=ramp(90))
    runs = R.load_runs([*study, tmp_path / "other"])
    with pytest.raises(ValueError, match=r"planner\.rollouts"):
        R.group(runs, key=M.condition, sort=True)


def test_decisions_and_table_give_the_known_answers(study, tmp_path):
    table = M.rows(R.group(R.load_runs(list(study)), key=M.condition, sort=True), window=1, reps=200)
    by = {(r.method, r.theory, r.noise): r for r in table}
    best, weak = by[("lob", 8192, 0.0)], by[("dyna", 5, 0.0)]
    assert best.to80.point == 20 and best.censored80 == 0
    np.testing.assert_allclose(best.area.point, R.run_area(R.Run("x", "lob", 1, 0, EPISODES, ramp(20))))
    assert weak.to80.point == 80 and weak.area.point < by[("none", None, 0.0)].area.point
    assert M.decide(M.difference(by[("lob", 5, 0.0)], weak, reps=200)) == "better"
    assert M.decide(M.difference(weak, by[("lob", 5, 0.0)], reps=200)) == "worse"
    errors = {0.0: {5: 0.2, 8192: 0.01}, 0.2: {8192: 0.05}}
    M.plot(table, errors, tmp_path / "model_based.png")
    assert (tmp_path / "model_based.png").stat().st_size > 10_000


def test_cost_per_episode_reads_each_runs_timing(study):
    costs = M.cost_per_episode([study[1]])
    dyna = costs[("local_quadratic", "dyna", 0.0)]
    assert dyna["runs"] == 8
    assert dyna["imagine"] == pytest.approx(1e3 * 2.0 / 100) and dyna["run"] == pytest.approx(1e3 * 11.0 / 100)


GATED = {"name": "gated", "depth": 2, "rollouts": 8, "horizon": 8, "trust_error": 0.3, "full_trust_error": 0.05}


def test_planners_driving_ebnn_and_the_gated_learner_are_their_own_methods_against_the_best_rival(study, tmp_path):
    from recipes.studies.model_based.report import _decisions

    today = tmp_path / "ebnn_planners"
    for seed in range(4):  # EBNN + Dyna is the best rival at 8192 (reach 15 against lob's 20, Dyna's 30)
        write_run(today / f"dl/{seed}", planner=DYNA, theory_size=8192, seed=seed, success=ramp(15))
        for size, reach in ((5, 40), (8192, 10)):
            write_run(today / f"g/{size}/{seed}", planner=GATED, theory_size=size, seed=seed, success=ramp(reach))
    groups = R.group(R.load_runs([*study, today]), key=M.condition, sort=True)
    assert {("local_quadratic", "dyna+lob", 8192, 0.0), ("local_quadratic", "gated+lob", 5, 0.0)} <= set(groups)
    assert ("local_quadratic", "dyna", 8192, 0.0) in groups and len(groups[("local_quadratic", "dyna", 8192, 0.0)]) == 4
    table = [r for r in M.rows(groups, window=1, reps=200) if r.noise == 0.0]
    lines = _decisions(table, reps=200)
    assert "gated (LOB*) − the best other" in lines[3] and "gated (LOB*) − inductive" in lines[3]
    weak, best = (next(line for line in lines if line.startswith(f"| {t} |")) for t in (5, 8192))
    assert "undecided (EBNN (LOB*))" in weak  # the same curve as EBNN's at theory 5: a tie with it
    assert "better (EBNN + Dyna)" in best  # reach 10 against the best rival's 15
    assert [M.label(m) for m in ("gated+lob", "dyna+lob", "lookahead")] == ["gated (LOB*)", "EBNN + Dyna", "lookahead"]


def gated_run(folder, planner, replay, **kwargs):
    """A gated run's folder: its config with the explainer's scales (the trust's metric) and a
    final checkpoint holding ``replay``."""
    import torch

    write_run(folder, planner=planner, success=ramp(10), **kwargs)
    explain = {"max_prediction_error": 4.0, "state_scale": [1.0] * 4, "reward_scale": 1.0}
    path = folder / ".hydra" / "config.yaml"
    path.write_text(path.read_text() + "explain:\n" + "".join(f"  {k}: {v}\n" for k, v in explain.items()))
    torch.save({"replay": replay}, folder / "checkpoint.pt")


def test_the_trust_on_visited_states_reads_a_gated_runs_real_steps(tmp_path):
    import torch
    from tensordict import TensorDict

    planner = {**GATED, "trust_neighbours": 1, "trust_scale": [1.0] * 4}
    obs = torch.tensor([[1.0, 0.0, 1.0, 0.0], [3.0, 0.0, 1.0, 0.0], [5.0, 0.0, 1.0, 0.0]])
    off = torch.tensor([[0.0, 0, 0, 0], [0.2, 0, 0, 0], [9.0, 0, 0, 0]])  # the last one imagined: left out
    replay = TensorDict(
        observation=obs, next=TensorDict(observation=obs, reward=torch.zeros(3, 1), batch_size=[3]),
        ebnn=TensorDict(predicted_observation=obs + off, predicted_reward=torch.tensor([[0.0], [0.1], [0.0]]),
                        batch_size=[3]),
        dyna=TensorDict(imagined=torch.tensor([False, False, True]), batch_size=[3]), batch_size=[3],
    )  # fmt: skip
    gated_run(tmp_path / "g", planner, replay)
    (run,) = R.load_runs([tmp_path / "g"])
    error, trust = M.trust_on_visited(run)
    np.testing.assert_allclose(error, [0.0, 0.3], atol=1e-6)  # ‖0.2‖ + |0.1|
    np.testing.assert_allclose(trust, [1.0, 0.0], atol=1e-6)  # (0.3 − 0.3) / (0.3 − 0.05) = 0: its own step
    M.plot_trust([run], tmp_path / "trust.png")
    assert (tmp_path / "trust.png").stat().st_size > 5_000
    # a run with the terminal factor: its steps' trust is times c_T (here the terminal step's reward
    # error 0.75 against e_T 1 and e_T,full 0.5: c_T = 0.5)
    terminal = {**planner, "terminal_trust_error": 1.0, "terminal_full_trust_error": 0.5}
    replay["next", "terminated"] = torch.tensor([[False], [True], [False]])
    replay["next", "reward"] = torch.tensor([[0.0], [0.85], [0.0]])  # r̂ 0.1 at the terminal step: error 0.75
    gated_run(tmp_path / "t", terminal, replay)
    (run,) = R.load_runs([tmp_path / "t"])
    assert run.settings["planner"]["terminal_trust_error"] == 1.0
    _, trust = M.trust_on_visited(run)
    assert trust[0] == pytest.approx(0.5)
    # one noise level a figure: a noisy run's panel says so, mixed levels are refused
    gated_run(tmp_path / "n", planner, replay, noise=0.2)
    (noisy,) = R.load_runs([tmp_path / "n"])
    M.plot_trust([noisy], tmp_path / "trust_noisy.png")
    assert (tmp_path / "trust_noisy.png").stat().st_size > 5_000
    with pytest.raises(ValueError, match="one actuation noise level"):
        M.plot_trust([run, noisy], tmp_path / "mixed.png")
    # seven theories: two rows of at most TRUST_COLUMNS panels, not one row seven panels wide
    sizes = (5, 13, 32, 80, 202, 510, 1286)
    for size in sizes:
        gated_run(tmp_path / f"s{size}", planner, replay, theory_size=size)
    M.plot_trust(R.load_runs([tmp_path / f"s{size}" for size in sizes]), tmp_path / "nine.png")
    height, width = plt_image_size(tmp_path / "nine.png")
    assert M.TRUST_COLUMNS == 5 and 2.4 < width / height < 3.0  # 5 × 3.2 wide, 2 × 3.0 high: 2.67


def plt_image_size(path) -> tuple[int, int]:
    from matplotlib import image

    return image.imread(path).shape[:2]


def test_the_per_run_curves_csv_holds_each_runs_success_curve_once(study, tmp_path):
    import csv

    groups = R.group(R.load_runs(list(study)), key=M.condition, sort=True)
    M.write_curves(groups, tmp_path / "curves.csv")
    with open(tmp_path / "curves.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == sum(len(runs) for runs in groups.values()) * len(EPISODES)
    for (learner, m, theory, level), runs in groups.items():
        for run in runs:
            mine = [r for r in rows if (r["method"], r["learner"], float(r["noise"]), int(r["seed"])) == (m, learner,
                    level, run.seed) and (theory is None or int(r["theory_size"]) == theory)]  # fmt: skip
            success = np.array([float(r["success_rate"]) for r in mine])
            np.testing.assert_array_equal(success, run.success)


def test_the_committed_kind_of_curves_file_gives_back_the_runs_conditions_and_areas(study, tmp_path):
    groups = R.group(R.load_runs(list(study)), key=M.condition, sort=True)
    M.write_curves(groups, tmp_path / "curves.csv")
    again = R.group(M.load_curves(tmp_path / "curves.csv"), key=M.condition, sort=True)
    assert set(again) == set(groups)  # method, learner, theory and noise rebuilt from the columns
    for cond, runs in groups.items():
        assert sorted(R.run_area(r) for r in again[cond]) == sorted(R.run_area(r) for r in runs)
    M.plot(M.rows(again, 1, 50), {0.0: {5: 0.2, 8192: 0.01}, 0.2: {8192: 0.05}}, tmp_path / "again.png")


def test_no_planning_depths_load_no_theory():
    # main: the report trained every missing theory for a table with no column (planning_depths=[])
    planning = M.pure_planning(None, [5, 8192], {}, None, [], gamma=0.8, terminal_reward=0.5)
    assert planning == {5: {}, 8192: {}}
    from recipes.studies.model_based.report import _planning_table

    assert _planning_table({0.0: planning}, {}) == [""]  # and the report has no empty section for it


def test_the_tuning_tables_are_written_whole_or_refused(study, tmp_path):
    from omegaconf import OmegaConf

    from recipes.studies.model_based.report import _report
    from recipes.studies.tuned import write_tables
    from recipes.studies.tuning import parse_tables

    runs = R.load_runs(list(study))
    groups = R.group(runs, key=M.condition, sort=True)
    table = M.rows(groups, window=1, reps=200)
    cfg = OmegaConf.create({"reps": 200, "sweep_dirs": [str(study[1])], "noisy_dirs": []})
    errors = {0.0: {5: 0.2, 8192: 0.01}, 0.2: {8192: 0.05}}
    lines = _report(cfg, groups, table, errors, {0.0: {}}, (0, 0))
    assert any("model_based_tuning.md" in line for line in lines)  # the report points to the tables
    tuned = study[1] / "dyna"  # one setting, its seeds and theories alike (a tuning step's runs)
    write_tables([str(tuned)], tmp_path / "tuning.md")
    (only,) = parse_tables(tmp_path / "tuning.md")
    assert only.section == "Tuning: dyna" and "/" not in only.section  # the sweep's name, no machine path
    with pytest.raises(FileNotFoundError, match="no run"):  # a step whose runs are missing: refused, not skipped
        write_tables([str(tuned), str(tmp_path / "gone")], tmp_path / "again.md")
    assert not (tmp_path / "again.md").exists()
