"""TorchRL's own TD3 recipe (pytorch/rl ``sota-implementations/td3/td3.py``) on a real-valued-action
task, with EBNN swapped in: the same collector, replay buffer, ``value_loss`` / ``actor_loss``
calls, delayed actor updates, ``SoftUpdate`` and logger. What EBNN changes is marked ``# EBNN``: a
state-action theory ``M(s, a)``, its explanation on buffer writes (episodes held until they end,
then explained and weighted whole) and ``EBNNTD3Loss`` for ``TD3Loss``. The task and the method are
config groups (``recipes/config/td3/``) whose defaults are the study's reported conditions:

    python recipes/td3_ebnn.py [task=navigation|point_mass] [method=ebnn|ebnn_weak|ebnn_state_slopes|td3|dyna|mage]

``method=td3`` is TorchRL's TD3 itself, the same loop; ``dyna`` Dyna-TD3 (imagined transitions
through the same theory) and ``mage`` the MAGE critic (the TD error's action gradient through the
theory), the baselines. On point_mass a run keeps checkpoints (``checkpoint.every`` frames) and,
run again with ``checkpoint.resume=true`` after a kill, continues from its last one exactly as if
never stopped.
"""

from __future__ import annotations

import time
from pathlib import Path

import hydra
import torch
import tqdm
from omegaconf import DictConfig, OmegaConf
from tensordict import TensorDict
from tensordict.nn import TensorDictModule, TensorDictSequential
from torch import nn
from torchrl.collectors import Collector
from torchrl.data import Bounded, LazyTensorStorage, TensorDictReplayBuffer
from torchrl.envs import CatTensors, Compose, DMControlEnv, DoubleToFloat, RewardSum, StepCounter, TransformedEnv
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.modules import MLP, AdditiveGaussianModule, ValueOperator
from torchrl.objectives import SoftUpdate, TD3Loss
from torchrl.record.loggers import generate_exp_name, get_logger

from ebnn_rl import AccuracyWeighting, EBNNTD3Loss, StateActionExplainer, StateActionModel, WholeEpisodes
from ebnn_rl.io import atomic_write
from ebnn_rl.td3 import MAGELoss
from envs import make_env as make_navigation_env
from envs import test_starts, validation_starts
from recipes import continuous_theories
from recipes.run.checks import check_td3_config
from recipes.run.threads import use_threads

ACTIVATIONS = {"tanh": nn.Tanh, "relu": nn.ReLU}

# ====================================================================
# Environment, model and theory utils (utils.py's)
# --------------------------------------------------------------------


def make_env(cfg: DictConfig, seed: int) -> TransformedEnv:
    """The task with ``observation [4]`` float32, float32 actions in ``[−1, 1]²``, episode returns
    and step counts (TorchRL's ``RewardSum`` / ``StepCounter``, as the TD3 recipe logs them);
    point_mass's actions each repeated ``env.frame_skip`` control steps, their rewards summed."""
    if cfg.env.frame_skip != 1 and cfg.env.name != "point_mass":
        raise ValueError(f"env.frame_skip repeats point_mass's actions; navigation takes 1, got {cfg.env.frame_skip}")
    if cfg.env.name == "navigation":
        steps = {} if cfg.env.max_episode_steps is None else {"step_limit": cfg.env.max_episode_steps}
        env = TransformedEnv(
            make_navigation_env(seed=seed, continuous=True, **steps), DoubleToFloat(in_keys_inv=["action"])
        )
    elif cfg.env.name == "point_mass":
        env = TransformedEnv(DMControlEnv("point_mass", "easy", frame_skip=cfg.env.frame_skip))
        env.append_transform(CatTensors(["position", "velocity"], "observation"))
        env.append_transform(DoubleToFloat())
        env.set_seed(seed)
    else:
        raise ValueError(f"env.name must be navigation or point_mass, got {cfg.env.name!r}")
    env.append_transform(RewardSum())
    limit = cfg.env.max_episode_steps if cfg.env.name == "point_mass" else None  # navigation's is the task's
    env.append_transform(StepCounter(max_steps=limit))
    return env


