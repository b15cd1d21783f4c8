"""What the losses check at their boundary, in one place: coefficients, the batch's keys, shapes
and values, importance weights and a theory's outputs. Shapes are always checked; values (NaN,
ranges) follow :func:`ebnn_rl.functional.value_checks`, so no check forces a device sync unless
asked to. Every error names the key or argument at fault."""

from __future__ import annotations

import contextlib
import numbers

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey

from ebnn_rl import functional as F


def coefficient(name: str, value) -> float:
    """``value`` as a float, or a ``ValueError`` unless it is a real number in ``[0, inf)``."""
    if not isinstance(value, numbers.Real) or isinstance(value, bool) or not 0 <= float(value) < float("inf"):
        raise ValueError(f"{name} must be a non-negative finite number, got {value!r}")
    return float(value)


def importance_weights(key: NestedKey, weights: torch.Tensor, steps: int) -> torch.Tensor:
    """TorchRL's importance weights (``priority_weight``): one per step, finite, ``>= 0``, with a
    positive sum (their weighted mean is ``Σ w ℓ / Σ w``: a zero sum is ``0 / 0``)."""
    if weights.numel() != steps:
        raise ValueError(f"{key!r} must hold one importance weight per step ({steps}), got shape "
                         f"{tuple(weights.shape)}")  # fmt: skip
    if F.checks_value(weights) and steps:
        if not (torch.isfinite(weights).all() and (weights >= 0).all() and weights.sum() > 0):
            raise ValueError(
                f"{key!r} must be finite and >= 0 with a positive sum, got min {weights.min().item():.3g}, "
                f"max {weights.max().item():.3g}, sum {weights.sum().item():.3g}"
            )
    return weights


def present(owner: object, tensordict: TensorDictBase, *keys: NestedKey) -> list[torch.Tensor]:
    """The tensors at ``keys``, or one ``KeyError`` naming every missing key and who needed it."""
    missing = [key for key in keys if tensordict.get(key, None) is None]
    if missing:
        raise KeyError(f"{type(owner).__name__} needs {missing} in the input tensordict")
    return [tensordict.get(key) for key in keys]


def transitions(owner: object, tensordict: TensorDictBase, k, *, real_actions: bool, flat: bool) -> None:
    """A batch of transitions as an actor-critic or value loss reads them: not empty, (``flat``)
    one batch dimension, the observation, action, next observation, reward, done and terminated
    keys present, each of its batch's shape and finite."""
    name = type(owner).__name__
    if tensordict.batch_size.numel() == 0:  # a mean over nothing is NaN: no loss to step on
        raise ValueError(f"{name} got an empty batch (shape {tuple(tensordict.shape)})")
    if flat and tensordict.batch_dims != 1:
        raise ValueError(f"{name} takes a flat batch of transitions [B], got {tuple(tensordict.batch_size)}")
    lead = tuple(tensordict.batch_size)
    keys = {"observation": k.observation, "action": k.action, "next_observation": ("next", k.observation),
            "reward": ("next", k.reward), "done": ("next", k.done), "terminated": ("next", k.terminated)}  # fmt: skip
    t = dict(zip(keys, present(owner, tensordict, *keys.values())))
    if t["observation"].shape[: len(lead)] != lead or t["observation"].ndim != len(lead) + 1:
        raise ValueError(f"{keys['observation']!r} must be {[*lead, 'd']}, got {tuple(t['observation'].shape)}")
    if t["next_observation"].shape != t["observation"].shape:
        raise ValueError(f"{keys['next_observation']!r} must be the observation's shape "
                         f"{tuple(t['observation'].shape)}, got {tuple(t['next_observation'].shape)}")  # fmt: skip
    for what in ("reward", "done", "terminated"):
        if tuple(t[what].shape) not in (lead, (*lead, 1)):
            raise ValueError(f"{keys[what]!r} must be {[*lead, 1]}, got {tuple(t[what].shape)}")
    if real_actions:
        action = t["action"]
        if not action.dtype.is_floating_point or action.ndim != len(lead) + 1 or action.shape[: len(lead)] != lead:
            raise ValueError(f"{keys['action']!r} must be real-valued {[*lead, 'm']}, got {action.dtype} "
                             f"{tuple(action.shape)}")  # fmt: skip
    F._check_finite(**{repr(keys[w]): t[w] for w in ("observation", "action", "next_observation", "reward")})


