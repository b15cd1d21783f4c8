"""The real-valued-action runs' report: methods told apart by their config, areas and frames to a
threshold per run, unfinished runs refused."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import yaml

from recipes.studies import common as R
from recipes.studies.continuous import report as C


def write(folder, *, ebnn=False, seed=0, scores=(0.0, 0.5, 1.0, 1.0), total=10000, **extra):
    cfg = {"seed": seed, "env": {"name": "navigation"}, "collector": {"total_frames": total},
           "ebnn": {"enabled": ebnn, "theory_size": 64, "action_slope_coef": None},
           "dyna": {"enabled": False}, "mage": {"enabled": False}, **extra}  # fmt: skip
    (folder / ".hydra").mkdir(parents=True)
    (folder / ".hydra" / "config.yaml").write_text(yaml.safe_dump(cfg))
    csv = folder / "EXP" / "scalars" / "eval" / "score.csv"
    csv.parent.mkdir(parents=True)
    csv.write_text("".join(f"{2500 * (i + 1)},{s}\n" for i, s in enumerate(scores)))


def test_areas_frames_to_the_threshold_and_the_difference_to_td3(tmp_path):
    for seed in range(3):
        write(tmp_path / f"td3/{seed}", seed=seed, scores=(0.0, 0.4, 0.8, 0.8))
        write(tmp_path / f"ebnn/{seed}", ebnn=True, seed=seed, scores=(0.4, 0.8, 1.0, 1.0))
    by = C.load([tmp_path])
    assert sorted(by) == ["EBNN-TD3, theory 64", "TD3"]
    run = by["TD3"][0]
    assert R.run_area(run) == pytest.approx(np.trapezoid([0, 0.4, 0.8, 0.8], [2500, 5000, 7500, 10000]) / 7500)
    assert R.run_episodes_to(run, 0.8, 1) == (7500.0, False)
    assert R.run_episodes_to(by["EBNN-TD3, theory 64"][0], 0.6, 1) == (3750.0, False)  # interpolated
    text = C.report(by, tmp_path / "out", 0.8, reps=50).read_text()
    # by hand: 2500 (0.2 + 0.6 + 0.8) / 7500 = 0.533 and 2500 (0.6 + 0.9 + 1.0) / 7500 = 0.833
    assert "| TD3 | 3 | 0.533 [0.533, 0.533] | 7500 [7500, 7500] | 0.80 [0.80, 0.80] | 0 |" in text
    assert "- EBNN-TD3, theory 64: 0.300 [0.300, 0.300]" in text
    assert (tmp_path / "out" / "continuous_curves.csv").read_text().count("\n") == 1 + 6 * 4
    again = C.load_curves(tmp_path / "out" / "continuous_curves.csv")  # the committed file gives the runs back
    assert {name: [R.run_area(r) for r in runs] for name, runs in again.items()} == {
        name: [R.run_area(r) for r in sorted(runs, key=lambda r: r.seed)] for name, runs in by.items()
    }
    C.main(["--plot-curves", str(tmp_path / "out" / "continuous_curves.csv"), "--out", str(tmp_path / "fig")])
    assert (tmp_path / "fig" / "continuous.png").stat().st_size > 10_000


def test_the_ablation_and_the_baselines_are_their_own_methods(tmp_path):
    write(tmp_path / "a", ebnn=True)
    cfg = yaml.safe_load((tmp_path / "a/.hydra/config.yaml").read_text())
    cfg["ebnn"]["action_slope_coef"] = 0
    (tmp_path / "a/.hydra/config.yaml").write_text(yaml.safe_dump(cfg))
    write(tmp_path / "m", mage={"enabled": True})
    write(tmp_path / "d", dyna={"enabled": True})
    assert sorted(C.load([tmp_path])) == [
        "Dyna-TD3, theory 64",
        "EBNN-TD3 (state slopes), theory 64",
        "MAGE-TD3, theory 64",
    ]


def test_an_unfinished_run_is_refused(tmp_path):
    write(tmp_path / "r", scores=(0.0, 0.5))
    with pytest.raises(ValueError, match="unfinished"):
        C.load([tmp_path])


def test_thresholds_relative_to_td3s_final_score_and_the_ratio_of_frames(tmp_path):
    for seed in range(3):
        write(tmp_path / f"td3/{seed}", seed=seed, scores=(0.0, 0.4, 0.8, 0.8))
        write(tmp_path / f"ebnn/{seed}", ebnn=True, seed=seed, scores=(0.4, 0.8, 1.0, 1.0))
    text = C.report(C.load([tmp_path]), tmp_path / "out", 0.5, reps=50, relative=True).read_text()
    # TD3's final 0.8: TD3 reaches it at 7500 frames, EBNN-TD3 at 5000 (ratio 0.67); half of it,
    # 0.4, at 5000 and at 2500 (the first evaluation)
    assert "| TD3 | 3 | 0.533 [0.533, 0.533] | 7500 [7500, 7500] | 5000 [5000, 5000] | 0.80 [0.80, 0.80] | 0 |" in text
    assert "- EBNN-TD3, theory 64: 0.67 [0.67, 0.67]" in text
    assert (tmp_path / "out" / "continuous.png").stat().st_size > 0
    with pytest.raises(ValueError, match="needs TD3's runs"):
        C.report({"x": C.load([tmp_path])["EBNN-TD3, theory 64"]}, tmp_path / "o2", 0.5, reps=50, relative=True)


def test_the_kept_setting_has_the_largest_mean_validation_score(tmp_path, capsys):
    for lr, scores in ((1e-4, (0.0, 0.2, 0.4, 0.4)), (1e-3, (0.2, 0.6, 0.8, 1.0))):
        for seed in (100, 101):
            write(tmp_path / f"tune/td3/lr_{lr}/{seed}", seed=seed, scores=scores, optim={"lr": lr})
    tuned, scores, best = C.kept(tmp_path / "tune/td3")
    assert tuned == ["optim.lr"] and best == (1e-3,) and scores[(1e-4,)] == [0.25, 0.25]
    C.main(["--kept", str(tmp_path / "tune/td3")])
    assert capsys.readouterr().out.strip() == "optim.lr=0.001"
    table = "\n".join(C.tuning_table(tmp_path / "tune"))
    assert "| 0.001 | 2 | 0.650 | yes |" in table and "| 0.0001 | 2 | 0.250 |  |" in table


def test_runs_that_differ_only_in_checkpointing_are_one_setting(tmp_path):
    # the point_mass study's tuning: runs begun before the recipe checkpointed lack its keys; as
    # settings they split lr 1e-3 into a one-seed group whose lucky seed was kept over the mean
    for seed in (100, 101, 102):
        ckpt = {} if seed == 100 else {"checkpoint": {"every": 2500, "resume": True}}
        lucky = (0.8, 0.9, 1.0, 1.0) if seed == 100 else (0.0, 0.0, 0.0, 0.0)
        write(tmp_path / f"lr_1e-3/{seed}", seed=seed, scores=lucky, optim={"lr": 1e-3}, **ckpt)
        write(tmp_path / f"lr_1e-4/{seed}", seed=seed, scores=(0.2, 0.4, 0.4, 0.4), optim={"lr": 1e-4},
              logger={"backend": "csv", "exp_name": f"run{seed}"}, **ckpt)  # fmt: skip
    tuned, scores, best = C.kept(tmp_path)
    assert tuned == ["optim.lr"] and best == (1e-4,)
    assert scores[(1e-3,)] == pytest.approx([0.925, 0.0, 0.0])


def test_settings_run_on_different_seeds_are_refused(tmp_path):
    write(tmp_path / "lr_1e-3/100", seed=100, optim={"lr": 1e-3})
    for seed in (100, 101):
        write(tmp_path / f"lr_1e-4/{seed}", seed=seed, optim={"lr": 1e-4})
    with pytest.raises(ValueError, match=r"different \(seed, theory\) pairs.*'optim.lr': 0.001\}: \[\(100, 64\)\]"):
        C.kept(tmp_path)


def test_a_run_that_never_scores_in_the_second_half_is_counted_stalled(tmp_path):
    write(tmp_path / "a", scores=(0.1, 0.0, 0.0, 0.0))
    write(tmp_path / "b", seed=1, scores=(0.0, 0.0, 0.0, 0.05))
    by = C.load([tmp_path])["TD3"]
    assert [C.stalled(r) for r in sorted(by, key=lambda r: r.seed)] == [True, False]
    assert "| 1 |" in C.report({"TD3": by}, tmp_path / "out", 0.8, reps=50).read_text().splitlines()[2]
    # point_mass scores returns (to 1,000): a run held below 1% of that never reached the target
    write(tmp_path / "c", seed=2, scores=(300.0, 2.0, 9.5, 0.1), env={"name": "point_mass"})
    write(tmp_path / "d", seed=3, scores=(0.0, 0.0, 0.0, 11.0), env={"name": "point_mass"})
    by = sorted(C.load([tmp_path / "c", tmp_path / "d"])["TD3"], key=lambda r: r.seed)
    assert [C.stalled(r) for r in by] == [True, False]
    with pytest.raises(ValueError, match="no best score known for the task 'cartpole'"):
        C.stalled(dataclasses.replace(by[0], learner="cartpole"))


def test_the_action_slopes_part_is_the_full_area_minus_the_ablations(tmp_path):
    for seed in range(2):
        write(tmp_path / f"full/{seed}", ebnn=True, seed=seed, scores=(0.4, 0.8, 1.0, 1.0))
        write(tmp_path / f"abl/{seed}", ebnn=True, seed=seed, scores=(0.0, 0.4, 0.8, 0.8))
        cfg = yaml.safe_load((tmp_path / f"abl/{seed}/.hydra/config.yaml").read_text())
        cfg["ebnn"]["action_slope_coef"] = 0
        (tmp_path / f"abl/{seed}/.hydra/config.yaml").write_text(yaml.safe_dump(cfg))
        write(tmp_path / f"td3/{seed}", seed=seed)
    write(tmp_path / "mage/0", scores=(0.0, 0.4, 0.8, 0.8), mage={"enabled": True})
    text = C.report(C.load([tmp_path]), tmp_path / "out", 0.8, reps=50).read_text()
    assert "- EBNN-TD3, theory 64 minus MAGE-TD3, theory 64: 0.300 [0.300, 0.300]" in text
    part = text.split("with them minus without")[1]
    assert "- EBNN-TD3, theory 64: 0.300 [0.300, 0.300]" in part  # 0.833 - 0.533, as in the first test


def test_the_cost_per_frame_is_read_from_each_runs_log_and_a_resume_counts_its_own_frames(tmp_path):
    for seed, tail in ((0, "after 10000 frames, 60 s"), (1, "after 10000 frames, 30 s (resumed at 5000 frames)")):
        write(tmp_path / f"td3/{seed}", seed=seed)
        (tmp_path / f"td3/{seed}.log").write_text(f"[torchrl] starting\nTD3 on navigation: score 1.000 {tail}\n")
    write(tmp_path / "ebnn/0", ebnn=True)  # no log: its method gets no cost line
    by = C.load([tmp_path])
    assert [C.ms_per_frame(r) for r in by["TD3"]] == [6.0, 6.0]  # 60 s / 10,000 and 30 s / 5,000 frames
    assert C.ms_per_frame(by["EBNN-TD3, theory 64"][0]) is None
    lines = C.cost_lines(by)
    assert "- TD3: 6.0 [6.0, 6.0]" in lines and not any(line.startswith("- EBNN") for line in lines)
    (tmp_path / "td3/1.log").write_text("killed part-way\n")
    killed = C.load([tmp_path])["TD3"][1]
    assert C.ms_per_frame(killed) is None and C.cost_lines({"TD3": [killed]}) == []


def test_a_run_that_reaches_the_threshold_and_falls_under_a_tenth_of_it_relapsed(tmp_path):
    write(tmp_path / "td3/0", scores=(0.0, 0.9, 0.5, 0.9))  # dipped, not under 0.08: held
    write(tmp_path / "td3/1", seed=1, scores=(0.0, 0.9, 0.05, 0.9))  # lost it once
    write(tmp_path / "td3/2", seed=2, scores=(0.0, 0.0, 0.0, 0.0))  # never reached it
    runs = sorted(C.load([tmp_path])["TD3"], key=lambda r: r.seed)
    assert [C.relapsed(r, 0.8) for r in runs] == [False, True, None]
    assert C.relapse_lines({"TD3": runs}, "0.8", 0.8)[-1] == "- TD3: 1 of 2"