class Critic(nn.Module):
    """``Q(s, a)``: an MLP over the concatenated observation and action."""

    def __init__(self, obs_dim: int, action_dim: int, cfg: DictConfig):
        super().__init__()
        self.net = MLP(in_features=obs_dim + action_dim, out_features=1, num_cells=list(cfg.network.hidden_sizes),
                       activation_class=ACTIVATIONS[cfg.network.activation])  # fmt: skip

    def forward(self, observation, action):
        return self.net(torch.cat([observation, action], -1))


def make_td3_agent(cfg: DictConfig, spec: Bounded, obs_dim: int):
    """The actor (tanh-bounded MLP), the critic, and the exploration policy (additive Gaussian)."""
    mlp = MLP(in_features=obs_dim, out_features=spec.shape[-1], num_cells=list(cfg.network.hidden_sizes),
              activation_class=ACTIVATIONS[cfg.network.activation])  # fmt: skip
    actor = TensorDictModule(nn.Sequential(mlp, nn.Tanh()), ["observation"], ["action"])
    critic = ValueOperator(Critic(obs_dim, spec.shape[-1], cfg), in_keys=["observation", "action"])
    noise = AdditiveGaussianModule(spec=spec, sigma_init=cfg.exploration.sigma, sigma_end=cfg.exploration.sigma)
    return actor, critic, TensorDictSequential(actor, noise)


def load_theory(cfg: DictConfig) -> StateActionModel:  # EBNN (and the baselines' model)
    """The task's theory of ``ebnn.theory_size`` transitions (recipes/continuous_theories.py)."""
    e = cfg.ebnn
    return continuous_theories.load_theory(e.theory_dir, cfg.env.name, e.theory_size, e.theory_hidden, e.theory_steps,
                                           e.theory_prior, cfg.env.frame_skip)  # fmt: skip


KEYS = ("observation", "action", ("next", "observation"), ("next", "reward"), ("next", "done"), ("next", "terminated"))


@torch.no_grad()
def imagine(theory, policy, start: torch.Tensor, horizon: int, terminal_reward: float) -> TensorDict:
    """Dyna-TD3's imagined transitions: from real states ``start [N, d]``, ``horizon`` steps of
    the exploration ``policy`` through the theory; an imagined episode ends (terminated) where
    ``|r̂| >= terminal_reward`` (the tasks' terminal rewards are ±1), or is cut at the horizon.
    Returns ``[n]`` transitions with :data:`KEYS`, the ended episodes' later steps dropped."""
    rows, obs = [], start
    alive = torch.ones(len(start), dtype=torch.bool)
    for t in range(horizon):
        action = policy(TensorDict(observation=obs, batch_size=[len(obs)]))["action"]
        nxt, reward = theory(obs, action)
        ended = reward.abs().squeeze(-1) >= terminal_reward
        done = (ended | torch.tensor(t == horizon - 1)).unsqueeze(-1)
        step = TensorDict({"observation": obs, "action": action, "next": {"observation": nxt, "reward": reward,
                           "done": done, "terminated": ended.unsqueeze(-1)}}, [len(obs)])  # fmt: skip
        rows.append(step[alive])
        alive, obs = alive & ~ended, nxt
    return torch.cat(rows)


def dyna_terminal_reward(cfg: DictConfig) -> float:
    """``dyna.terminal_reward``, or the task's: navigation ends at ±1 (0.5 tells them apart from
    0); point_mass never terminates, so no predicted reward ends an imagined episode there."""
    if cfg.dyna.terminal_reward is not None:
        return float(cfg.dyna.terminal_reward)
    return 0.5 if cfg.env.name == "navigation" else float("inf")


