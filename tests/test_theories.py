"""The theories shipped with the package (recipes/shipped_theories/): the default settings' nine,
found by a fresh machine's first run instead of training, each what training from scratch gives
and what the committed Fig. 3c reports; shipped in a built wheel."""

from __future__ import annotations

import csv
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

from ebnn_rl.models import ActionModels
from envs.navigation import task_config
from envs.transitions import collect_transitions
from recipes.theories import SHIPPED, existing_theory, load_theory, theory_path, train_theories

ROOT = Path(__file__).resolve().parents[1]
IGNORED = shutil.ignore_patterns("results", "__pycache__", "*.egg-info")


def default(tmp_path):
    """The main job's theory settings and task, with an empty cache in ``tmp_path``."""
    with initialize_config_dir(config_dir=str(ROOT / "recipes" / "config"), version_base="1.3"):
        cfg = compose("train", overrides=[f"theory.dir={tmp_path / 'cache'}", "run_dir=."])
    return cfg.theory, OmegaConf.to_container(cfg.task)


def test_every_default_theory_ships_and_a_fresh_cache_loads_it_untrained(tmp_path, capsys):
    theory_cfg, task = default(tmp_path)
    committed = {int(r["examples_per_action"]): r for r in csv.DictReader(open(ROOT / "recipes/results/fig3c.csv"))}
    for size in theory_cfg.sizes:
        path = theory_path(theory_cfg, size, task)
        assert existing_theory(path) == SHIPPED / path.parent.name / path.name, f"theory {size} is not shipped"
        models = load_theory(theory_cfg, size, task)
        meta = models.metadata
        assert meta["task"] == task_config(**task) and meta["examples_per_action"] == size
        assert meta["seed"] == theory_cfg.seed
        row = committed[size]  # the committed Fig. 3c is these theories' own
        assert (float(row["prior"]), float(row["state_error"])) == (meta["prior"], meta["held_out_state_error"])
        assert float(row["reward_error"]) == meta["held_out_reward_error"]
    assert not (tmp_path / "cache").exists() and "training" not in capsys.readouterr().out  # nothing trained
    assert {p.parent.name for p in SHIPPED.glob("*/*.pt")} == {path.parent.name}, "only the default settings ship"
    assert len(list(SHIPPED.glob("*/*.pt"))) == len(theory_cfg.sizes)


@pytest.mark.slow
def test_a_shipped_theory_is_what_training_from_scratch_gives(tmp_path):
    theory_cfg, task = default(tmp_path)
    size = theory_cfg.sizes[0]  # the cheapest: the same code path as every size
    (row,) = train_theories(theory_cfg, task, [size], overwrite=True)
    fresh = ActionModels.load(row["path"])
    shipped = ActionModels.load(SHIPPED / Path(row["path"]).parent.name / f"theory_{size}.pt")
    assert fresh.metadata["prior"] == shipped.metadata["prior"]
    probe = collect_transitions(200, seed=7, stream="held_out")
    for a, b in zip(fresh(probe["observation"], probe["action"]), shipped(probe["observation"], probe["action"])):
        torch.testing.assert_close(a, b, atol=1e-5, rtol=1e-4)  # bit-equal on one machine; other CPUs round apart


def test_the_first_run_of_other_settings_says_it_is_training(tmp_path, capsys):
    theory_cfg, task = default(tmp_path)
    theory_cfg.steps, theory_cfg.selection_steps, theory_cfg.held_out_per_action = 20, 10, 20
    load_theory(theory_cfg, 5, task)
    assert f"training the domain theory of 5 examples per action (once; cached at {tmp_path}" in capsys.readouterr().out
    assert theory_path(theory_cfg, 5, task).exists()


@pytest.mark.slow
def test_a_built_wheel_holds_the_shipped_theories(tmp_path):
    source = tmp_path / "source"  # a copy: building in place would leave build/ in the checkout
    source.mkdir()
    for name in ("pyproject.toml", "README.md", "ebnn_rl", "envs", "recipes"):
        copy = shutil.copytree if (ROOT / name).is_dir() else shutil.copy
        copy(ROOT / name, source / name, **({"ignore": IGNORED} if (ROOT / name).is_dir() else {}))
    out = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q", "-w",
                          str(tmp_path), str(source)], capture_output=True, text=True, timeout=300)  # fmt: skip
    assert out.returncode == 0, out.stderr[-2000:]
    (wheel,) = tmp_path.glob("ebnn_rl-*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    shipped = {p.relative_to(ROOT).as_posix() for p in SHIPPED.glob("*/*.pt")}
    assert shipped and shipped <= names
