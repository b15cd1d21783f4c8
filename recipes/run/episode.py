"""One episode of a training run: collecting it with TorchRL's ``env.rollout`` and training on it
(store and explain, refine the theory, imagine, replay, anneal ε), on a run's :class:`Components`."""

from __future__ import annotations

import time
from collections import Counter

import torch
from tensordict import TensorDictBase
from torchrl.envs import ExplorationType, set_exploration_type

from ebnn_rl.refinement import TheoryRefinement
from recipes.run.build import Components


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


def fit_trust(c: Components) -> None:
    """``planner=gated``: the theory's trust measured anew on every stored real step."""
    stored = c.rb[: len(c.rb)]
    c.trust.fit(stored if c.dyna is None else c.dyna.real(stored))


def train_episode(
    c: Components, episode: int, sweeps: int, seconds: Counter | None = None, targets: bool = True
) -> tuple[TensorDictBase, int, int]:
    """Real episode ``episode`` of the run ``c``: collect it, store it (explained as it is
    written), with ``c.refinement`` refit the theory on every real transition so far and
    re-explain the stored ones, with ``c.trust`` measure the theory's trust on them, with
    ``c.dyna`` imagine episodes from the stored real states and store them too, replay
    ``sweeps`` times, and anneal ε. Real episode ``e`` is trajectory ``e (1 + R)`` and its
    ``R`` imagined ones follow it.

    Returns ``(data, first, steps)``: all stored transitions after the replay (with their latest
    targets, unless ``targets=False`` and the learner would pay for them), the index of this
    episode's first one, and its length. ``seconds`` accumulates the time of each phase
    (collect, explain, refine, trust, imagine, replay) when given."""
    clock = time.perf_counter()

    def lap(name):
        nonlocal clock
        if seconds is not None:
            now = time.perf_counter()
            seconds[name] += now - clock
            clock = now

    dyna, rb = c.dyna, c.rb
    batch = collect_episode(c.env, c.policy, c.step_limit, episode * (1 + (dyna.rollouts if dyna else 0)))
    lap("collect")
    first = len(rb)
    rb.extend(batch if dyna is None else dyna.mark_real(batch))  # explained (E1-E3) as it is written
    lap("explain")
    if c.refinement is not None:
        stored = rb[: len(rb)]
        c.refinement.refine(stored if dyna is None else dyna.real(stored))
        TheoryRefinement.reexplain(rb, c.explain)  # no stale explanations: all under the refined theory
        lap("refine")
    if c.trust is not None:
        fit_trust(c)
        lap("trust")
    if dyna is not None:
        dyna.extend(rb, epsilon=float(c.egreedy.eps))
        lap("imagine")
    data = c.learner.replay(rb, sweeps, targets=targets)
    c.egreedy.step()
    lap("replay")
    return data, first, batch.batch_size.numel()