def sample(cfg: DictConfig, replay_buffer, imagined_buffer):
    """A batch: all real (TD3, EBNN-TD3), or the ``dyna.real_fraction`` real and the rest imagined."""
    if imagined_buffer is None or len(imagined_buffer) == 0:
        return replay_buffer.sample()
    n = cfg.optim.batch_size
    real = max(1, round(cfg.dyna.real_fraction * n))
    return torch.cat([replay_buffer.sample(real).select(*KEYS), imagined_buffer.sample(n - real).select(*KEYS)])


def evaluate(cfg: DictConfig, actor, env) -> float:
    """The deterministic policy's mean over ``logger.eval_episodes``: navigation its success rate
    from the fixed test starts, point_mass its episode return."""
    scores = []
    with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
        for i in range(cfg.logger.eval_episodes):
            td = (
                env.reset(TensorDict(start_pose=torch.as_tensor(eval_starts(cfg)[i])))
                if cfg.env.name == "navigation"
                else env.reset()
            )
            rollout = env.rollout(10_000, actor, tensordict=td, auto_reset=False, break_when_any_done=True)
            reward = rollout["next", "reward"]
            scores.append(float(reward[-1] > 0) if cfg.env.name == "navigation" else reward.sum().item())
    return sum(scores) / len(scores)


STARTS = {"test": test_starts(), "validation": validation_starts()}


def eval_starts(cfg: DictConfig):
    """navigation's start poses to evaluate from: ``logger.eval_starts`` ``test`` (reporting) or
    ``validation`` (tuning, disjoint from the test starts)."""
    if cfg.logger.eval_starts not in STARTS:
        raise ValueError(f"logger.eval_starts must be test or validation, got {cfg.logger.eval_starts!r}")
    if cfg.logger.eval_episodes > len(STARTS[cfg.logger.eval_starts]):
        raise ValueError(f"logger.eval_episodes must be at most {len(STARTS['test'])} on navigation")
    return STARTS[cfg.logger.eval_starts]


# ====================================================================
# Checkpoints: a killed run resumes where its last checkpoint left it, exactly
# --------------------------------------------------------------------


def check_checkpointing(cfg: DictConfig) -> None:
    """``checkpoint.every`` is a positive multiple of ``collector.frames_per_batch`` (or 0: none),
    and only on point_mass, whose episodes (``max_episode_steps`` or 1,000 / ``frame_skip``
    actions) end exactly at batch ends: the env is then fresh from its reset, its whole state the
    physics' and its random generator's, which a checkpoint holds."""
    every, batch = cfg.checkpoint.every, cfg.collector.frames_per_batch
    if every == 0:
        return
    if every < 0 or every % batch:
        raise ValueError(
            f"checkpoint.every must be 0 or a multiple of collector.frames_per_batch ({batch}), got {every}"
        )
    if cfg.env.name != "point_mass":
        raise ValueError(
            f"checkpoint.every is for point_mass, whose episodes end at batch ends; {cfg.env.name} takes 0"
        )
    length = cfg.env.max_episode_steps or 1000 // cfg.env.frame_skip
    if batch % length:
        raise ValueError(f"checkpoints need whole episodes in a batch: frames_per_batch {batch}, episodes of {length}")


def env_state(env) -> dict:
    """A dm_control env's state after a reset: its physics and its task's random generator."""
    inner = env.base_env._env
    return {"physics": inner.physics.get_state(), "random": inner.task.random.get_state()}  # both copies


def set_env_state(env, state: dict) -> None:
    inner = env.base_env._env
    with inner.physics.reset_context():  # derived quantities recomputed, as after the reset
        inner.physics.set_state(state["physics"])
    inner.task.random.set_state(state["random"])


