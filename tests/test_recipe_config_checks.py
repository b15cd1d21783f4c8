"""The TorchRL-shaped recipes' configs, checked whole through the training recipe's checker before
anything is built or written: each bad setting refused with its key, the value and what is
allowed; every method and task's defaults pass. In process (Hydra's compose), and once through
the recipe's own entry point."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir

from recipes.run.checks import ACTIVATION_NAMES, check_dqn_config, check_td3_config

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "recipes" / "config"


def td3(*overrides):
    with initialize_config_dir(config_dir=str(CONFIG / "td3"), version_base="1.3"):
        return compose("td3_ebnn", overrides=list(overrides))


def dqn(*overrides):
    with initialize_config_dir(config_dir=str(CONFIG), version_base="1.3"):
        return compose("dqn_ebnn", overrides=list(overrides))


@pytest.mark.parametrize("task", ["navigation", "point_mass"])
@pytest.mark.parametrize("method", ["td3", "ebnn", "ebnn_weak", "ebnn_state_slopes", "dyna", "mage"])
def test_every_reported_td3_condition_passes(task, method):
    check_td3_config(td3(f"task={task}", f"method={method}"))


def test_the_dqn_defaults_pass():
    check_dqn_config(dqn())
    check_dqn_config(dqn("buffer.sampler=slice", "ebnn.enabled=false"))


@pytest.mark.parametrize(
    "override, message",
    [
        ("optim.batch_size=0", "optim.batch_size must be an integer >= 1, got 0"),
        ("optim.gamma=1.5", "optim.gamma must be a finite number in [0, 1], got 1.5"),
        ("optim.lr=0", "optim.lr must be a finite number > 0, got 0"),
        ("optim.lr=nan", "optim.lr must be a finite number > 0, got nan"),
        ("exploration.sigma=-1", "exploration.sigma must be a finite number >= 0, got -1"),
        ("logger.eval_episodes=0", "logger.eval_episodes must be an integer >= 1, got 0"),
        ("collector.frames_per_batch=0", "collector.frames_per_batch must be an integer >= 1, got 0"),
        ("optim.utd_ratio=0", "optim.utd_ratio must be a finite number > 0, got 0"),
        ("optim.policy_update_delay=0", "optim.policy_update_delay must be an integer >= 1, got 0"),
        ("network.activation=gelu", "network.activation must be one of ('tanh', 'relu'), got 'gelu'"),
        ("network.hidden_sizes=[]", "network.hidden_sizes must be a non-empty list of positive integers"),
        ("dyna.real_fraction=1.5", "dyna.real_fraction must be a finite number in (0, 1], got 1.5"),
        ("ebnn.slope_coef=inf", "ebnn.slope_coef must be a finite number >= 0, got inf"),
        ("ebnn.action_slope_coef=-1", "ebnn.action_slope_coef must be a finite number >= 0, got -1"),
        ("ebnn.weighting=lob*", "ebnn.weighting must be one of ('lob', 'uniform', 'none')"),
        ("ebnn.max_prediction_error=0", "ebnn.max_prediction_error must be a finite number > 0"),
        ("env.name=cartpole", "env.name must be one of ('navigation', 'point_mass'), got 'cartpole'"),
        ("env.frame_skip=4", "env.frame_skip must be 1 on navigation"),
        ("logger.backend=stdout", "logger.backend must be one of"),
        ("logger.eval_starts=train", "logger.eval_starts must be one of ('test', 'validation')"),
        ("logger.eval_iter=20000", "logger.eval_iter (20000) must be at most collector.total_frames (10000)"),
        ("checkpoint.every=-5", "checkpoint.every must be an integer >= 0, got -5"),
        ("mage.enabled=true", "enable at most one, got ['ebnn', 'mage']"),
        ("seed=-1", "seed must be an integer >= 0, got -1"),
    ],
)
def test_a_bad_td3_setting_is_refused_naming_its_key(override, message):
    with pytest.raises(ValueError, match="bad td3_ebnn config") as error:
        check_td3_config(td3(override))
    assert message in str(error.value)


def test_every_td3_problem_is_reported_at_once():
    with pytest.raises(ValueError) as error:
        check_td3_config(td3("optim.batch_size=0", "optim.gamma=2", "exploration.sigma=-1"))
    assert str(error.value).count("\n") == 3


@pytest.mark.parametrize(
    "override, message",
    [
        ("loss.gamma=1.5", "loss.gamma must be a finite number in [0, 1], got 1.5"),
        ("loss.lmbda=-0.1", "loss.lmbda must be a finite number in [0, 1], got -0.1"),
        ("buffer.batch_size=0", "buffer.batch_size must be an integer >= 1, got 0"),
        ("buffer.sampler=prioritised", "buffer.sampler must be one of ('random', 'slice')"),
        ("loss.num_updates=0", "loss.num_updates must be an integer >= 1, got 0"),
        ("collector.frames_per_batch=0", "collector.frames_per_batch must be an integer >= 1, got 0"),
        ("collector.eps_start=2", "collector.eps_start must be a finite number in [0, 1], got 2"),
        ("logger.num_test_episodes=0", "logger.num_test_episodes must be an integer in [1, 100], got 0"),
        ("logger.num_test_episodes=500", "logger.num_test_episodes must be an integer in [1, 100], got 500"),
        ("ebnn.slope_coef=-1", "ebnn.slope_coef must be a finite number >= 0, got -1"),
        ("ebnn.weighting=all", "ebnn.weighting must be one of"),
        ("optim.lr=-1", "optim.lr must be a finite number > 0, got -1"),
        ("buffer.batch_size=100", "buffer.batch_size (100) must be a multiple of buffer.slice_len (8)"),
        ("logger.test_interval=5000", "logger.test_interval (5000) must be at most collector.total_frames (3000)"),
        ("explain.max_prediction_error=-1", "explain.max_prediction_error must be a finite number > 0"),
    ],
)
def test_a_bad_dqn_setting_is_refused_naming_its_key(override, message):
    overrides = [override, "buffer.sampler=slice"] if "slice_len" in message else [override]
    with pytest.raises(ValueError, match="bad dqn_ebnn config") as error:
        check_dqn_config(dqn(*overrides))
    assert message in str(error.value)


@pytest.mark.parametrize("value, shown", [("0", "0"), ("1.5", "1.5"), ("two", "'two'"), ("true", "True")])
def test_every_recipe_refuses_bad_threads(value, shown):
    from recipes.run.checks import check_config

    with initialize_config_dir(config_dir=str(CONFIG), version_base="1.3"):
        train = compose("train", overrides=[f"threads={value}", "run_dir=."])
    for check, cfg in ((check_config, train), (check_td3_config, td3(f"threads={value}")),
                       (check_dqn_config, dqn(f"threads={value}"))):  # fmt: skip
        with pytest.raises(ValueError) as error:
            check(cfg)
        assert f"threads must be an integer >= 1, got {shown}" in str(error.value)


def test_threads_null_keeps_torchs_own_and_an_integer_sets_it():
    import torch

    from recipes.run.threads import use_threads

    before = torch.get_num_threads()
    try:
        assert use_threads(None) == before
        assert use_threads(1) == 1 == torch.get_num_threads()
    finally:
        torch.set_num_threads(before)


def test_the_checkers_activation_names_are_the_recipes():
    from recipes.td3_ebnn import ACTIVATIONS

    assert set(ACTIVATION_NAMES) == set(ACTIVATIONS)


@pytest.mark.parametrize("script", ["td3_ebnn.py", "dqn_ebnn.py"])
def test_the_recipe_refuses_before_writing_anything(tmp_path, script):
    bad = "optim.batch_size=0" if script == "td3_ebnn.py" else "loss.gamma=1.5"
    out = subprocess.run([sys.executable, str(ROOT / "recipes" / script), bad, f"hydra.run.dir={tmp_path / 'run'}"],
                         env=dict(os.environ, MUJOCO_GL="disable"), cwd=ROOT, capture_output=True, text=True,
                         timeout=120)  # fmt: skip
    assert out.returncode != 0 and bad.split("=")[0] in out.stderr
    assert not any((tmp_path / "run").glob("*/scalars")), "nothing logged"


def test_a_resumed_runs_log_keeps_the_line_endings_it_was_written_with(tmp_path):
    from recipes.td3_ebnn import truncate_logs

    log = tmp_path / "scalars" / "eval" / "score.csv"
    log.parent.mkdir(parents=True)
    log.write_bytes(b"100,0.5\n200,0.7\n300,0.9\n")  # TorchRL's CSV logger writes "\n"
    truncate_logs(tmp_path, 200)
    assert log.read_bytes() == b"100,0.5\n200,0.7\n"  # main: csv.writer rewrote them with "\r\n"
    crlf = tmp_path / "scalars" / "train" / "q_loss.csv"
    crlf.parent.mkdir(parents=True)
    crlf.write_bytes(b"100,1.0\r\n300,2.0\r\n")
    truncate_logs(tmp_path, 250)
    assert crlf.read_bytes() == b"100,1.0\r\n"


@pytest.mark.parametrize("cache", [None, "/somewhere/cache"])
def test_continuous_theories_default_dir_is_where_the_td3_recipe_looks(cache, monkeypatch):
    from recipes.continuous_theories import default_dir

    if cache is None:
        monkeypatch.delenv("EBNN_CACHE", raising=False)
    else:
        monkeypatch.setenv("EBNN_CACHE", cache)
    assert default_dir() == Path(td3().ebnn.theory_dir)
