"""TorchRL's own DQN recipe (pytorch/rl ``sota-implementations/dqn/dqn_cartpole.py``) on the
navigation task, with EBNN swapped in: the same collector (``frames_per_batch``), replay buffer
(``RandomSampler`` by default), target updater, optimiser, logger and loop. What EBNN changes is
marked ``# EBNN``: the theory, its explanation on buffer writes (episodes held until they end,
then explained and weighted whole), ``EBNNLoss`` for ``DQNLoss``, and the sum of the loss
terms. ``ebnn.enabled=false`` runs TorchRL's DQN itself, for comparison.

    python recipes/dqn_ebnn.py [ebnn.enabled=false] [buffer.sampler=slice] [compile.compile=true]

Like TorchRL's DQN recipe it keeps no checkpoint: a killed run starts again from its first frame
(``recipes/train.py`` and ``recipes/td3_ebnn.py`` resume a killed run exactly). Its whole config
is checked before anything is built (``recipes.run.checks.check_dqn_config``).
"""

from __future__ import annotations

import time

import hydra
import torch
import tqdm
from omegaconf import DictConfig, OmegaConf
from tensordict import TensorDict
from tensordict.nn import TensorDictSequential
from torchrl.collectors import Collector
from torchrl.data import (
    LazyTensorStorage,
    RandomSampler,
    SliceSampler,
    TensorDictPrioritizedReplayBuffer,
    TensorDictReplayBuffer,
)
from torchrl.envs import (
    Compose,
    ExplorationType,
    RewardSum,
    SerialEnv,
    StepCounter,
    TransformedEnv,
    set_exploration_type,
)
from torchrl.modules import MLP, EGreedyModule, QValueActor
from torchrl.objectives import DQNLoss, HardUpdate, ValueEstimators
from torchrl.record.loggers import generate_exp_name, get_logger

from ebnn_rl import AccuracyWeighting, AngleEncoding, EBNNLoss, ModelJacobianExplainer, WholeEpisodes
from envs import make_env as make_navigation_env
from envs import navigation, test_starts
from envs.navigation import ANGLE_DIMS, NUM_ACTIONS, OBS_DIM
from recipes.run.checks import check_dqn_config
from recipes.run.threads import use_threads
from recipes.theories import load_theory

# ====================================================================
# Environment, model and evaluation utils (utils_cartpole.py's)
# --------------------------------------------------------------------


def make_env(task: dict, seed: int, num_envs: int = 1):
    def one():
        env = TransformedEnv(make_navigation_env(seed=seed, **task))
        env.append_transform(RewardSum())
        env.append_transform(StepCounter())
        return env

    return one() if num_envs == 1 else SerialEnv(num_envs, one)


def make_dqn_model(action_spec) -> QValueActor:
    """A Q network over the local view, bearings as (cos θ, sin θ): no jump at ±π."""
    encoding = AngleEncoding(OBS_DIM, ANGLE_DIMS)
    mlp = MLP(in_features=encoding.out_features, out_features=NUM_ACTIONS, num_cells=[64, 64],
              activation_class=torch.nn.Tanh)  # fmt: skip
    return QValueActor(torch.nn.Sequential(encoding, mlp), in_keys=["observation"], spec=action_spec)


def eval_model(actor, test_env, starts, step_limit: int) -> float:
    """The greedy policy's success rate on the fixed test starts."""
    successes = 0
    for pose in starts:
        td = test_env.reset(TensorDict(start_pose=torch.as_tensor(pose)))
        rollout = test_env.rollout(step_limit, actor, tensordict=td, auto_reset=False, break_when_any_done=True)
        successes += int(rollout["next", "reward"][-1].item() > 0)
    return successes / len(starts)


