"""The training config, checked whole before a run writes anything.

Every problem is reported at once, each naming its config key, what is allowed and what was
given; :func:`check_config` raises one ``ValueError`` listing them all.
"""

from __future__ import annotations

import math
import os
from pathlib import Path

from omegaconf import DictConfig, OmegaConf

from ebnn_rl.gating import MEASURES
from ebnn_rl.transforms import WEIGHTINGS
from envs import navigation
from envs.navigation import OBS_DIM
from recipes.run.learners import LEARNERS
from recipes.theories import theory_path

SPLITS = ("test", "validation")
PLANNERS = ("none", "dyna", "lookahead", "gated")


class _Checker:
    def __init__(self, cfg: DictConfig):
        self.cfg, self.problems = cfg, []

    def get(self, key: str):
        return OmegaConf.select(self.cfg, key, default=None, throw_on_missing=False)

    def fail(self, key: str, allowed: str, value) -> None:
        self.problems.append(f"{key} must be {allowed}, got {value!r}")

    def integer(self, key: str, low: int | None = None, high: int | None = None) -> int | None:
        value = self.get(key)
        ok = isinstance(value, int) and not isinstance(value, bool)
        ok = ok and (low is None or value >= low) and (high is None or value <= high)
        if not ok:
            self.fail(key, _range("an integer", low, high), value)
            return None
        return value

    def number(self, key: str, low: float | None = None, high: float | None = None, *, open_low=False) -> None:
        value = self.get(key)
        ok = isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)
        ok = ok and (low is None or (value > low if open_low else value >= low)) and (high is None or value <= high)
        if not ok:
            self.fail(key, _range("a finite number", low, high, open_low), value)

    def choice(self, key: str, allowed) -> None:
        if self.get(key) not in allowed:
            self.fail(key, f"one of {tuple(allowed)}", self.get(key))

    def boolean(self, key: str) -> None:
        if not isinstance(self.get(key), bool):
            self.fail(key, "true or false", self.get(key))

    def positive_vector(self, key: str, size: int) -> None:
        value = self.get(key)
        value = OmegaConf.to_container(value) if OmegaConf.is_config(value) else value
        ok = isinstance(value, list) and len(value) == size
        ok = ok and all(isinstance(v, int | float) and math.isfinite(v) and v > 0 for v in value)
        if not ok:
            self.fail(key, f"a list of {size} positive numbers", value)


def _check_threads(c: _Checker) -> None:
    if c.get("threads") is not None:
        c.integer("threads", 1)


def check_sweep_dir() -> None:
    """A Ray sweep's directory is absolute: each job resolves ``hydra.sweep.dir`` in its Ray
    worker's own folder, so a relative one would scatter the runs over the workers' folders
    (and none where the study's report looks). Nothing to check outside a Hydra sweep."""
    from hydra.core.hydra_config import HydraConfig
    from hydra.types import RunMode

    if not HydraConfig.initialized() or HydraConfig.get().mode != RunMode.MULTIRUN:
        return
    hydra_cfg = HydraConfig.get()
    launcher = str(OmegaConf.select(hydra_cfg, "launcher._target_", default=""))
    if "ray_launcher" in launcher and not Path(hydra_cfg.sweep.dir).is_absolute():
        raise ValueError(
            f"hydra.sweep.dir must be an absolute path on storage every node shares under the Ray launcher, "
            f"got {hydra_cfg.sweep.dir!r}: each job would resolve it in its worker's own folder"
        )


def _range(kind: str, low, high, open_low: bool = False) -> str:
    if low is not None and high is not None:
        return f"{kind} in {'(' if open_low else '['}{low}, {high}]"
    if low is not None:
        return f"{kind} {'>' if open_low else '>='} {low}"
    return kind


