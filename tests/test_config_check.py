"""The training config's check: every key family refused with its name and allowed range, in process."""

from __future__ import annotations

from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir

from recipes.run.checks import check_config

CONFIG = Path(__file__).resolve().parents[1] / "recipes" / "config"


def config(*overrides, tmp_path=None):
    with initialize_config_dir(config_dir=str(CONFIG), version_base="1.3"):
        return compose("train", overrides=[*overrides, f"theory.dir={tmp_path}"])


def test_the_default_config_passes(tmp_path):
    check_config(config(tmp_path=tmp_path))
    check_config(config("learner=mlp", tmp_path=tmp_path))
    check_config(config("planner=dyna", tmp_path=tmp_path))
    check_config(config("planner=lookahead", tmp_path=tmp_path))
    check_config(config("planner=gated", tmp_path=tmp_path))
    check_config(config("planner=gated", "planner.terminal_trust_error=1.0", tmp_path=tmp_path))


@pytest.mark.parametrize(
    "override, message",
    [
        ("seed=-1", "seed must be an integer >= 0, got -1"),
        ("episodes=0", "episodes must be an integer >= 1, got 0"),
        ("episodes=2.5", "episodes must be an integer >= 1, got 2.5"),
        ("theory_size=0", "theory_size must be an integer >= 1"),
        ("weighting=lob*", "weighting must be one of ('lob', 'uniform', 'none')"),
        ("gamma=1.2", "gamma must be a finite number in [0, 1], got 1.2"),
        ("lmbda=1.5", "lmbda must be a finite number in [0, 1], got 1.5"),
        ("checkpoint_every=0", "checkpoint_every must be an integer >= 1"),
        ("progress=maybe", "progress must be true or false"),
        ("learner.name=transformer", "learner.name must be one of ('local_quadratic', 'mlp')"),
        ("learner.neighbours=0", "learner.neighbours must be an integer >= 1"),
        ("learner.cache_size=-1", "learner.cache_size must be an integer >= 0, got -1"),
        ("learner.inductive_neighbours=2", "learner.inductive_neighbours must be an integer >= 3"),
        ("learner.ridge=0", "learner.ridge must be a finite number > 0"),
        ("learner.feature_scale=[1,1,1]", "learner.feature_scale must be a list of 4 positive numbers"),
        ("exploration.eps_init=1.5", "exploration.eps_init must be a finite number in [0, 1], got 1.5"),
        ("exploration.eps_end=-0.1", "exploration.eps_end must be a finite number in [0, 1]"),
        ("exploration.annealing_episodes=0", "exploration.annealing_episodes must be an integer >= 1"),
        ("replay.capacity=0", "replay.capacity must be an integer >= 1, got 0"),
        ("replay.capacity=20", "replay.capacity must hold every step of the run (episodes x task.step_limit = 60 x 50"),
        ("replay.sweeps=0", "replay.sweeps must be an integer >= 1"),
        ("evaluation.test_starts=0", "evaluation.test_starts must be an integer >= 1, got 0"),
        ("evaluation.eval_every=0", "evaluation.eval_every must be an integer >= 1"),
        ("evaluation.split=train", "evaluation.split must be one of ('test', 'validation')"),
        ("explain.max_prediction_error=0", "explain.max_prediction_error must be a finite number > 0"),
        ("explain.state_scale=[1,1,1,-1]", "explain.state_scale must be a list of 4 positive numbers"),
        ("logging.explanation_every=0", "logging.explanation_every must be an integer >= 1"),
        ("theory.steps=0", "theory.steps must be an integer >= 1"),
        ("theory.lr=-1", "theory.lr must be a finite number > 0"),
        ("theory.priors=[0.1,-1]", "theory.priors must be a non-empty list of non-negative numbers"),
        ("theory.folds=1", "theory.folds must be an integer >= 2"),
        ("planner=lookahead planner.depth=-1", "planner.depth must be an integer >= 0"),
        ("planner=dyna planner.rollouts=0", "planner.rollouts must be an integer >= 1"),
        ("planner=gated planner.trust_error=0.05", "planner.trust_error must be a finite number > 0.05, got 0.05"),
        ("planner=gated planner.trust_neighbours=0", "planner.trust_neighbours must be an integer >= 1"),
        ("planner=gated planner.prior_trust=1.5", "planner.prior_trust must be a finite number in [0, 1], got 1.5"),
        ("planner=gated planner.trust_measure=variance", "planner.trust_measure must be one of ('error', 'bias')"),
        (
            "planner=gated planner.terminal_trust_error=0.4 planner.terminal_full_trust_error=0.5",
            "planner.terminal_trust_error must be a finite number > 0.5, got 0.4",
        ),
        ("planner=gated planner.dyna_terminal_reward=0", "planner.dyna_terminal_reward must be a finite number > 0"),
        ("planner=gated replay.capacity=3000", "episodes x (task.step_limit + 64 imagined)"),
        ("planner=dyna replay.capacity=3000", "episodes x (task.step_limit + 64 imagined) = 60 x 114 = 6840"),
        ("+task.step_limit=0", "task: step_limit must be a positive integer"),
        ("+task.colour=red", "task: unknown navigation task arguments: ['colour']"),
        ("learner=mlp learner.lr=0", "learner.lr must be a finite number > 0"),
        ("learner=mlp learner.tau=0", "learner.tau must be a finite number in (0, 1]"),
        ("learner=mlp learner.act_with=best", "learner.act_with must be one of ('online', 'target')"),
        ("learner=mlp learner.slope_coef=-1", "learner.slope_coef must be a finite number >= 0"),
        ("learner=mlp learner.updates_per_sweep=0", "learner.updates_per_sweep must be an integer >= 1"),
    ],
)
def test_each_bad_setting_is_named_with_its_allowed_range(tmp_path, override, message):
    with pytest.raises(ValueError, match="bad training config") as error:
        check_config(config(*override.split(" "), tmp_path=tmp_path))
    assert message in str(error.value)


def test_every_problem_is_reported_at_once(tmp_path):
    with pytest.raises(ValueError) as error:
        check_config(config("gamma=2", "replay.capacity=0", "evaluation.test_starts=0", tmp_path=tmp_path))
    assert str(error.value).count("\n  ") == 3


def test_each_learners_defaults_are_what_the_fig4_tuning_kept(tmp_path):
    # main: learner/mlp.yaml kept slope_coef 1.0 where the tuning kept 0.1; the Fig. 4 study passed
    # 0.1 on its command line, so every other recipe (the model-based study's neural EBNN and gated
    # runs, a user's `learner=mlp`) ran an untuned EBNN silently
    import re

    from omegaconf import OmegaConf

    summary = (CONFIG.parents[1] / "recipes" / "results" / "summary.md").read_text()
    sections = re.findall(r"^### (\w+), weighting=\w+: ([^(]+) \(.*?\n\n\|.*?\n\|.*?\n((?:\|.*\n)+)", summary, re.M)
    assert len(sections) == 4  # e_max; the inductive neighbours and ridge; the neural slope weight; its lr
    for learner, keys, rows in sections:
        (kept,) = [row for row in rows.splitlines() if row.rstrip().endswith("| yes |")]
        values = [cell.strip() for cell in kept.strip("|").split("|")]
        cfg = config(f"learner={learner}", tmp_path=tmp_path)
        for key, value in zip(keys.split(", "), values):
            assert float(OmegaConf.select(cfg, key)) == float(value), f"{learner}: {key} is not the kept {value}"
