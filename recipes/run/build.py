"""A training run's parts, built once from its config: :func:`build` returns them all (env and
theory, explanation, replay buffer, learner, greedy and exploring policies, Dyna, refinement,
evaluator); the run (``recipes/run/loop.py``), the episode step (``episode.py``) and the
benchmarks take them from there. The factories below are the only code that reads the config."""

from __future__ import annotations

import dataclasses

import torch
from omegaconf import DictConfig, OmegaConf
from tensordict.nn import TensorDictSequential
from torchrl.data import LazyTensorStorage, SliceSampler, TensorDictReplayBuffer
from torchrl.envs import Compose
from torchrl.modules import EGreedyModule

from ebnn_rl.gating import GatedPolicy, TheoryTrust
from ebnn_rl.planning import DynaImagination, LookaheadPolicy
from ebnn_rl.refinement import TheoryRefinement
from ebnn_rl.transforms import AccuracyWeighting, ModelJacobianExplainer
from envs import navigation
from envs.evaluation import Evaluator
from envs.navigation import NUM_ACTIONS
from envs.torchrl_env import NavigationEnv, make_env
from envs.transitions import collect_transitions
from recipes.run.learners import LocalQuadraticLearner, MLPLearner, uses_curvature
from recipes.theories import load_theory


@dataclasses.dataclass
class Components:
    """Everything a run holds, built once by :func:`build`."""

    task: dict  # the run's task (``cfg.task`` as a dict)
    env: NavigationEnv
    theory: object  # the domain theory (``ActionModels``)
    explain: Compose  # the replay buffer's write transform: explainer, then the slope weights
    rb: TensorDictReplayBuffer
    learner: LocalQuadraticLearner | MLPLearner
    greedy: object  # the greedy policy (the learner's, or lookahead's)
    action_values: object  # observation -> Q of each action, as the greedy policy ranks them
    policy: TensorDictSequential  # the greedy policy under ε-greedy exploration
    egreedy: EGreedyModule
    step_limit: int
    evaluator: Evaluator  # the test (or validation) starts' success rate
    dyna: DynaImagination | None = None  # planner=dyna (or gated)
    trust: TheoryTrust | None = None  # planner=gated: the theory's measured trust per state
    refinement: TheoryRefinement | None = None  # refinement=online
    held_out: object = None  # with refinement: the task's held-out transitions, to score the refined theory


def build(cfg: DictConfig) -> Components:
    """A run's components from its (composed, checked) config, in the order the run has always
    drawn its random numbers: the theory (trained first if missing), then ``torch.manual_seed``,
    then everything that draws from torch's RNG."""
    task, env, theory = make_env_and_theory(cfg)
    torch.manual_seed(cfg.seed)  # after the theory, which may or may not have been trained just now
    explain = make_explain(cfg, theory)
    rb = make_replay_buffer(cfg, explain)
    refinement = make_refinement(cfg, theory, theory_task(cfg))
    held_out = None
    if refinement is not None:
        held_out = collect_transitions(cfg.theory.held_out_per_action, cfg.theory.seed, stream="held_out", **task)
    learner = make_learner(cfg, env.action_spec)
    trust = make_trust(cfg, explain)
    greedy, action_values = make_greedy(cfg, learner, theory, trust)
    policy, egreedy = make_exploration(cfg, greedy, env.action_spec)
    dyna = make_dyna(cfg, learner, theory, trust)
    return Components(
        task=task, env=env, theory=theory, explain=explain, rb=rb, learner=learner, greedy=greedy,
        action_values=action_values, policy=policy, egreedy=egreedy,
        step_limit=navigation.task_config(**task)["step_limit"], evaluator=make_evaluator(cfg, task), dyna=dyna,
        refinement=refinement, held_out=held_out, trust=trust,
    )  # fmt: skip


def make_evaluator(cfg: DictConfig, task: dict) -> Evaluator:
    """The greedy policy's success rate on ``evaluation.test_starts`` starts of the chosen split."""
    arena = {k: v for k, v in task.items() if k in navigation.Arena.__dataclass_fields__}
    e = cfg.evaluation
    return Evaluator(task, navigation.start_poses(e.test_starts, e.test_seed, split=e.split, **arena))


# -------------------------------------------------------------------------------- factories


def make_explain(cfg: DictConfig, theory) -> Compose:
    """E1-E3 for episodes as they are stored: the explainer, then LOB* (or the chosen) weights."""
    explainer = ModelJacobianExplainer(
        theory,
        max_prediction_error=cfg.explain.max_prediction_error,
        state_scale=torch.tensor(list(cfg.explain.state_scale)),
        reward_scale=cfg.explain.reward_scale,
        curvature=uses_curvature(cfg),
    )
    return Compose(explainer, AccuracyWeighting(cfg.weighting, curvature=uses_curvature(cfg)))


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


def make_trust(cfg: DictConfig, explain: Compose) -> TheoryTrust | None:
    """``planner=gated``: the theory's trust per state, measured by the explainer's own E2 error
    on the stored real steps (fitted by the episode step); else ``None``."""
    if cfg.planner.name != "gated":
        return None
    c = cfg.planner
    return TheoryTrust(
        explain[0],
        max_error=c.trust_error,
        full_trust_error=c.full_trust_error,
        neighbours=c.trust_neighbours,
        feature_scale=torch.tensor(list(c.trust_scale)),
        terminal_max_error=c.get("terminal_trust_error"),
        terminal_full_trust_error=c.get("terminal_full_trust_error", 0.0),
        prior_trust=c.prior_trust,
        measure=c.trust_measure,
    )


def make_greedy(cfg: DictConfig, learner, theory, trust: TheoryTrust | None = None):
    """The greedy policy and its action values: the learner's own, or (``planner=lookahead``) a
    depth-``n`` search through the theory with the learner's Q at the leaves, or
    (``planner=gated``) that search where ``trust`` says the theory holds."""
    c = cfg.planner
    common = dict(gamma=cfg.gamma, num_actions=NUM_ACTIONS, terminal_reward=c.get("terminal_reward"))
    if c.name == "lookahead":
        policy = LookaheadPolicy(theory, learner.action_values, c.depth, **common)
    elif c.name == "gated":
        policy = GatedPolicy(theory, learner.action_values, trust, c.depth, **common)
    else:
        return learner.greedy, learner.action_values
    return policy, policy.values


def make_dyna(cfg: DictConfig, learner, theory, trust: TheoryTrust | None = None) -> DynaImagination | None:
    """Dyna's imagined episodes through the theory (``planner=dyna``; ``gated``: each rollout kept
    with the trust of its start), else ``None``."""
    c = cfg.planner
    if c.name not in ("dyna", "gated"):
        return None
    return DynaImagination(
        theory, learner.action_values, rollouts=c.rollouts, horizon=c.horizon, num_actions=NUM_ACTIONS,
        terminal_reward=c.terminal_reward if c.name == "dyna" else c.dyna_terminal_reward, trust=trust,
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


def theory_task(cfg: DictConfig) -> dict:
    """The task the theory was trained on: ``theory.task``, or the run's own task when null."""
    own = cfg.theory.get("task")
    return OmegaConf.to_container(cfg.task if own is None else own)


def make_env_and_theory(cfg: DictConfig):
    task = OmegaConf.to_container(cfg.task)
    env = make_env(seed=cfg.seed, **task)
    theory = load_theory(cfg.theory, cfg.theory_size, theory_task(cfg), progress=cfg.progress)
    return task, env, theory
