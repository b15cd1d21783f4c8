"""What a user runs is what was measured: every committed tuning table's kept setting is the
default of the condition it tuned, as a user composes it (``python recipes/train.py learner=mlp``,
``python recipes/td3_ebnn.py task=point_mass method=ebnn``); and the tuning steps write what they
keep into those files, comments and all."""

from __future__ import annotations

import shutil
import subprocess
import sys

import pytest
import yaml
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

from recipes.studies import tuning

TABLES = tuning.committed_tables()


def composed(folder, name, overrides):
    with initialize_config_dir(config_dir=str(folder), version_base="1.3"):
        return compose(name, overrides=overrides)


def test_every_study_with_tuning_tables_is_read():
    reports = {t.report.relative_to(tuning.ROOT).as_posix() for t, _ in TABLES}
    assert reports == {p.relative_to(tuning.ROOT).as_posix() for p in tuning.REPORTS}
    # Fig. 4's four steps, the planners' and the gated learner's six, four methods on each continuous task
    assert len(TABLES) >= 4 + 6 + 8


@pytest.mark.parametrize(
    "table, condition", TABLES, ids=[f"{t.report.parent.name}/{t.caption[:60]}" for t, _ in TABLES]
)
def test_the_kept_setting_is_the_default_of_the_condition_it_tuned(table, condition):
    folder, name, overrides = condition
    cfg = composed(folder, name, overrides)
    for key, kept in table.kept.items():
        default = OmegaConf.select(cfg, key)
        assert default == kept, (
            f"{table.report.name} ({table.caption}) kept {key}={kept}, but `{name} {' '.join(overrides)}` "
            f"defaults to {default}"
        )


def test_the_gated_learner_inherits_the_planners_settings():
    dyna, look, gated = (
        composed(tuning.CONFIG, "train", [f"planner={p}"]).planner for p in ("dyna", "lookahead", "gated")
    )
    assert (gated.rollouts, gated.horizon, gated.dyna_terminal_reward) == (
        dyna.rollouts,
        dyna.horizon,
        dyna.terminal_reward,
    )
    assert (gated.depth, gated.terminal_reward) == (look.depth, look.terminal_reward)


def test_the_dqn_recipe_uses_the_neural_qs_tuned_slope_coef():
    dqn = composed(tuning.CONFIG, "dqn_ebnn", [])
    mlp = composed(tuning.CONFIG, "train", ["learner=mlp"])
    assert dqn.ebnn.slope_coef == mlp.learner.slope_coef


def test_set_value_changes_one_value_and_keeps_the_comments(tmp_path):
    path = tmp_path / "c.yaml"
    path.write_text("# head\nname: x\nouter:\n  rate: 0.1      # why\n  other: 2\nlast: 1\n")
    assert tuning.set_value(path, "outer.rate", 0.3)
    assert path.read_text() == "# head\nname: x\nouter:\n  rate: 0.3      # why\n  other: 2\nlast: 1\n"
    assert not tuning.set_value(path, "outer.rate", 0.3)  # unchanged: nothing written
    tuning.set_value(path, "outer.inner.deep", "bias")  # missing: appended under its parent
    tuning.set_value(path, "fresh", 5)
    assert yaml.safe_load(path.read_text()) == {
        "name": "x", "outer": {"rate": 0.3, "other": 2, "inner": {"deep": "bias"}}, "last": 1, "fresh": 5,
    }  # fmt: skip


def test_a_tuning_step_writes_what_it_keeps_into_the_group_file(tmp_path):
    from _runs import ramp, write_run

    config = tmp_path / "config"
    shutil.copytree(tuning.CONFIG, config)
    sweep = tmp_path / "tune"
    for k, reach in ((9, 80), (40, 30)):  # 40 reaches success sooner: kept
        for seed in (100, 101):
            folder = sweep / f"k{k}" / str(seed)
            write_run(folder, weighting="none", seed=seed, success=ramp(reach))
            cfg = yaml.safe_load((folder / ".hydra" / "config.yaml").read_text())
            cfg["learner"]["inductive_neighbours"] = k
            (folder / ".hydra" / "config.yaml").write_text(yaml.safe_dump(cfg))
            choices = {"learner": "local_quadratic", "planner": "none", "explain": "default"}
            (folder / ".hydra" / "hydra.yaml").write_text(yaml.safe_dump({"hydra": {"runtime": {"choices": choices}}}))
    out = subprocess.run([sys.executable, "recipes/studies/tuned.py", "--write", "--config", str(config), str(sweep)],
                         capture_output=True, text=True, cwd=tuning.ROOT)  # fmt: skip
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip().splitlines()[-1] == "learner.inductive_neighbours=40"
    written = (config / "learner" / "local_quadratic.yaml").read_text()
    assert "inductive_neighbours: 40" in written and written.startswith("# The paper's instance-based Q")
    assert composed(config, "train", []).learner.inductive_neighbours == 40  # what the next step composes
    assert (tuning.CONFIG / "learner" / "local_quadratic.yaml").read_text() != written  # the recipes' own untouched


@pytest.mark.parametrize(
    "sweep, tuned",
    [
        ("tune_gated", {"planner.trust_error", "planner.full_trust_error"}),
        ("tune_gated_terminal", {"planner.terminal_trust_error", "planner.terminal_full_trust_error"}),
        ("tune_gated_prior", {"planner.prior_trust"}),
        ("tune_gated_measure", {"planner.trust_measure"}),
        ("tune_dyna", {"planner.rollouts", "planner.horizon"}),
        ("tune_lookahead", {"planner.depth", "planner.terminal_reward"}),
    ],
)
def test_a_tuning_step_sweeps_its_own_grid_only(sweep, tuned):
    """A later step composes the earlier steps' kept values from the config files: it must not
    sweep their grids again (main: the gate's second step inherited the first step's grid)."""
    with initialize_config_dir(config_dir=str(tuning.CONFIG), version_base="1.3"):
        cfg = compose("train", overrides=[f"+sweep={sweep}"], return_hydra_config=True)
    assert set(cfg.hydra.sweeper.params) == tuned | {"theory_size", "seed"}
    subdir = OmegaConf.to_container(cfg.hydra.sweep, resolve=False)["subdir"]
    assert all(f"${{{key}}}" in subdir for key in tuned), subdir  # a run's folder names every setting its step varies