def check_config(cfg: DictConfig) -> None:
    """Fails fast, before any training or writing, on a config that cannot run correctly."""
    c = _Checker(cfg)
    c.integer("seed", 0)
    _check_threads(c)
    episodes = c.integer("episodes", 1)
    c.integer("theory_size", 1)
    c.choice("weighting", WEIGHTINGS)
    c.number("gamma", 0, 1)
    c.number("lmbda", 0, 1)
    c.integer("checkpoint_every", 1)
    for key in ("resume", "progress", "logging.rerun"):
        c.boolean(key)
    c.integer("logging.explanation_every", 1)
    _check_learner(c)
    c.number("exploration.eps_init", 0, 1)
    c.number("exploration.eps_end", 0, 1)
    c.integer("exploration.annealing_episodes", 1)
    c.integer("replay.sweeps", 1)
    capacity = c.integer("replay.capacity", 1)
    c.integer("evaluation.eval_every", 1)
    c.integer("evaluation.test_starts", 1)
    c.integer("evaluation.test_seed", 0)
    c.choice("evaluation.split", SPLITS)
    c.number("explain.max_prediction_error", 0, open_low=True)
    c.number("explain.reward_scale", 0, open_low=True)
    c.positive_vector("explain.state_scale", OBS_DIM)
    _check_theory(c)
    _check_refinement(c)
    imagined = _check_planner(c)
    task = OmegaConf.to_container(cfg.task)
    try:
        step_limit = navigation.task_config(**task)["step_limit"]
        navigation.reach(**task)  # every task argument's own check
    except (TypeError, ValueError) as error:
        c.problems.append(f"task: {error}")
        step_limit = None
    trained_on = c.get("theory.task")
    if trained_on is not None:
        trained_on = OmegaConf.to_container(trained_on) if OmegaConf.is_config(trained_on) else trained_on
        if not isinstance(trained_on, dict):
            c.fail("theory.task", "null or a mapping of task arguments", trained_on)
            trained_on = task
        try:
            navigation.reach(**trained_on)
        except (TypeError, ValueError) as error:
            c.problems.append(f"theory.task (the task the theory was trained on): {error}")
    else:
        trained_on = task
    if None not in (capacity, episodes, step_limit, imagined) and capacity < episodes * (step_limit + imagined):
        per_episode = f"(task.step_limit + {imagined} imagined)" if imagined else "task.step_limit"
        c.problems.append(
            f"replay.capacity must hold every step of the run (episodes x {per_episode} = {episodes} x "
            f"{step_limit + imagined} = {episodes * (step_limit + imagined)}), got {capacity}: replay re-targets "
            "every stored episode, so a storage that wraps around would drop episodes mid-run"
        )
    if c.problems:
        raise ValueError("bad training config:\n  " + "\n  ".join(c.problems))
    path = theory_path(cfg.theory, cfg.theory_size, trained_on)
    if not path.exists() and not _writable(path.parent):
        raise ValueError(f"domain theory {path} is missing and cannot be made there (not writable)")


def _check_learner(c: _Checker) -> None:
    c.choice("learner.name", LEARNERS)
    if c.get("learner.curvature_coef") is not None:
        c.number("learner.curvature_coef", 0)
        coef = c.get("learner.curvature_coef")
        if isinstance(coef, int | float) and coef > 0 and c.get("weighting") == "none":
            c.fail("learner.curvature_coef", "0 with weighting=none (curvature comes from the explanation)", coef)
    if c.get("learner.name") == "local_quadratic":
        near = c.integer("learner.neighbours", 1)
        c.integer("learner.inductive_neighbours", near or 1)
        c.number("learner.ridge", 0, open_low=True)
        c.number("learner.epsilon", 0, open_low=True)
        c.positive_vector("learner.feature_scale", OBS_DIM)
        if c.get("learner.cache_size") is not None:
            c.integer("learner.cache_size", 0)
        c.boolean("learner.bounded")
    elif c.get("learner.name") == "mlp":
        for key in ("hidden", "updates_per_sweep", "slices", "slice_len"):
            c.integer(f"learner.{key}", 1)
        c.number("learner.lr", 0, open_low=True)
        c.number("learner.slope_coef", 0)
        c.number("learner.tau", 0, 1, open_low=True)
        c.choice("learner.act_with", ("online", "target"))


def _check_planner(c: _Checker) -> int | None:
    """The planner's settings; returns the most imagined steps per episode (``None`` if unknown)."""
    c.choice("planner.name", PLANNERS)
    name = c.get("planner.name")
    if name in ("lookahead", "gated"):
        c.integer("planner.depth", 0)
        c.number("planner.terminal_reward", 0, open_low=True)
    if name == "gated":
        c.number("planner.dyna_terminal_reward", 0, open_low=True)
        c.integer("planner.trust_neighbours", 1)
        c.number("planner.prior_trust", 0, 1)
        c.choice("planner.trust_measure", MEASURES)
        c.positive_vector("planner.trust_scale", OBS_DIM)
        c.number("planner.full_trust_error", 0)
        full = c.get("planner.full_trust_error")
        c.number("planner.trust_error", full if isinstance(full, int | float) else 0, open_low=True)
        if c.get("planner.terminal_trust_error") is not None:
            c.number("planner.terminal_full_trust_error", 0)
            low = c.get("planner.terminal_full_trust_error")
            c.number("planner.terminal_trust_error", low if isinstance(low, int | float) else 0, open_low=True)
    if name in ("dyna", "gated"):
        rollouts, horizon = c.integer("planner.rollouts", 1), c.integer("planner.horizon", 1)
        if name == "dyna":
            c.number("planner.terminal_reward", 0, open_low=True)
        return None if None in (rollouts, horizon) else rollouts * horizon
    return 0


