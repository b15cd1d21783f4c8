"""Building blocks of the training recipe: env, theory, learners, collection, replay, evaluation,
checkpoints and recordings. ``recipes/train.py`` composes them; only it reads the config."""

from __future__ import annotations

import csv
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import torch
from omegaconf import DictConfig, OmegaConf
from tensordict import TensorDictBase
from tensordict.nn import TensorDictSequential
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, SliceSampler, TensorDictReplayBuffer
from torchrl.envs import Compose
from torchrl.modules import MLP, EGreedyModule, QValueActor
from torchrl.objectives import SoftUpdate

from ebnn_rl import keys
from ebnn_rl.estimators import TDLambdaSlopeEstimator
from ebnn_rl.instance_q import LocalQuadraticQ
from ebnn_rl.objectives import EBNNLoss
from ebnn_rl.rerun_log import ArenaPicture, RerunLogger, log_arena, log_explanation
from ebnn_rl.transforms import AccuracyWeighting, ModelJacobianExplainer
from envs import navigation
from envs.torchrl_env import make_env
from recipes.domain_theory import ANGLE_DIMS, NUM_ACTIONS, OBS_DIM, load_theory, theory_path

LEARNERS = ("local_quadratic", "mlp")
METRIC_FIELDS = ("episode", "env_steps", "success_rate", "wall_time_s")
CHECKPOINT = "checkpoint.pt"


# ------------------------------------------------------------------------------- validation


def check_config(cfg: DictConfig) -> None:
    """Fails fast, before any training, on a config that cannot run."""
    problems = []
    if cfg.learner.name not in LEARNERS:
        problems.append(f"learner.name must be one of {LEARNERS}, got {cfg.learner.name!r}")
    if cfg.weighting not in AccuracyWeighting.MODES:
        problems.append(f"weighting must be one of {AccuracyWeighting.MODES}, got {cfg.weighting!r}")
    for name in ("gamma", "lmbda"):
        if not 0 <= cfg[name] <= 1:
            problems.append(f"{name} must lie in [0, 1], got {cfg[name]}")
    for name, value in (
        ("episodes", cfg.episodes),
        ("evaluation.eval_every", cfg.evaluation.eval_every),
        ("checkpoint_every", cfg.checkpoint_every),
        ("replay.sweeps", cfg.replay.sweeps),
        ("theory_size", cfg.theory_size),
    ):
        if not (isinstance(value, int) and value > 0):
            problems.append(f"{name} must be a positive integer, got {value!r}")
    if problems:
        raise ValueError("bad training config:\n  " + "\n  ".join(problems))
    task = OmegaConf.to_container(cfg.task)
    navigation.task_config(**task)  # unknown or invalid task arguments raise here
    path = theory_path(cfg.theory.dir, cfg.theory_size, task)
    if not path.exists() and not _writable(path.parent):
        raise ValueError(f"domain theory {path} is missing and cannot be made there (not writable)")


def _writable(folder: Path) -> bool:
    while not folder.exists():
        folder = folder.parent
    return folder.is_dir() and os.access(folder, os.W_OK)


# -------------------------------------------------------------------------------- factories


def make_explain(cfg: DictConfig, theory) -> Compose:
    """E1-E3 for episodes as they are stored: the explainer, then LOB* (or the chosen) weights."""
    explainer = ModelJacobianExplainer(
        theory,
        max_prediction_error=cfg.explain.max_prediction_error,
        state_scale=torch.tensor(list(cfg.explain.state_scale)),
        reward_scale=cfg.explain.reward_scale,
    )
    return Compose(explainer, AccuracyWeighting(cfg.weighting))


def make_replay_buffer(cfg: DictConfig, explain: Compose) -> TensorDictReplayBuffer:
    """Every episode, explained once when written; ``[slices, T]`` sampling for the neural Q."""
    slice_len = cfg.learner.get("slice_len", 8)
    sampler = SliceSampler(
        slice_len=slice_len, traj_key=("collector", "traj_ids"), strict_length=False, output_layout="batch_time"
    )
    rb = TensorDictReplayBuffer(
        storage=LazyTensorStorage(cfg.replay.capacity),
        sampler=sampler,
        batch_size=cfg.learner.get("slices", 16) * slice_len,
    )
    rb.append_transform(explain, invert=True)
    return rb


