"""The real-valued-action runs' report: methods told apart by their config, areas and frames to a
threshold per run, unfinished runs refused."""

from __future__ import annotations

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
    assert "| TD3 | 3 | 0.533 [0.533, 0.533] | 7500 [7500, 7500] |" in text
    assert "- EBNN-TD3, theory 64: 0.300 [0.300, 0.300]" in text
    assert (tmp_path / "out" / "continuous_curves.csv").read_text().count("\n") == 1 + 6 * 4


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
