"""Lifelong EBNN's aggregation on synthetic run directories with known curves and theory errors."""

from __future__ import annotations

import _runs
import pytest
from _runs import EPISODES, ramp

from recipes.studies import common as R
from recipes.studies.lifelong import tables as L


def write_run(folder, *, refinement="none", task=None, theory_errors=None, **kwargs):
    settings = {"refinement": {"name": refinement}, "planner": {"name": "none"}, "task": task or {}}
    columns = None if theory_errors is None else {
        "theory_state_error": theory_errors, "theory_reward_error": [0.0] * len(theory_errors)
    }  # fmt: skip
    _runs.write_run(folder, settings=settings, columns=columns, **kwargs)


@pytest.fixture
def study(tmp_path):
    """Original task and goal_sw: inductive reaches 100% at 80 episodes; EBNN frozen at 40 and
    refined at 20; the refined theory's error halves every 10 episodes from 0.1."""
    sw = L.task_names()["goal_sw"]
    for seed in range(3):
        for name, task in (("orig", None), ("sw", sw)):
            write_run(tmp_path / f"{name}/none/{seed}", weighting="none", task=task, seed=seed, success=ramp(80))
            write_run(tmp_path / f"{name}/lob/{seed}", task=task, seed=seed, success=ramp(40))
            errors = [0.1 * 0.5**i for i in range(len(EPISODES))]
            write_run(tmp_path / f"{name}/refined/{seed}", refinement="online", task=task, seed=seed,
                      success=ramp(20), theory_errors=errors)  # fmt: skip
    return tmp_path


def conditions(folder):
    runs = R.load_runs([folder])
    return L.conditions(R.group(runs, key=L.key_of(L.task_names()), sort=True), window=1, reps=200)


def test_conditions_by_refinement_and_task(study):
    conds = conditions(study)
    assert set(conds) == {
        (learner, method, ref, theory, task)
        for task in ("navigation", "goal_sw")
        for learner, method, ref, theory in (
            ("local_quadratic", "none", "none", None),
            ("local_quadratic", "lob", "none", 8192),
            ("local_quadratic", "lob", "online", 8192),
        )
    }
    assert conds[("local_quadratic", "lob", "online", 8192, "goal_sw")].to80.point == 20


def test_the_refined_theorys_error_is_read_at_the_asked_episodes(study):
    refined = conditions(study)[("local_quadratic", "lob", "online", 8192, "navigation")]
    at = L.theory_error_at(refined.members, [10, 30, 60], reps=100)
    assert at[10].point == pytest.approx(0.05) and at[30].point == pytest.approx(0.0125)
    assert at[60].point == pytest.approx(0.1 * 0.5**6)
    assert L.theory_error_at(refined.members, [10], reps=100, component="reward")[10].point == 0.0
    with pytest.raises(ValueError, match="component"):
        L.theory_error_at(refined.members, [10], reps=100, component="both")


def test_transfer_totals_and_their_ratio(study):
    conds = conditions(study)
    per = {m: [conds[("local_quadratic", *m, t)] for t in ("navigation", "goal_sw")]
           for m in (("none", "none", None), ("lob", "online", 8192))}  # fmt: skip
    # 80% at episode 64 -> the evaluation at 70, per task; the refined EBNN at 16 -> 20
    assert L.total_episodes_to_80(per[("none", "none", None)], reps=100).point == pytest.approx(140)
    ratio = L.ratio_of_totals(per[("none", "none", None)], per[("lob", "online", 8192)], reps=100)
    assert ratio.point == pytest.approx(3.5) and ratio.low == ratio.high  # identical seeds: no spread


def test_a_task_in_no_config_file_is_refused(tmp_path):
    write_run(tmp_path / "odd", task={"goal": [0.1, 0.7]}, success=ramp(50))
    with pytest.raises(ValueError, match="in no config/task file"):
        conditions(tmp_path)