class LocalQuadraticLearner:
    """The paper's learner: every stored transition is an instance; replay re-targets them all."""

    def __init__(self, cfg: DictConfig, action_spec):
        c = cfg.learner
        self.q = LocalQuadraticQ(
            OBS_DIM,
            NUM_ACTIONS,
            neighbours=c.neighbours,
            inductive_neighbours=c.inductive_neighbours,
            ridge=c.ridge,
            epsilon=c.epsilon,
            feature_scale=torch.tensor(list(c.feature_scale)),
            angle_dims=ANGLE_DIMS,
        )
        self.estimator = TDLambdaSlopeEstimator(
            gamma=cfg.gamma, lmbda=cfg.lmbda, value_network=self.q.as_value_network()
        )
        self.greedy = self.q.greedy_policy()

    def action_values(self, observation: torch.Tensor) -> torch.Tensor:
        return self.q.evaluate(observation)[0]

    def value_and_slope(self, observation, action):
        value, grad = self.q.evaluate(observation)
        index = action.argmax(-1)
        rows = torch.arange(len(index))
        return value[rows, index], grad[rows, index]

    def replay(self, rb: TensorDictReplayBuffer, sweeps: int) -> TensorDictBase:
        data = rb[: len(rb)]
        for _ in range(sweeps):
            self.estimator(data)  # targets under the current Q
            self.q.clear()
            self.q.add(
                data["observation"],
                data["action"],
                data[keys.VALUE_TARGET],
                data[keys.SLOPE_TARGET],
                data[keys.SLOPE_WEIGHT],
            )
        return data

    def state_dict(self) -> dict:
        return {"q": self.q.state_dict()}

    def load_state_dict(self, state: dict) -> None:
        self.q.load_state_dict(state["q"])


class MLPLearner:
    """A neural Q trained with EBNNLoss on ``[slices, T]`` batches from ``SliceSampler``."""

    def __init__(self, cfg: DictConfig, action_spec):
        c = cfg.learner
        net = MLP(
            in_features=OBS_DIM,
            out_features=NUM_ACTIONS,
            num_cells=[c.hidden, c.hidden],
            activation_class=torch.nn.Tanh,
        )
        self.greedy = QValueActor(net, in_keys=[keys.OBSERVATION], spec=action_spec, action_space="one_hot")
        self.loss = EBNNLoss(self.greedy, slope_coef=c.slope_coef, weighting=cfg.weighting, delay_value=True)
        self.loss.make_value_estimator(gamma=cfg.gamma, lmbda=cfg.lmbda)
        self.updater = SoftUpdate(self.loss, tau=c.tau)
        self.optim = torch.optim.Adam(self.loss.parameters(), lr=c.lr)
        self.updates = c.updates_per_sweep
        self.net = net

    def action_values(self, observation: torch.Tensor) -> torch.Tensor:
        with torch.no_grad():
            return self.net(observation)

    def value_and_slope(self, observation, action):
        obs = observation.detach().requires_grad_(True)
        value = (self.net(obs) * action).sum(-1)
        (grad,) = torch.autograd.grad(value.sum(), obs)
        return value.detach(), grad

    def replay(self, rb: TensorDictReplayBuffer, sweeps: int) -> TensorDictBase:
        for _ in range(sweeps * self.updates):
            out = self.loss(rb.sample())
            self.optim.zero_grad(set_to_none=True)
            (out["loss_value"] + out["loss_slope"]).backward()
            self.optim.step()
            self.updater.step()
        data = rb[: len(rb)]
        self.loss.value_estimator(data, target_params=self.loss.target_value_network_params)
        return data

    def state_dict(self) -> dict:
        return {"loss": self.loss.state_dict(), "optim": self.optim.state_dict()}

    def load_state_dict(self, state: dict) -> None:
        self.loss.load_state_dict(state["loss"])
        self.optim.load_state_dict(state["optim"])


def make_learner(cfg: DictConfig, action_spec):
    return {"local_quadratic": LocalQuadraticLearner, "mlp": MLPLearner}[cfg.learner.name](cfg, action_spec)


def make_exploration(cfg: DictConfig, learner, action_spec) -> tuple[TensorDictSequential, EGreedyModule]:
    """ε-greedy (TorchRL's ``EGreedyModule``) over the learner's greedy policy."""
    c = cfg.exploration
    egreedy = EGreedyModule(
        action_spec, eps_init=c.eps_init, eps_end=c.eps_end, annealing_num_steps=c.annealing_episodes
    )
    return TensorDictSequential(learner.greedy, egreedy), egreedy


def collect_episode(env, policy, step_limit: int) -> TensorDictBase:
    """One whole episode with TorchRL's ``Collector``: ``trajs_per_batch=1``, started by a reset.

    A collector per episode, each starting from ``reset``, so an episode depends only on the
    RNG states and the learner at its start: that is what makes a resumed run exact.
    """
    collector = Collector(
        env,
        policy,
        frames_per_batch=step_limit,
        trajs_per_batch=1,
        traj_format="cat",
        reset_at_each_iter=True,
        total_frames=-1,
        auto_register_policy_transforms=False,
    )
    try:
        return next(iter(collector))
    finally:
        collector.shutdown(close_env=False)


