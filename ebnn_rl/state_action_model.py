"""A domain theory over real-valued actions: one network ``M(s, a) -> (s', r)``.

The discrete theory (:class:`~ebnn_rl.models.ActionModels`) is one network per action; a
continuous action cannot index networks, so here the action is an input beside the (encoded)
state. Everything else is as there: ``tanh`` layers, increments ``s' = s + Δ(s, a)`` with
bearings entering as ``(cos θ, sin θ)`` and leaving wrapped, normalisation buffers set from the
training data, a Gaussian weight prior that shrinks as ``1/n`` (MAP), a fixed Adam budget with a
cosine schedule. Its explanation (E1 with the action's slopes, ``Jᵃ = ∂ŝ'/∂a``, ``ρᵃ = ∂r̂/∂a``)
is :func:`ebnn_rl.functional.state_action_explanation` by forward mode.
"""

from __future__ import annotations

import itertools
import math
import os
from collections.abc import Sequence

import torch
from tensordict import TensorDictBase
from torch import nn

from ebnn_rl import functional as F
from ebnn_rl.functional import check_angle_dims
from ebnn_rl.io import atomic_write
from ebnn_rl.models import (
    _STD_FLOOR,
    _check_budget,
    _check_finite_weights,
    _check_sizes,
    _encode_angles,
    _unpack,
    _wrap_entries,
    adam_cosine,
)

__all__ = ["StateActionModel"]

_FORMAT, _FORMAT_VERSION = "ebnn_rl.StateActionModel", 1