def _check_refinement(c: _Checker) -> None:
    c.choice("refinement.name", ("none", "online"))
    if c.get("refinement.name") == "online":
        c.integer("refinement.steps", 1)
        c.integer("refinement.batch_size", 1)
        c.number("refinement.lr", 0, open_low=True)


def _check_theory(c: _Checker) -> None:
    for key in ("hidden", "steps", "batch_size", "held_out_per_action", "selection_steps", "selection_batch_size"):
        c.integer(f"theory.{key}", 1)
    c.integer("theory.folds", 2)
    c.integer("theory.seed", 0)
    c.number("theory.lr", 0, open_low=True)
    priors = c.get("theory.priors")
    priors = OmegaConf.to_container(priors) if OmegaConf.is_config(priors) else priors
    if not (isinstance(priors, list) and priors and all(_finite(p) and p >= 0 for p in priors)):
        c.fail("theory.priors", "a non-empty list of non-negative numbers", priors)


def _finite(value) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)


def _writable(folder: Path) -> bool:
    while not folder.exists():
        folder = folder.parent
    return folder.is_dir() and os.access(folder, os.W_OK)


# ---------------------------------------------------------------------------- the TorchRL-shaped recipes

LOGGERS = ("csv", "tensorboard", "wandb", "mlflow", None)
TD3_TASKS = ("navigation", "point_mass")
ACTIVATION_NAMES = ("tanh", "relu")  # recipes/td3_ebnn.py's ACTIVATIONS


def _positive_list(c: _Checker, key: str) -> None:
    value = c.get(key)
    value = OmegaConf.to_container(value) if OmegaConf.is_config(value) else value
    if not (isinstance(value, list) and value and all(isinstance(v, int) and not isinstance(v, bool) and v > 0
                                                      for v in value)):  # fmt: skip
        c.fail(key, "a non-empty list of positive integers", value)


def _raise(c: _Checker, what: str) -> None:
    if c.problems:
        raise ValueError(f"bad {what} config:\n  " + "\n  ".join(c.problems))


def check_td3_config(cfg: DictConfig) -> None:
    """``recipes/td3_ebnn.py``'s whole config, checked before anything is built or written: every
    numeric setting's range, every name against its choices, the combinations that cannot work.
    Every problem at once, each naming its key, what is allowed and what was given."""
    c = _Checker(cfg)
    c.integer("seed", 0)
    _check_threads(c)
    c.boolean("progress")
    c.choice("env.name", TD3_TASKS)
    c.integer("env.frame_skip", 1)
    if c.get("env.max_episode_steps") is not None:
        c.integer("env.max_episode_steps", 1)
    total = c.integer("collector.total_frames", 1)
    c.integer("collector.init_random_frames", 0)
    c.integer("collector.frames_per_batch", 1)
    c.integer("replay_buffer.size", 1)
    c.number("optim.utd_ratio", 0, open_low=True)
    c.number("optim.gamma", 0, 1)
    c.number("optim.lr", 0, open_low=True)
    c.number("optim.weight_decay", 0)
    c.integer("optim.batch_size", 1)
    c.number("optim.target_update_polyak", 0, 1)
    c.integer("optim.policy_update_delay", 1)
    c.number("optim.policy_noise", 0)
    c.number("optim.noise_clip", 0)
    _positive_list(c, "network.hidden_sizes")
    c.choice("network.activation", ACTIVATION_NAMES)
    c.number("exploration.sigma", 0)
    c.choice("logger.backend", LOGGERS)
    c.integer("logger.eval_iter", 1)
    c.integer("logger.eval_episodes", 1)
    c.choice("logger.eval_starts", SPLITS)
    c.integer("checkpoint.every", 0)
    c.boolean("checkpoint.resume")
    for method in ("ebnn", "dyna", "mage"):
        c.boolean(f"{method}.enabled")
    c.integer("ebnn.theory_size", 1)
    _positive_list(c, "ebnn.theory_hidden")
    c.integer("ebnn.theory_steps", 1)
    c.number("ebnn.theory_prior", 0)
    c.choice("ebnn.weighting", WEIGHTINGS)
    c.number("ebnn.max_prediction_error", 0, open_low=True)
    c.number("ebnn.slope_coef", 0)
    if c.get("ebnn.action_slope_coef") is not None:
        c.number("ebnn.action_slope_coef", 0)
    c.integer("dyna.rollouts", 1)
    c.integer("dyna.horizon", 1)
    if c.get("dyna.terminal_reward") is not None:
        c.number("dyna.terminal_reward", 0, open_low=True)
    c.number("dyna.real_fraction", 0, 1, open_low=True)
    c.number("mage.gradient_coef", 0)
    c.number("mage.td_coef", 0)
    enabled = [m for m in ("ebnn", "dyna", "mage") if c.get(f"{m}.enabled") is True]
    if len(enabled) > 1:
        c.problems.append(
            f"ebnn.enabled, dyna.enabled and mage.enabled are three methods: enable at most one, got {enabled} "
            "(method=td3|ebnn|dyna|mage picks one)"
        )
    if c.get("env.name") == "navigation" and c.get("env.frame_skip") not in (1, None):
        c.fail("env.frame_skip", "1 on navigation (it repeats point_mass's actions)", c.get("env.frame_skip"))
    evaluations = c.get("logger.eval_iter")
    if isinstance(total, int) and isinstance(evaluations, int) and evaluations > total:
        c.problems.append(f"logger.eval_iter ({evaluations}) must be at most collector.total_frames ({total}): "
                          "the run would never be evaluated")  # fmt: skip
    _raise(c, "td3_ebnn")