def train_episode(env, policy, rb, learner, egreedy, episode: int, step_limit: int, sweeps: int, seconds=None):
    """One episode of training: collect it, store it (explained as it is written), replay, and
    anneal ε. Returns ``(data, first, steps)``: all stored transitions after the replay (with
    their latest targets), the index of this episode's first one, and its length. ``seconds``,
    a ``Counter``, accumulates the time of each phase (collect, explain, replay) when given."""
    clock = time.perf_counter()

    def lap(name):
        nonlocal clock
        if seconds is not None:
            now = time.perf_counter()
            seconds[name] += now - clock
            clock = now

    batch = collect_episode(env, policy, step_limit)
    batch["collector", "traj_ids"] = torch.full_like(batch["collector", "traj_ids"], episode)
    lap("collect")
    first = len(rb)
    rb.extend(batch)  # explained (E1-E3) as it is written
    lap("explain")
    data = learner.replay(rb, sweeps)
    egreedy.step()
    lap("replay")
    return data, first, batch.numel()


# ------------------------------------------------------------------------------- evaluation


class Evaluator:
    """Success rate of the greedy policy from a fixed set of start poses (batched over starts)."""

    def __init__(self, task: dict, starts: np.ndarray):
        self.starts = starts
        self.envs = [navigation.reach(**task) for _ in starts]
        self.step_limit = navigation.task_config(**task)["step_limit"]

    def success_rate(self, action_values) -> float:
        obs = np.stack([self._reset(env, pose) for env, pose in zip(self.envs, self.starts)])
        alive = np.ones(len(self.envs), dtype=bool)
        success = np.zeros(len(self.envs), dtype=bool)
        for _ in range(self.step_limit):
            idx = np.flatnonzero(alive)
            if not len(idx):
                break
            actions = action_values(torch.as_tensor(obs[idx])).argmax(-1).tolist()
            for i, a in zip(idx, actions):
                step = self.envs[i].step(a)
                obs[i] = step.observation["observation"]
                if step.last():
                    alive[i] = False
                    success[i] = step.reward > 0
        return float(success.mean())

    @staticmethod
    def _reset(env, pose) -> np.ndarray:
        env.task.set_start_pose(pose)
        return env.reset().observation["observation"]


# ------------------------------------------------------------------------- metrics and files


def write_metrics(rows: list[dict], path: Path) -> None:
    """``metrics.csv``, rewritten whole and atomically."""
    tmp = path.with_suffix(".csv.tmp")
    with open(tmp, "w", newline="") as f:
        writer = csv.DictWriter(f, METRIC_FIELDS)
        writer.writeheader()
        writer.writerows(rows)
    os.replace(tmp, path)


def save_checkpoint(path: Path, state: dict) -> None:
    tmp = path.with_suffix(".tmp")
    torch.save(state, tmp)
    os.replace(tmp, path)


def rng_state(env) -> dict:
    """Every random stream a run draws from: torch's (exploration, sampling) and the env's starts."""
    return {"torch": torch.get_rng_state(), "env": env.task.random.get_state()}


def set_rng_state(env, state: dict) -> None:
    torch.set_rng_state(state["torch"])
    env.task.random.set_state(state["env"])


def open_recording(run_dir: Path, arena: navigation.Arena) -> RerunLogger:
    """``ebnn.rrd``, or on resume the next free ``ebnn.<k>.rrd`` after repairing the last one
    (a killed run leaves a file without its footer; ``rerun rrd merge`` rewrites it whole)."""
    name, k = "ebnn", 0
    while (run_dir / f"{name}.rrd").exists():
        repair_recording(run_dir / f"{name}.rrd")
        k += 1
        name = f"ebnn.{k}"
    logger = RerunLogger(name, str(run_dir), arena_size=arena.size)
    log_arena(logger.recording, ArenaPicture(**arena.picture()))
    return logger


def rerun_cli() -> str:
    local = Path(sys.executable).with_name("rerun")
    return str(local) if local.exists() else (shutil.which("rerun") or "rerun")


def repair_recording(path: Path) -> None:
    check = subprocess.run([rerun_cli(), "rrd", "verify", str(path)], capture_output=True, text=True)
    if check.returncode == 0:
        return
    fixed = path.with_suffix(".fixed.rrd")
    subprocess.run(
        [rerun_cli(), "rrd", "merge", "--continue-on-error", str(path), "-o", str(fixed)],
        check=True,
        capture_output=True,
    )
    os.replace(fixed, path)


def record_episode(logger: RerunLogger, learner, data: TensorDictBase, episode_index: int, start: int, arena) -> None:
    """The explanation of the episode stored at ``data[start:]`` (targets from the latest replay);
    ``start`` is also its first environment step in the run."""
    episode = data[start:]
    value, slope = learner.value_and_slope(episode["observation"], episode["action"])
    log_explanation(
        logger.recording,
        episode,
        index=episode_index,
        first_step=start,
        to_world=arena.pose_from_local_view,
        position_jacobian=arena.position_jacobian,
        q_value=value,
        q_slope=slope,
    )


def make_env_and_theory(cfg: DictConfig):
    task = OmegaConf.to_container(cfg.task)
    env = make_env(seed=cfg.seed, **task)
    theory = load_theory(cfg.theory, cfg.theory_size, task, progress=cfg.progress)
    return task, env, theory