def make_replay_buffer(cfg: DictConfig):
    b = cfg.buffer
    if b.sampler not in ("random", "slice"):
        raise ValueError(f"buffer.sampler must be 'random' or 'slice', got {b.sampler!r}")
    sampler = (
        SliceSampler(
            slice_len=b.slice_len,
            traj_key=("collector", "traj_ids"),
            strict_length=False,
            output_layout="batch_time",  # [slices, slice_len]: each row one piece of trajectory
            cache_values=True,  # trajectory boundaries found once per write (the storage revision), not per sample
        )
        if b.sampler == "slice"
        else RandomSampler()
    )
    if b.prioritized:
        if b.sampler == "slice":
            raise ValueError("buffer.prioritized samples transitions: use it with buffer.sampler=random")
        try:
            return TensorDictPrioritizedReplayBuffer(
                alpha=0.6, beta=0.4, storage=LazyTensorStorage(b.buffer_size), batch_size=b.batch_size
            )
        except RuntimeError as err:  # TorchRL's segment trees live in its compiled extension
            raise RuntimeError(
                f"buffer.prioritized=true needs TorchRL's compiled extension, which does not load here ({err}): "
                "the torchrl 0.15.0 wheel was built against another torch than the pinned 2.13.0 CPU build (README)"
            ) from err
    return TensorDictReplayBuffer(storage=LazyTensorStorage(b.buffer_size), sampler=sampler, batch_size=b.batch_size)


