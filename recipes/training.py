"""The training recipe's factories and its per-episode step: env and theory, explanation, replay
buffer, learner, exploration, collecting and training on one episode. ``recipes/train_run.py``
composes them (``recipes/train.py`` is its Hydra entry point); only they read the config.
Learners, evaluation, recordings, run files and the config check live beside this module, one
concern each."""

from __future__ import annotations

import time

import torch
from omegaconf import DictConfig, OmegaConf
from tensordict import TensorDictBase
from tensordict.nn import TensorDictSequential
from torchrl.data import LazyTensorStorage, SliceSampler, TensorDictReplayBuffer
from torchrl.envs import Compose, ExplorationType, set_exploration_type
from torchrl.modules import EGreedyModule

from ebnn_rl.planning import DynaImagination, LookaheadPolicy
from ebnn_rl.refinement import TheoryRefinement
from ebnn_rl.transforms import AccuracyWeighting, ModelJacobianExplainer
from envs.torchrl_env import make_env
from envs.transitions import collect_transitions
from recipes.domain_theory import NUM_ACTIONS, load_theory
from recipes.learners import LocalQuadraticLearner, MLPLearner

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
        slice_len=slice_len,
        traj_key=("collector", "traj_ids"),
        strict_length=False,
        output_layout="batch_time",
        cache_values=True,  # trajectory boundaries found once per write (the storage revision), not per sample
    )
    rb = TensorDictReplayBuffer(
        storage=LazyTensorStorage(cfg.replay.capacity),
        sampler=sampler,
        batch_size=cfg.learner.get("slices", 16) * slice_len,
    )
    rb.append_transform(explain, invert=True)
    return rb


def make_learner(cfg: DictConfig, action_spec):
    return {"local_quadratic": LocalQuadraticLearner, "mlp": MLPLearner}[cfg.learner.name](cfg, action_spec)


def make_greedy(cfg: DictConfig, learner, theory):
    """The greedy policy and its action values: the learner's own, or (``planner=lookahead``) a
    depth-``n`` search through the theory with the learner's Q at the leaves."""
    if cfg.planner.name != "lookahead":
        return learner.greedy, learner.action_values
    lookahead = LookaheadPolicy(
        theory, learner.action_values, cfg.planner.depth,
        gamma=cfg.gamma, num_actions=NUM_ACTIONS, terminal_reward=cfg.planner.terminal_reward,
    )  # fmt: skip
    return lookahead, lookahead.values


def make_dyna(cfg: DictConfig, learner, theory) -> DynaImagination | None:
    """Dyna's imagined episodes through the theory (``planner=dyna``), else ``None``."""
    if cfg.planner.name != "dyna":
        return None
    c = cfg.planner
    return DynaImagination(
        theory, learner.action_values, rollouts=c.rollouts, horizon=c.horizon, num_actions=NUM_ACTIONS,
        terminal_reward=c.terminal_reward,
    )  # fmt: skip


def make_refinement(cfg: DictConfig, theory, trained_on: dict) -> TheoryRefinement | None:
    """``refinement=online``: the theory refitted after every episode on its own training data
    (the same draws it was trained on: ``theory_size`` per action of the task ``trained_on``)
    plus the real transitions so far, under its own prior; else ``None``."""
    if cfg.refinement.name != "online":
        return None
    c = cfg.refinement
    data = collect_transitions(cfg.theory_size, cfg.theory.seed, **trained_on)
    return TheoryRefinement(
        theory, data, prior=theory.metadata["prior"], steps=c.steps, batch_size=c.batch_size, lr=c.lr, seed=cfg.seed
    )


def make_exploration(cfg: DictConfig, greedy, action_spec) -> tuple[TensorDictSequential, EGreedyModule]:
    """ε-greedy (TorchRL's ``EGreedyModule``) over the greedy policy."""
    c = cfg.exploration
    egreedy = EGreedyModule(
        action_spec, eps_init=c.eps_init, eps_end=c.eps_end, annealing_num_steps=c.annealing_episodes
    )
    return TensorDictSequential(greedy, egreedy), egreedy


def collect_episode(env, policy, step_limit: int, traj_id: int) -> TensorDictBase:
    """One whole episode, exactly its own steps: TorchRL's ``env.rollout`` from a reset under
    ε-greedy exploration, stopped at the first ``done`` (goal, contact or the step limit).

    Nothing is stepped past the episode's end, so an episode depends only on the RNG states and
    the learner at its start: that is what makes a resumed run exact. The steps carry
    ``traj_id`` as their trajectory id, where a collector would write it (``SliceSampler``
    reads it).
    """
    with set_exploration_type(ExplorationType.RANDOM), torch.no_grad():  # acting needs no graph
        batch = env.rollout(step_limit, policy, break_when_any_done=True)
    batch["collector", "traj_ids"] = torch.full(batch.shape, traj_id, dtype=torch.long)
    return batch


def train_episode(
    env, policy, rb, learner, egreedy, episode: int, step_limit: int, sweeps: int, seconds=None, dyna=None,
    targets=True, refinement=None, explain=None,
):  # fmt: skip
    """One episode of training: collect it, store it (explained as it is written), with
    ``refinement`` refit the theory on every real transition so far and re-explain the stored
    ones with ``explain`` (the buffer's write transform), with ``dyna`` imagine episodes from the
    stored real states and store them too, replay, and anneal ε.
    Returns ``(data, first, steps)``: all stored transitions after the replay (with their latest
    targets, unless ``targets=False`` and the learner would pay for them), the index of this
    episode's first one, and its length. ``seconds``, a ``Counter``, accumulates the time of
    each phase (collect, explain, refine, imagine, replay) when given. Real episode ``e`` is
    trajectory ``e (1 + R)`` and its ``R`` imagined ones follow it."""
    if refinement is not None and explain is None:
        raise ValueError("train_episode: refinement needs explain, the buffer's write transform, to re-explain with")
    clock = time.perf_counter()

    def lap(name):
        nonlocal clock
        if seconds is not None:
            now = time.perf_counter()
            seconds[name] += now - clock
            clock = now

    batch = collect_episode(env, policy, step_limit, episode * (1 + (dyna.rollouts if dyna else 0)))
    lap("collect")
    first = len(rb)
    rb.extend(batch if dyna is None else DynaImagination.mark_real(batch))  # explained (E1-E3) as it is written
    lap("explain")
    if refinement is not None:
        refinement.refine(real_transitions(rb))
        TheoryRefinement.reexplain(rb, explain)  # no stale explanations: all under the refined theory
        lap("refine")
    if dyna is not None:
        dyna.extend(rb, epsilon=float(egreedy.eps))
        lap("imagine")
    data = learner.replay(rb, sweeps, targets=targets)
    egreedy.step()
    lap("replay")
    return data, first, batch.numel()


def real_transitions(rb) -> TensorDictBase:
    """The stored real transitions (Dyna's imagined ones left out)."""
    data = rb[: len(rb)]
    if DynaImagination.IMAGINED in data.keys(True):
        data = data[~data[DynaImagination.IMAGINED].reshape(-1)]
    return data


def theory_task(cfg: DictConfig) -> dict:
    """The task the theory was trained on: ``theory.task``, or the run's own task when null."""
    own = cfg.theory.get("task")
    return OmegaConf.to_container(cfg.task if own is None else own)


def make_env_and_theory(cfg: DictConfig):
    task = OmegaConf.to_container(cfg.task)
    env = make_env(seed=cfg.seed, **task)
    theory = load_theory(cfg.theory, cfg.theory_size, theory_task(cfg), progress=cfg.progress)
    return task, env, theory