def unit_interval(key: NestedKey, value: torch.Tensor, steps: int) -> torch.Tensor:
    """A slope weight ``C_t``: one per step, in ``[0, 1]`` (LOB*'s product of accuracies)."""
    if value.numel() != steps:
        raise ValueError(f"{key!r} must hold one weight per step ({steps}), got shape {tuple(value.shape)}")
    F._check_unit_interval(**{repr(key): value})
    return value


def shaped(key: NestedKey, value: torch.Tensor, shape: tuple) -> torch.Tensor:
    """``value``, or a ``ValueError`` naming ``key`` unless it has ``shape`` (its values are the
    math's to check: :mod:`ebnn_rl.functional` checks what it is given)."""
    if tuple(value.shape) != tuple(shape):
        raise ValueError(f"{key!r} must have shape {tuple(shape)}, got {tuple(value.shape)}")
    return value


def model_outputs(owner: object, model, observation: torch.Tensor, action: torch.Tensor):
    """``model(observation, action)``'s ``(next_observation, reward)``, refused unless they are
    ``[*B, d]`` and ``[*B, 1]``, differentiable in the action and finite."""
    name = type(owner).__name__
    with _named_failure(lambda: f"{name}'s model, on observation {tuple(observation.shape)} and action "
                        f"{tuple(action.shape)}"):  # fmt: skip
        out = model(observation, action)
    if not (isinstance(out, tuple | list) and len(out) == 2 and all(isinstance(x, torch.Tensor) for x in out)):
        raise TypeError(f"{name}'s model must return (next_observation, reward), got {type(out).__name__}")
    nxt, reward = out
    lead = tuple(observation.shape[:-1])
    if nxt.shape != observation.shape or tuple(reward.shape) != (*lead, 1):
        raise ValueError(
            f"{name}'s model must return next_observation {tuple(observation.shape)} and reward {(*lead, 1)}, "
            f"got {tuple(nxt.shape)} and {tuple(reward.shape)}"
        )
    if action.requires_grad and not (nxt.requires_grad or reward.requires_grad):
        raise ValueError(f"{name}'s model must be differentiable in the action: neither output has a gradient")
    F._check_finite(**{f"{name}'s model's next_observation": nxt, f"{name}'s model's reward": reward})
    return nxt, reward


@contextlib.contextmanager
def networks_on(owner: object, tensordict: TensorDictBase, *keys: NestedKey):
    """Runs a loss's networks; a shape error inside them is re-raised naming the keys' shapes
    (torch says only ``mat1 and mat2 shapes cannot be multiplied``)."""

    def what() -> str:  # built only on failure: the hot path pays nothing for the message
        present = [key for key in keys if tensordict.get(key, None) is not None]
        shapes = [f"{key!r} {tuple(tensordict.get(key).shape)}" for key in present]
        return f"{type(owner).__name__}'s networks, on {', '.join(shapes)}"

    with _named_failure(what):
        yield


@contextlib.contextmanager
def _named_failure(what):
    """Re-raises a shape error inside the block as a ``ValueError`` saying what failed
    (``what``, a string or a function giving one)."""
    try:
        yield
    except RuntimeError as error:
        if "shape" not in str(error) and "size" not in str(error):
            raise
        what = what() if callable(what) else what
        raise ValueError(f"{what} failed (do the sizes match the networks'?): {error}") from error


def observations(owner: object, tensordict: TensorDictBase, key: NestedKey) -> None:
    """What an actor loss reads: a non-empty batch whose ``key`` is present and finite."""
    if tensordict.batch_size.numel() == 0:
        raise ValueError(f"{type(owner).__name__} got an empty batch (shape {tuple(tensordict.shape)})")
    (observation,) = present(owner, tensordict, key)
    F._check_finite(**{repr(key): observation})


class CheckedWeights:
    """A TorchRL loss whose importance weights are checked (:func:`importance_weights`) where
    they are read: the value and actor terms alike."""

    def _maybe_get_priority_weight(self, tensordict: TensorDictBase):
        weights = super()._maybe_get_priority_weight(tensordict)
        if weights is None:
            return None
        return importance_weights(self.tensor_keys.priority_weight, weights, tensordict.batch_size.numel())