def save_checkpoint(path: Path, parts: dict, train_env, eval_env, logger, **counters) -> None:
    """Every part's ``state_dict`` (the losses' networks and targets, optimisers, buffers, the
    collector), the collector's carrier (the observation its last reset gave) and trajectory
    counter, both envs' states, torch's random state and ``counters``, written atomically after
    the logger's rows up to them are on disk."""
    collector = parts["collector"]
    state = {name: part.state_dict() for name, part in parts.items()}
    state.update(carrier=collector._carrier.clone(), traj_pool=collector._traj_pool.state_dict(),
                 train_env=env_state(train_env), eval_env=env_state(eval_env), rng=torch.get_rng_state(),
                 **counters)  # fmt: skip
    for file in getattr(getattr(logger, "experiment", None), "files", {}).values():
        file.flush()
    with atomic_write(path, "wb") as f:
        torch.save(state, f)


def restore_checkpoint(saved: dict, parts: dict, train_env, eval_env) -> None:
    """:func:`save_checkpoint`'s state back into freshly built parts and envs."""
    for name, part in parts.items():
        part.load_state_dict(saved[name])
    collector = parts["collector"]
    collector._carrier = saved["carrier"]  # after load_state_dict, which starts a fresh trajectory
    collector._traj_pool.load_state_dict(saved["traj_pool"])
    set_env_state(train_env, saved["train_env"])
    set_env_state(eval_env, saved["eval_env"])
    torch.set_rng_state(saved["rng"])


def run_settings(cfg: DictConfig) -> dict:
    """The settings a resumed run must share with its checkpoint: all but how long it runs
    (``collector.total_frames``), whether it resumes, its progress bar and where its theory is kept."""
    settings = OmegaConf.to_container(cfg, resolve=True)
    for group, key in (("collector", "total_frames"), ("checkpoint", "resume"), ("ebnn", "theory_dir")):
        settings[group].pop(key)
    settings.pop("progress")
    return settings


def check_resumable(saved: dict, cfg: DictConfig) -> None:
    """Refuses a checkpoint written with other settings (it would continue another run)."""
    if "settings" not in saved:
        raise ValueError("the checkpoint holds no settings to check (an older recipe's): run in a new folder")
    then, now = _flat(saved["settings"]), _flat(run_settings(cfg))
    changed = sorted(key for key in then.keys() | now.keys() if then.get(key) != now.get(key))
    if changed:
        raise ValueError(f"the checkpoint was written with other settings ({', '.join(changed)}): "
                         "resume with the same ones, or run in a new folder")  # fmt: skip


def _flat(settings: dict, prefix: str = "") -> dict:
    out = {}
    for key, value in settings.items():
        out.update(_flat(value, f"{prefix}{key}.") if isinstance(value, dict) else {f"{prefix}{key}": value})
    return out


def truncate_logs(log_dir: Path, frames: int) -> None:
    """Drop the CSV logger's rows logged after ``frames`` (a killed run's, past its checkpoint);
    the rows kept are written back byte for byte, line endings included, so the resumed logger's
    rows continue the file as it was written."""
    for path in log_dir.rglob("*.csv"):
        with open(path, newline="") as f:
            lines = f.read().splitlines(keepends=True)
        kept = [line for line in lines if line.strip() and int(line.split(",", 1)[0]) <= frames]
        with atomic_write(path, newline="") as f:
            f.write("".join(kept))