@hydra.main(config_path="config", config_name="dqn_ebnn", version_base="1.3")
def main(cfg: DictConfig):
    check_dqn_config(cfg)  # the whole config, before anything is built or written
    use_threads(cfg.threads)
    torch.manual_seed(cfg.seed)
    device = torch.device(cfg.device) if cfg.device else torch.device("cpu")
    task = OmegaConf.to_container(cfg.task)
    step_limit = navigation.task_config(**task)["step_limit"]

    # Make the components
    proof_env = make_env(task, cfg.seed)
    model = make_dqn_model(proof_env.action_spec).to(device)
    proof_env.close()

    greedy_module = EGreedyModule(
        annealing_num_steps=cfg.collector.annealing_frames,
        eps_init=cfg.collector.eps_start,
        eps_end=cfg.collector.eps_end,
        spec=model.spec,
    )
    model_explore = TensorDictSequential(model, greedy_module).to(device)

    # Create the replay buffer
    replay_buffer = make_replay_buffer(cfg)

    # Create the loss module
    if cfg.ebnn.enabled:  # EBNN: the theory, explained on buffer writes, and EBNN's loss
        theory = load_theory(cfg.theory, cfg.ebnn.theory_size, task)
        explainer = ModelJacobianExplainer(
            theory,
            max_prediction_error=cfg.explain.max_prediction_error,
            state_scale=torch.tensor(list(cfg.explain.state_scale)),
            reward_scale=cfg.explain.reward_scale,
        )
        explain = Compose(explainer, AccuracyWeighting(cfg.ebnn.weighting))
        replay_buffer.append_transform(WholeEpisodes(explain), invert=True)  # each episode whole, when it ends
        loss_module = EBNNLoss(model, slope_coef=cfg.ebnn.slope_coef, weighting=cfg.ebnn.weighting, delay_value=True)
        if cfg.buffer.sampler == "slice":  # trajectory pieces: TD(λ) along each
            loss_module.make_value_estimator(ValueEstimators.TDLambda, gamma=cfg.loss.gamma, lmbda=cfg.loss.lmbda)
        else:  # single transitions: their one-step targets, as DQNLoss's default
            loss_module.make_value_estimator(ValueEstimators.TD0, gamma=cfg.loss.gamma)
    else:
        loss_module = DQNLoss(value_network=model, loss_function="l2", delay_value=True)
        loss_module.make_value_estimator(gamma=cfg.loss.gamma)
    loss_module = loss_module.to(device)
    target_net_updater = HardUpdate(loss_module, value_network_update_interval=cfg.loss.hard_update_freq)

    # Create the optimizer
    optimizer = torch.optim.Adam(loss_module.parameters(), lr=cfg.optim.lr)

    # Create the logger
    logger = None
    if cfg.logger.backend:
        exp_name = generate_exp_name("EBNN" if cfg.ebnn.enabled else "DQN", cfg.logger.exp_name)
        logger = get_logger(cfg.logger.backend, logger_name=str(hydra_dir()), experiment_name=exp_name)

    # Create the test environment
    test_env = make_env(task, cfg.seed)
    starts = test_starts()[: cfg.logger.num_test_episodes]

    def update(sampled_tensordict):
        loss_td = loss_module(sampled_tensordict)
        q_loss = sum(v for k, v in loss_td.items() if k.startswith("loss"))  # EBNN: loss_value + loss_slope
        optimizer.zero_grad()
        q_loss.backward()
        optimizer.step()
        target_net_updater.step()
        return q_loss.detach()

    if cfg.compile.compile:
        update = torch.compile(update, mode=cfg.compile.compile_mode or None)

    # Create the collector
    collector = Collector(
        create_env_fn=lambda: make_env(task, cfg.seed, cfg.collector.num_envs),
        policy=model_explore,
        frames_per_batch=cfg.collector.frames_per_batch,
        total_frames=cfg.collector.total_frames,
        device="cpu",
        storing_device="cpu",
        max_frames_per_traj=-1,
        init_random_frames=cfg.collector.init_random_frames,
        auto_register_policy_transforms=False,  # ε-greedy keeps no state across steps: no InitTracker
    )

    # Main loop
    collected_frames = 0
    start_time = time.perf_counter()
    num_updates = cfg.loss.num_updates
    batch_size = cfg.buffer.batch_size
    test_interval = cfg.logger.test_interval
    frames_per_batch = cfg.collector.frames_per_batch
    pbar = tqdm.tqdm(total=cfg.collector.total_frames)
    init_random_frames = cfg.collector.init_random_frames
    q_losses = torch.zeros(num_updates, device=device)
    test_success = float("nan")

    c_iter = iter(collector)
    total_iter = len(collector)
    for i in range(total_iter):
        try:
            data = next(c_iter)
        except StopIteration:
            break

        metrics_to_log = {}
        pbar.update(data.numel())
        data = data.reshape(-1)
        current_frames = data.numel()
        replay_buffer.extend(data)
        collected_frames += current_frames
        greedy_module.step(current_frames)

        # Get and log training rewards and episode lengths
        episode_rewards = data["next", "episode_reward"][data["next", "done"]]
        if len(episode_rewards) > 0:
            episode_length = data["next", "step_count"][data["next", "done"]]
            metrics_to_log.update(
                {
                    "train/episode_reward": episode_rewards.mean().item(),
                    "train/episode_length": episode_length.sum().item() / len(episode_length),
                }
            )

        if collected_frames < init_random_frames or len(replay_buffer) == 0:
            if logger:
                logger.log_metrics(metrics_to_log, step=collected_frames)
            continue

        # optimization steps
        for j in range(num_updates):
            sampled_tensordict = replay_buffer.sample(batch_size).to(device)
            q_loss = update(sampled_tensordict)
            q_losses[j].copy_(q_loss)
            if cfg.buffer.prioritized:
                replay_buffer.update_tensordict_priority(sampled_tensordict)

        metrics_to_log.update(
            {
                "train/q_values": (data["action_value"] * data["action"]).sum().item() / frames_per_batch,
                "train/q_loss": q_losses.mean().item(),
                "train/epsilon": greedy_module.eps.item(),
            }
        )

        # Get and log evaluation success and eval time
        with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
            prev_test_frame = ((i - 1) * frames_per_batch) // test_interval
            cur_test_frame = (i * frames_per_batch) // test_interval
            final = collected_frames >= collector.total_frames
            if (i >= 1 and (prev_test_frame < cur_test_frame)) or final:
                model.eval()
                test_success = eval_model(model, test_env, starts, step_limit)
                model.train()
                metrics_to_log["eval/success_rate"] = test_success
                pbar.set_postfix(success=f"{test_success:.2f}")

        if logger:
            logger.log_metrics(metrics_to_log, step=collected_frames)

        # update weights of the inference policy
        collector.update_policy_weights_()

    collector.shutdown()
    test_env.close()
    pbar.close()
    name = "EBNN" if cfg.ebnn.enabled else "DQN"
    print(
        f"{name}: success {test_success:.2f} on {len(starts)} test starts after {collected_frames} frames, "
        f"{time.perf_counter() - start_time:.0f} s"
    )


def hydra_dir():
    return hydra.core.hydra_config.HydraConfig.get().runtime.output_dir


if __name__ == "__main__":
    main()