class StateActionModel(nn.Module):
    """``M(s, a) -> (ŝ', r̂)`` for ``s [*B, d]`` and real-valued ``a [*B, m]``.

    Args:
        obs_dim: ``d``.
        action_dim: ``m``.
        hidden: hidden units per ``tanh`` layer (an int for one layer).
        angle_dims: state entries that are angles in (−π, π].
    """

    def __init__(self, obs_dim: int, action_dim: int, hidden: int | Sequence[int] = 32, angle_dims=()):
        super().__init__()
        hidden = tuple(hidden) if isinstance(hidden, Sequence) else (hidden,)
        _check_sizes(obs_dim=obs_dim, action_dim=action_dim, hidden=hidden)
        self.angle_dims = check_angle_dims(angle_dims, obs_dim)
        self.obs_dim, self.action_dim, self.hidden = obs_dim, action_dim, hidden
        in_dim = obs_dim + len(self.angle_dims) + action_dim
        sizes = (in_dim, *hidden, obs_dim + 1)
        layers = []
        for i, o in itertools.pairwise(sizes):
            layers += [nn.Linear(i, o), nn.Tanh()]
        self.net = nn.Sequential(*layers[:-1])
        self.register_buffer("in_mean", torch.zeros(in_dim))
        self.register_buffer("in_std", torch.ones(in_dim))
        self.register_buffer("out_mean", torch.zeros(obs_dim + 1))
        self.register_buffer("out_std", torch.ones(obs_dim + 1))
        mask = torch.zeros(obs_dim, dtype=torch.bool)
        mask[list(self.angle_dims)] = True
        self.register_buffer("angle_mask", mask, persistent=False)
        self.metadata: dict = {}
        self.reset_parameters()

    def reset_parameters(self, generator: torch.Generator | None = None) -> None:
        for layer in self.net:
            if isinstance(layer, nn.Linear):  # Glorot-uniform, zero biases
                bound = math.sqrt(6.0 / (layer.in_features + layer.out_features))
                with torch.no_grad():
                    layer.weight.uniform_(-bound, bound, generator=generator)
                    layer.bias.zero_()

    def _inputs(self, observation: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        if observation.shape[-1:] != (self.obs_dim,) or action.shape != (*observation.shape[:-1], self.action_dim):
            raise ValueError(
                f"need observation [*B, {self.obs_dim}] and action [*B, {self.action_dim}], got "
                f"{tuple(observation.shape)} and {tuple(action.shape)}"
            )
        if not action.dtype.is_floating_point:
            raise ValueError(f"action must be real-valued, got dtype {action.dtype}")
        x = torch.cat([_encode_angles(observation, self.angle_mask, self.angle_dims), action.to(observation)], -1)
        return (x - self.in_mean) / self.in_std

    def forward(self, observation: torch.Tensor, action: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(ŝ' [*B, d], r̂ [*B, 1])``."""
        out = self.net(self._inputs(observation, action)) * self.out_std + self.out_mean
        return _wrap_entries(observation + out[..., :-1], self.angle_mask, self.angle_dims), out[..., -1:]

    def explain(self, observation: torch.Tensor, action: torch.Tensor):
        """E1: ``(ŝ', r̂, Jˢ, ρˢ, Jᵃ, ρᵃ)`` (:func:`ebnn_rl.functional.state_action_explanation`)."""
        return F.state_action_explanation(self, observation, action)

    def increments(self, observation: torch.Tensor, next_observation: torch.Tensor) -> torch.Tensor:
        """Regression targets ``s' − s``, angle entries wrapped to (−π, π]."""
        return _wrap_entries(next_observation - observation, self.angle_mask, self.angle_dims)

    def fit(
        self, transitions: TensorDictBase, *, steps: int = 3000, batch_size: int = 256, lr: float = 1e-2,
        prior: float = 1.0, seed: int = 0, progress: bool = False,
    ) -> StateActionModel:  # fmt: skip
        """Regression on ``transitions`` (``observation``, ``action [N, m]``, ``("next",
        "observation" / "reward")``): Adam, cosine schedule, ``steps`` minibatches of
        ``batch_size`` (all when fewer), loss the normalised squared error plus
        ``prior / n · ‖W‖²``. Fresh weights and normalisation; seeded."""
        _check_budget(steps=steps, batch_size=batch_size, lr=lr)
        if not (isinstance(prior, int | float) and 0 <= prior < math.inf):
            raise ValueError(f"prior must be a finite number >= 0, got {prior!r}")
        obs, act, nxt, rew = _unpack(transitions, self.obs_dim, self.in_mean)
        if act.shape != (len(obs), self.action_dim) or not act.dtype.is_floating_point:
            raise ValueError(
                f"transitions['action'] must be real-valued [N, {self.action_dim}], got {tuple(act.shape)}"
            )
        if not torch.isfinite(act).all():
            raise ValueError("transitions['action'] has NaN or inf entries")
        if len(obs) < 2:
            raise ValueError(f"fit needs at least 2 transitions, got {len(obs)}")
        generator = torch.Generator().manual_seed(seed)
        self.reset_parameters(generator)
        x = torch.cat([_encode_angles(obs, self.angle_mask, self.angle_dims), act.to(obs)], -1)
        y = torch.cat([self.increments(obs, nxt), rew], -1)
        spread = (x.std(0, correction=0).clamp_min(_STD_FLOOR), y.std(0, correction=0).clamp_min(_STD_FLOOR))
        stats = (x.mean(0), spread[0], y.mean(0), spread[1])
        for buffer, data in zip((self.in_mean, self.in_std, self.out_mean, self.out_std), stats):
            buffer.copy_(data)
        target = (y - self.out_mean) / self.out_std
        penalty = prior / len(obs)

        def step_loss():
            rows = torch.randint(len(obs), (batch_size,), generator=generator) if len(obs) > batch_size else slice(None)
            out = self.net(self._inputs(obs[rows], act[rows]))
            weights = sum(p.pow(2).sum() for n, p in self.net.named_parameters() if n.endswith("weight"))
            return (out - target[rows]).pow(2).mean() + penalty * weights

        adam_cosine(self.parameters(), step_loss, steps=steps, lr=lr, progress=progress)
        self.metadata["examples"] = len(obs)
        return self

    @torch.no_grad()
    def evaluate(self, transitions: TensorDictBase) -> dict[str, float]:
        """Held-out squared errors: ``state`` (mean over entries, angles wrapped) and ``reward``."""
        obs, act, nxt, rew = _unpack(transitions, self.obs_dim, self.in_mean)
        pred_obs, pred_rew = self(obs, act.reshape(len(obs), self.action_dim))
        return {
            "state": self.increments(nxt, pred_obs).pow(2).mean().item(),
            "reward": (pred_rew - rew).pow(2).mean().item(),
        }

    def save(self, path: str | os.PathLike) -> None:
        """Weights, config and metadata to ``path``, atomically."""
        config = {"obs_dim": self.obs_dim, "action_dim": self.action_dim, "hidden": list(self.hidden),
                  "angle_dims": list(self.angle_dims)}  # fmt: skip
        payload = {"format": _FORMAT, "version": _FORMAT_VERSION, "config": config, "metadata": self.metadata,
                   "state_dict": self.state_dict()}  # fmt: skip
        with atomic_write(path, "wb") as f:
            torch.save(payload, f)

    @classmethod
    def load(cls, path: str | os.PathLike) -> StateActionModel:
        """Loads a file written by :meth:`save`; ``ValueError`` for an unreadable or foreign one."""
        path = os.fspath(path)
        if not os.path.exists(path):
            raise FileNotFoundError(f"no state-action model file at {path}")
        try:
            payload = torch.load(path, map_location="cpu", weights_only=True)
        except Exception as err:
            raise ValueError(f"{path} is not a readable StateActionModel file (corrupt or truncated?): {err}") from None
        if (
            not isinstance(payload, dict)
            or payload.get("format") != _FORMAT
            or payload.get("version") != _FORMAT_VERSION
        ):
            raise ValueError(f"{path} is not a StateActionModel file of version {_FORMAT_VERSION}")
        model = cls(**payload["config"])
        try:
            model.load_state_dict(payload["state_dict"])
        except RuntimeError as err:  # weights of another shape than the file's own config
            raise ValueError(f"{path}'s weights do not fit its config {payload['config']}: {err}") from None
        _check_finite_weights(path, model)
        model.metadata = dict(payload.get("metadata", {}))
        return model