def check_dqn_config(cfg: DictConfig) -> None:
    """``recipes/dqn_ebnn.py``'s whole config, checked as :func:`check_td3_config` checks TD3's."""
    c = _Checker(cfg)
    c.integer("seed", 0)
    _check_threads(c)
    if c.get("device") is not None and not isinstance(c.get("device"), str):
        c.fail("device", "null or a torch device name", c.get("device"))
    total = c.integer("collector.total_frames", 1)
    c.integer("collector.frames_per_batch", 1)
    c.number("collector.eps_start", 0, 1)
    c.number("collector.eps_end", 0, 1)
    c.integer("collector.annealing_frames", 1)
    c.integer("collector.init_random_frames", 0)
    c.integer("collector.num_envs", 1)
    c.integer("buffer.buffer_size", 1)
    c.integer("buffer.batch_size", 1)
    c.choice("buffer.sampler", ("random", "slice"))
    c.integer("buffer.slice_len", 1)
    c.boolean("buffer.prioritized")
    c.choice("logger.backend", LOGGERS)
    c.integer("logger.test_interval", 1)
    c.integer("logger.num_test_episodes", 1, 100)
    c.number("optim.lr", 0, open_low=True)
    c.number("loss.gamma", 0, 1)
    c.number("loss.lmbda", 0, 1)
    c.integer("loss.hard_update_freq", 1)
    c.integer("loss.num_updates", 1)
    c.boolean("ebnn.enabled")
    c.integer("ebnn.theory_size", 1)
    c.choice("ebnn.weighting", WEIGHTINGS)
    c.number("ebnn.slope_coef", 0)
    c.boolean("compile.compile")
    c.number("explain.max_prediction_error", 0, open_low=True)
    c.number("explain.reward_scale", 0, open_low=True)
    c.positive_vector("explain.state_scale", OBS_DIM)
    _check_theory(c)
    batch, slice_len = c.get("buffer.batch_size"), c.get("buffer.slice_len")
    if c.get("buffer.sampler") == "slice" and isinstance(batch, int) and isinstance(slice_len, int) and slice_len > 0:
        if batch % slice_len:
            c.problems.append(f"buffer.batch_size ({batch}) must be a multiple of buffer.slice_len ({slice_len}) "
                              "with buffer.sampler=slice")  # fmt: skip
    interval = c.get("logger.test_interval")
    if isinstance(total, int) and isinstance(interval, int) and interval > total:
        c.problems.append(f"logger.test_interval ({interval}) must be at most collector.total_frames ({total})")
    try:
        navigation.reach(**OmegaConf.to_container(cfg.task))
    except (TypeError, ValueError) as error:
        c.problems.append(f"task: {error}")
    _raise(c, "dqn_ebnn")