@hydra.main(config_path="config/td3", config_name="td3_ebnn", version_base="1.3")
def main(cfg: DictConfig):
    check_td3_config(cfg)  # the whole config, before anything is built or written
    use_threads(cfg.threads)
    torch.manual_seed(cfg.seed)
    if cfg.env.name == "navigation":
        eval_starts(cfg)  # a bad logger.eval_starts fails here, not at the first evaluation
    check_checkpointing(cfg)
    checkpoint_path = Path(hydra_dir()) / "checkpoint.pt"
    saved = (
        torch.load(checkpoint_path, weights_only=False) if cfg.checkpoint.resume and checkpoint_path.exists() else None
    )
    if saved:
        check_resumable(saved, cfg)
    train_env, eval_env = make_env(cfg, cfg.seed), make_env(cfg, cfg.seed + 10_000)
    spec = train_env.action_spec
    spec = Bounded(spec.space.low.float(), spec.space.high.float(), spec.shape)
    actor, critic, exploration_policy = make_td3_agent(cfg, spec, train_env.observation_spec["observation"].shape[-1])

    # Create the replay buffer (and Dyna-TD3's buffer of imagined transitions)
    replay_buffer = TensorDictReplayBuffer(
        storage=LazyTensorStorage(cfg.replay_buffer.size), batch_size=cfg.optim.batch_size
    )
    imagined_buffer, theory = None, None
    if cfg.dyna.enabled:
        if cfg.ebnn.enabled or cfg.mage.enabled:
            raise ValueError(
                "dyna.enabled=true is the Dyna-TD3 baseline: set ebnn.enabled=false and mage.enabled=false"
            )
        imagined_buffer = TensorDictReplayBuffer(storage=LazyTensorStorage(cfg.replay_buffer.size))

    # Create the TD3 loss
    o = cfg.optim
    td3_kwargs = dict(action_spec=spec, num_qvalue_nets=2, loss_function="l2", delay_actor=True, delay_qvalue=True,
                      policy_noise=o.policy_noise, noise_clip=o.noise_clip)  # fmt: skip
    if cfg.ebnn.enabled and cfg.mage.enabled:
        raise ValueError("ebnn.enabled and mage.enabled are two critics: pick one")
    if cfg.ebnn.enabled or cfg.mage.enabled or cfg.dyna.enabled:
        theory = load_theory(cfg)
    if cfg.ebnn.enabled:  # EBNN: the theory, explained on buffer writes, and the slope terms
        explainer = StateActionExplainer(theory, max_prediction_error=cfg.ebnn.max_prediction_error)
        replay_buffer.append_transform(
            WholeEpisodes(Compose(explainer, AccuracyWeighting(cfg.ebnn.weighting))), invert=True
        )
        loss_module = EBNNTD3Loss(actor, critic, slope_coef=cfg.ebnn.slope_coef,
                                  action_slope_coef=cfg.ebnn.action_slope_coef, **td3_kwargs)  # fmt: skip
    elif cfg.mage.enabled:  # the MAGE baseline: the TD error's action gradient through the theory
        m = cfg.mage
        loss_module = MAGELoss(actor, critic, model=theory, gradient_coef=m.gradient_coef, td_coef=m.td_coef,
                               **td3_kwargs)  # fmt: skip
    else:
        loss_module = TD3Loss(actor, critic, **td3_kwargs)
    loss_module.make_value_estimator(gamma=o.gamma)
    target_net_updater = SoftUpdate(loss_module, eps=o.target_update_polyak)

    # Create the optimizers
    optimizer_actor = torch.optim.Adam(
        loss_module.actor_network_params.values(True, True), lr=o.lr, weight_decay=o.weight_decay
    )
    optimizer_critic = torch.optim.Adam(
        loss_module.qvalue_network_params.values(True, True), lr=o.lr, weight_decay=o.weight_decay
    )

    # Create the logger
    logger = None
    exp_name = saved["exp_name"] if saved else generate_exp_name(method_name(cfg), cfg.logger.exp_name)
    if cfg.logger.backend:
        if saved and cfg.logger.backend == "csv":  # the rows a killed run logged after its checkpoint
            truncate_logs(Path(hydra_dir()) / exp_name, saved["frames"])
        logger = get_logger(cfg.logger.backend, logger_name=str(hydra_dir()), experiment_name=exp_name)

    # the policy keeps no state across steps: no InitTracker (TorchRL 0.16 would append one and warns until then)
    collector = Collector(train_env, exploration_policy, frames_per_batch=cfg.collector.frames_per_batch,
                          total_frames=cfg.collector.total_frames, init_random_frames=cfg.collector.init_random_frames,
                          auto_register_policy_transforms=False)  # fmt: skip
    parts = {"loss": loss_module, "exploration": exploration_policy, "optimizer_actor": optimizer_actor,
             "optimizer_critic": optimizer_critic, "replay_buffer": replay_buffer, "collector": collector}  # fmt: skip
    if imagined_buffer is not None:
        parts["imagined_buffer"] = imagined_buffer

    # Main loop
    start_time, collected_frames, update_counter, score = time.perf_counter(), 0, 0, float("nan")
    if saved:  # EBNN's WholeEpisodes holds nothing at a batch end: every episode there has ended
        restore_checkpoint(saved, parts, train_env, eval_env)
        collected_frames, update_counter, score = saved["frames"], saved["update_counter"], saved["score"]
    pbar = tqdm.tqdm(total=cfg.collector.total_frames, initial=collected_frames, disable=not cfg.progress)
    num_updates = int(cfg.collector.frames_per_batch * o.utd_ratio)
    for tensordict in collector:
        pbar.update(tensordict.numel())
        collector.update_policy_weights_()
        tensordict = tensordict.reshape(-1)
        replay_buffer.extend(tensordict)
        collected_frames += tensordict.numel()
        if imagined_buffer is not None and len(replay_buffer) > 0:  # Dyna: imagine from visited states
            start = replay_buffer.sample(cfg.dyna.rollouts)["observation"]
            imagined_buffer.extend(
                imagine(theory, exploration_policy, start, cfg.dyna.horizon, dyna_terminal_reward(cfg))
            )
        metrics = {}
        if collected_frames >= cfg.collector.init_random_frames and len(replay_buffer) > 0:
            q_losses, slope_errors = [], []
            for _ in range(num_updates):
                update_counter += 1
                sampled = sample(cfg, replay_buffer, imagined_buffer)
                q_loss, metadata = loss_module.value_loss(sampled)
                optimizer_critic.zero_grad()
                q_loss.backward()
                optimizer_critic.step()
                q_losses.append(q_loss.item())
                if "slope_error" in metadata:
                    slope_errors.append(metadata["slope_error"].item())
                if update_counter % o.policy_update_delay == 0:
                    actor_loss, _ = loss_module.actor_loss(sampled)
                    optimizer_actor.zero_grad()
                    actor_loss.backward()
                    optimizer_actor.step()
                    target_net_updater.step()
            metrics["train/q_loss"] = sum(q_losses) / len(q_losses)
            if slope_errors:
                metrics["train/slope_error"] = sum(slope_errors) / len(slope_errors)
        ended = tensordict["next", "done"].squeeze(-1)
        if ended.any():
            metrics["train/reward"] = tensordict["next", "episode_reward"][ended].mean().item()
        if collected_frames % cfg.logger.eval_iter < cfg.collector.frames_per_batch:
            score = evaluate(cfg, actor, eval_env)
            metrics["eval/score"] = score
            pbar.set_postfix(score=f"{score:.2f}")
        if logger is not None:
            for key, value in metrics.items():
                logger.log_scalar(key, value, step=collected_frames)
        if cfg.checkpoint.every and collected_frames % cfg.checkpoint.every == 0:
            counters = dict(frames=collected_frames, update_counter=update_counter, score=score, exp_name=exp_name,
                            settings=run_settings(cfg))  # fmt: skip
            save_checkpoint(checkpoint_path, parts, train_env, eval_env, logger, **counters)
    collector.shutdown()
    pbar.close()
    name = method_name(cfg)
    print(
        f"{name} on {cfg.env.name}: score {score:.3f} after {collected_frames} frames, "
        f"{time.perf_counter() - start_time:.0f} s" + (f" (resumed at {saved['frames']} frames)" if saved else "")
    )


def method_name(cfg: DictConfig) -> str:
    return (
        "EBNN-TD3"
        if cfg.ebnn.enabled
        else "MAGE-TD3"
        if cfg.mage.enabled
        else "Dyna-TD3"
        if cfg.dyna.enabled
        else "TD3"
    )


def hydra_dir():
    return hydra.core.hydra_config.HydraConfig.get().runtime.output_dir


if __name__ == "__main__":
    main()
