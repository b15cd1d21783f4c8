"""Model-based baselines on the same domain theory as EBNN: depth-``n`` lookahead and Dyna.

The paper sets EBNN apart from "other model-based approaches to robot learning, such as Sutton's
DYNA architecture" (Mitchell & Thrun 1993, section 4). These are those approaches, built on the
same per-action models ``M_a: s -> (s', r)`` (any module ``model(observation, action_index) ->
(next_observation, reward)``, e.g. :class:`~ebnn_rl.models.ActionModels`), so that the three
ways of using a theory can be compared on equal terms:

* :func:`lookahead_action_values` / :class:`LookaheadPolicy`: act on a depth-``n`` search
  through the theory, the learned Q at the leaves (``n = 0`` is the greedy policy; a zero Q is
  pure planning);
* :class:`DynaImagination`: imagined transitions rolled out through the theory from visited
  states, written to the replay buffer beside the real ones (Sutton 1990).

How an imagined step ends: the theory has no termination head, and in this task (as in the
paper's) a reward is non-zero exactly on the step that ends an episode (+1 at the goal, −1 on a
collision), so a predicted reward with ``|r̂| >= terminal_reward`` ends the imagined episode as
*terminated* (a task's rule, so no default here: the recipe's ``planner.terminal_reward`` is 0.5,
halfway); a rollout that reaches its horizon first is *truncated*
(bootstrapped from Q by the TD(λ) targets, like a real episode cut at its step limit).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import torch
from tensordict import NestedKey, TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase

from ebnn_rl import keys
from ebnn_rl._utils import renamed_keys

__all__ = ["DynaImagination", "LookaheadPolicy", "lookahead_action_values", "predicted_terminal"]

Model = Callable[[torch.Tensor, torch.Tensor], tuple[torch.Tensor, torch.Tensor]]


def predicted_terminal(reward: torch.Tensor, terminal_reward: float) -> torch.Tensor:
    """``τ = 1[|r̂| >= terminal_reward]``: whether a predicted step ends its episode (bool, like ``reward``)."""
    if not terminal_reward > 0:
        raise ValueError(f"terminal_reward must be positive, got {terminal_reward!r}")
    return reward.abs() >= terminal_reward


@torch.no_grad()
def lookahead_action_values(
    model: Model,
    action_values: Callable[[torch.Tensor], torch.Tensor],
    observation: torch.Tensor,
    depth: int,
    *,
    gamma: float,
    num_actions: int,
    terminal_reward: float,
) -> torch.Tensor:
    """Depth-``n`` lookahead through the theory, the learned Q at the leaves:

        Q_0(s, a) = Q(s, a)
        Q_n(s, a) = r̂_a(s) + γ (1 − τ_a(s)) max_a' Q_{n−1}(M_a(s), a'),   τ_a(s) = 1[|r̂_a(s)| >= terminal_reward]

    (every action expanded at every level: ``A^n`` leaves per state). ``observation [*B, d]``,
    ``action_values: [N, d] -> [N, A]``; returns ``[*B, A]``.
    """
    if not isinstance(depth, int) or depth < 0:
        raise ValueError(f"depth must be a non-negative integer, got {depth!r}")
    if not 0 <= gamma <= 1:
        raise ValueError(f"gamma must be in [0, 1], got {gamma!r}")
    if observation.dim() < 1:
        raise ValueError(f"observation must be [*B, d], got shape {tuple(observation.shape)}")
    batch, d = observation.shape[:-1], observation.shape[-1]
    flat = observation.reshape(-1, d)
    values = _lookahead(model, action_values, flat, depth, gamma, num_actions, terminal_reward)
    return values.reshape(*batch, num_actions)


def _lookahead(model, action_values, obs, depth, gamma, num_actions, terminal_reward) -> torch.Tensor:
    if depth == 0:
        values = action_values(obs)
        if values.shape != (len(obs), num_actions):
            raise ValueError(f"action_values must return [N, {num_actions}], got shape {tuple(values.shape)}")
        return values
    n = len(obs)
    every = obs.repeat_interleave(num_actions, 0)  # [N * A, d]: each state under each action
    index = torch.arange(num_actions, device=obs.device).repeat(n)
    nxt, reward = model(every, index)
    reward = reward.reshape(n * num_actions)
    ends = predicted_terminal(reward, terminal_reward)
    leaf = _lookahead(model, action_values, nxt, depth - 1, gamma, num_actions, terminal_reward).amax(-1)
    return (reward + gamma * (~ends).to(reward.dtype) * leaf).reshape(n, num_actions)


class LookaheadPolicy(TensorDictModuleBase):
    """The greedy policy on :func:`lookahead_action_values`: writes ``action_value [*B, A]`` and a
    one-hot ``action`` (``QValueModule``'s keys), so TorchRL's ``EGreedyModule`` can follow it.

    Args:
        model: the theory, ``(observation [N, d], action index [N]) -> (next [N, d], reward [N, 1])``.
        action_values: the learned Q, ``[N, d] -> [N, A]`` (a zero function: pure planning).
        depth: search depth ``n`` (0: the greedy policy on ``action_values`` itself).
        gamma: discount of the predicted rewards.
        num_actions: ``A``.
        terminal_reward: ``|r̂|`` at which a predicted step ends the episode.
    """

    def __init__(self, model, action_values, depth: int, *, gamma: float, num_actions: int, terminal_reward: float):
        super().__init__()
        if not isinstance(depth, int) or depth < 0:
            raise ValueError(f"depth must be a non-negative integer, got {depth!r}")
        self.model, self.action_values = model, action_values
        self.depth, self.gamma, self.num_actions, self.terminal_reward = depth, gamma, num_actions, terminal_reward
        self.in_keys, self.out_keys = [keys.OBSERVATION], [keys.ACTION_VALUE, keys.ACTION]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        values = self.values(tensordict.get(keys.OBSERVATION))
        tensordict.set(keys.ACTION_VALUE, values)
        tensordict.set(keys.ACTION, torch.nn.functional.one_hot(values.argmax(-1), self.num_actions))
        return tensordict

    def values(self, observation: torch.Tensor) -> torch.Tensor:
        return lookahead_action_values(
            self.model, self.action_values, observation, self.depth,
            gamma=self.gamma, num_actions=self.num_actions, terminal_reward=self.terminal_reward,
        )  # fmt: skip


class DynaImagination:
    """Dyna's imagined experience: ``rollouts`` episodes of at most ``horizon`` steps through the
    theory, each from a state drawn uniformly from ``starts``, actions ε-greedy on the current
    ``action_values``. Returned flat in the layout of a real rollout (``observation``, one-hot
    ``action``, ``("next", ...)`` with ``reward``, ``done``, ``terminated``, ``truncated``), each
    imagined episode its own trajectory id from ``first_traj_id`` on, and ``imagined`` set, so
    that :meth:`extend` can put it into the same replay buffer as the real episodes and train the
    same learner on both with the same TD(λ) targets. Keys are renamable with :meth:`set_keys`.

    Randomness (start states, ε, actions) comes from ``generator`` (on the starts' device), or,
    when it is ``None``, from torch's global generator (the training recipe's choice: it
    checkpoints that one, so a resumed run imagines the same episodes). Every tensor is made on
    the starts' device, so a theory and Q on an accelerator imagine there.

    Args:
        model: the theory, ``(observation [N, d], action index [N]) -> (next [N, d], reward [N, 1])``.
        action_values: the learned Q, ``[N, d] -> [N, A]``.
        rollouts, horizon: imagined episodes per call, and their most steps.
        num_actions: ``A``.
        terminal_reward: ``|r̂|`` at which a predicted step ends its episode (the task's rule: see
            the module's docstring).
        generator: a ``torch.Generator`` to draw from, or ``None`` (torch's global one).
        trust: ``None`` (Dyna: every rollout kept), or ``observation [N, d] -> c [N, 1]`` (a
            :class:`~ebnn_rl.gating.TheoryTrust`): each rollout is kept with probability ``c`` of
            its start state, and where the trust says it trusts nothing (``trusts_nothing()``)
            nothing is drawn at all, so the run's random numbers are those of a run without Dyna.
    """

    @dataclasses.dataclass
    class _AcceptedKeys:
        observation: NestedKey = keys.OBSERVATION
        action: NestedKey = keys.ACTION
        traj_ids: NestedKey = keys.TRAJ_IDS
        imagined: NestedKey = ("dyna", "imagined")
        reward: NestedKey = keys.REWARD
        done: NestedKey = keys.DONE
        terminated: NestedKey = keys.TERMINATED
        truncated: NestedKey = "truncated"

    IMAGINED = _AcceptedKeys.imagined  # the default key; an instance's own is ``tensor_keys.imagined``

    def __init__(
        self, model, action_values, *, rollouts: int, horizon: int, num_actions: int, terminal_reward: float,
        generator: torch.Generator | None = None, trust=None,
    ):  # fmt: skip
        for name, value in (("rollouts", rollouts), ("horizon", horizon), ("num_actions", num_actions)):
            if not isinstance(value, int) or value < 1:
                raise ValueError(f"{name} must be a positive integer, got {value!r}")
        predicted_terminal(torch.zeros(1), terminal_reward)  # checks it
        if generator is not None and not isinstance(generator, torch.Generator):
            raise TypeError(f"generator must be a torch.Generator or None, got {type(generator).__name__}")
        self.model, self.action_values = model, action_values
        self.rollouts, self.horizon = rollouts, horizon
        self.num_actions, self.terminal_reward, self.generator = num_actions, terminal_reward, generator
        self.trust = trust
        self.tensor_keys = self._AcceptedKeys()

    def set_keys(self, **kwargs: NestedKey) -> DynaImagination:
        """Renames keys, e.g. ``set_keys(imagined="is_imagined")``; unknown names are refused."""
        self.tensor_keys = renamed_keys(self, self.tensor_keys, **kwargs)
        return self

    @torch.no_grad()
    def __call__(self, starts: torch.Tensor, epsilon: float, first_traj_id: int) -> TensorDict:
        if starts.dim() != 2 or not len(starts):
            raise ValueError(f"starts must be a non-empty [N, d] tensor of visited states, got {tuple(starts.shape)}")
        if not 0 <= epsilon <= 1:
            raise ValueError(f"epsilon must be in [0, 1], got {epsilon!r}")
        if self.generator is not None and self.generator.device != starts.device:
            raise ValueError(f"generator is on {self.generator.device}, the starts on {starts.device}: use one device")
        device = starts.device
        if self.trust is not None and self.trust.trusts_nothing():
            return self._layout([], first_traj_id, starts)
        obs = starts[torch.randint(len(starts), (self.rollouts,), generator=self.generator, device=device)]
        if self.trust is not None:  # a rollout from s kept with probability c(s)
            keep = torch.rand(len(obs), generator=self.generator, device=device) < self.trust(obs).reshape(-1)
            obs = obs[keep]
            if not len(obs):
                return self._layout([], first_traj_id, starts)
        alive = torch.ones(len(obs), dtype=torch.bool, device=device)
        steps = []
        for t in range(self.horizon):
            action = self._act(obs, epsilon)
            nxt, reward = self.model(obs, action)
            ends = predicted_terminal(reward, self.terminal_reward).reshape(-1)
            last = ends | (t == self.horizon - 1)
            steps.append((obs, action, nxt, reward.reshape(-1, 1), ends, last, alive.clone()))
            alive &= ~last
            obs = nxt
            if not alive.any():
                break
        return self._layout(steps, first_traj_id, starts)

    def _act(self, obs: torch.Tensor, epsilon: float) -> torch.Tensor:
        greedy = self.action_values(obs).argmax(-1)
        g, n, device = self.generator, len(obs), obs.device
        explore = torch.rand(n, generator=g, device=device) < epsilon
        return torch.where(explore, torch.randint(self.num_actions, (n,), generator=g, device=device), greedy)

    def _layout(self, steps, first_traj_id: int, starts: torch.Tensor) -> TensorDict:
        """``[rollouts, T]`` steps -> the valid ones, flat, each rollout's steps in order (none: an
        empty batch with every key)."""
        if not steps:  # obs, action, next obs, reward, ends, last, valid of no rollout
            none = starts[:0]
            flag = torch.zeros(0, dtype=torch.bool, device=none.device)
            steps = [(none, flag.long(), none, none[:, :1], flag, flag, flag)]
        obs, action, nxt, reward, ends, last, valid = (torch.stack(x, 1) for x in zip(*steps))
        ids = (first_traj_id + torch.arange(len(obs), device=obs.device)).unsqueeze(1).expand_as(valid)
        k = self.tensor_keys
        td = TensorDict(batch_size=valid.shape, device=obs.device)
        td.set(k.observation, obs)
        td.set(k.action, torch.nn.functional.one_hot(action, self.num_actions))
        td.set(k.traj_ids, ids)
        td.set(k.imagined, torch.ones_like(valid))
        td.set(("next", k.observation), nxt)
        td.set(("next", k.reward), reward)
        td.set(("next", k.done), last.unsqueeze(-1))
        td.set(("next", k.terminated), ends.unsqueeze(-1))
        td.set(("next", k.truncated), (last & ~ends).unsqueeze(-1))
        return td[valid]  # row-major: rollout by rollout, each in time order

    def extend(self, rb, epsilon: float) -> int:
        """Imagines ``rollouts`` episodes from the real states stored in ``rb`` (those not marked
        ``imagined``) and appends them to it, their trajectory ids after every stored one; returns
        how many imagined transitions were added. The real episodes must carry ``imagined`` too
        (``False``: see :meth:`mark_real`), as a replay buffer's storage holds one set of keys."""
        if not len(rb):
            raise ValueError("the replay buffer holds no real transitions to imagine from")
        data = rb[: len(rb)]
        if self.tensor_keys.imagined not in data.keys(True):
            raise KeyError(
                f"stored transitions lack {self.tensor_keys.imagined!r}: mark real episodes with mark_real() first"
            )
        starts = self.real(data)[self.tensor_keys.observation]
        imagined = self(starts, epsilon, int(data[self.tensor_keys.traj_ids].max()) + 1)
        if imagined.batch_size.numel():
            rb.extend(imagined)
        return imagined.batch_size.numel()

    def real(self, data: TensorDictBase) -> TensorDictBase:
        """The real transitions of ``data`` (all of them where none is marked ``imagined``)."""
        key = self.tensor_keys.imagined
        return data[~data[key].reshape(-1)] if key in data.keys(True) else data

    def mark_real(self, episode: TensorDictBase) -> TensorDictBase:
        """Sets ``imagined = False`` on a real episode before it is stored beside imagined ones."""
        episode.set(self.tensor_keys.imagined, torch.zeros(episode.shape, dtype=torch.bool, device=episode.device))
        return episode
