"""EBNN's *explain* step and LOB* weighting as TorchRL transforms (E1-E3).

Both are thin: they move tensordict keys and call :mod:`ebnn_rl.functional` and
:meth:`ebnn_rl.models.ActionModels.explain`.
"""

from __future__ import annotations

import dataclasses

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey, unravel_key
from torchrl.data import Composite, Unbounded
from torchrl.envs.transforms import Transform

from ebnn_rl import functional as F
from ebnn_rl import keys
from ebnn_rl._utils import require
from ebnn_rl.models import ActionModels


class _KeyedTransform(Transform):
    """A transform whose keys live in an ``_AcceptedKeys`` dataclass, renamable by ``set_keys``."""

    _AcceptedKeys: type

    def _init_keys(self) -> None:
        self.tensor_keys = self._AcceptedKeys()
        self._sync_keys()

    def set_keys(self, **kwargs: NestedKey) -> _KeyedTransform:
        """Renames keys, e.g. ``set_keys(accuracy=("ebnn", "c"))``; unknown names are refused."""
        fields = {f.name for f in dataclasses.fields(self._AcceptedKeys)}
        unknown = set(kwargs) - fields
        if unknown:
            raise KeyError(f"{type(self).__name__} has no keys {sorted(unknown)}; accepted: {sorted(fields)}")
        self.tensor_keys = dataclasses.replace(self.tensor_keys, **{k: unravel_key(v) for k, v in kwargs.items()})
        self._sync_keys()
        return self

    def _get(self, tensordict: TensorDictBase, key: NestedKey) -> torch.Tensor:
        return require(tensordict, key, self)


class ModelJacobianExplainer(_KeyedTransform):
    """E1 and E2: post-facto prediction of every transition with the domain theory, the
    Jacobians of the prediction at the observed state, and the one-step accuracy ``c_t``.

    For each transition ``(s_t, a_t, r_t, s_{t+1})`` writes ``ŝ_{t+1} = M_{a_t}(s_t)``,
    ``r̂_t``, ``J_t = ∂M_{a_t}/∂s (s_t)``, ``ρ_t = ∂r̂_{a_t}/∂s (s_t)`` and
    ``c_t = clamp(1 − e_t / e_max, 0, 1)`` with ``e_t = ‖(ŝ_{t+1} − s_{t+1})/σ_s‖ + |r̂_t − r_t|/σ_r``.
    The explanations are constants for learning: no gradient flows into the models.

    Where it runs:

    * on a collected trajectory or a replay-buffer sample (``forward``, i.e. ``explainer(td)``):
      reads ``observation``, ``action`` and ``("next", "observation" / "reward")`` and writes
      the ``("ebnn", ...)`` keys beside ``action``, one per transition;
    * on a replay buffer at write time: ``rb.append_transform(explainer, invert=True)`` (episodes
      are explained once, when they are stored);
    * in a ``TransformedEnv`` (alone or in a ``Compose``): ``_step`` sees ``s_t`` and
      ``s_{t+1}`` and writes the explanation of the step *with the next observation*, i.e.
      under ``("next", "ebnn", ...)`` of a rollout, declared in the observation spec. After a
      reset, where no step has been explained, the entries are placeholders (zeros, and
      ``ŝ = s``).

    Args:
        action_models: the domain theory.
        max_prediction_error: ``e_max``, the error at which a step is no longer trusted.
        state_scale: ``σ_s``, a scalar or one per state entry.
        reward_scale: ``σ_r``.
    """

    @dataclasses.dataclass
    class _AcceptedKeys:
        observation: NestedKey = keys.OBSERVATION
        action: NestedKey = keys.ACTION
        reward: NestedKey = keys.REWARD
        predicted_observation: NestedKey = keys.PREDICTED_OBSERVATION
        predicted_reward: NestedKey = keys.PREDICTED_REWARD
        model_jacobian: NestedKey = keys.MODEL_JACOBIAN
        reward_gradient: NestedKey = keys.REWARD_GRADIENT
        accuracy: NestedKey = keys.ACCURACY

    def __init__(
        self,
        action_models: ActionModels,
        *,
        max_prediction_error: float,
        state_scale: float | torch.Tensor = 1.0,
        reward_scale: float = 1.0,
    ):
        super().__init__()
        if not isinstance(action_models, ActionModels):
            raise TypeError(f"action_models must be an ActionModels, got {type(action_models).__name__}")
        self.action_models = action_models
        self.error_kwargs = {
            "state_scale": torch.as_tensor(state_scale, dtype=torch.float32),
            "reward_scale": float(reward_scale),
            "angle_dims": action_models.angle_dims,
        }
        self.max_prediction_error = float(max_prediction_error)
        if not self.max_prediction_error > 0 or self.max_prediction_error == float("inf"):
            raise ValueError(f"max_prediction_error must be positive and finite, got {max_prediction_error!r}")
        if (self.error_kwargs["state_scale"] <= 0).any() or not self.error_kwargs["reward_scale"] > 0:
            raise ValueError(f"state_scale and reward_scale must be positive, got {state_scale!r}, {reward_scale!r}")
        self._init_keys()

    def _sync_keys(self) -> None:
        k = self.tensor_keys
        self.in_keys = [k.observation, k.action, ("next", k.observation), ("next", k.reward)]
        self.out_keys = [k.predicted_observation, k.predicted_reward, k.model_jacobian, k.reward_gradient, k.accuracy]

    def explain(self, observation, action, next_observation, reward) -> dict[NestedKey, torch.Tensor]:
        """E1 and E2 for a batch ``[*B]`` of transitions; returns ``{out_key: tensor}``."""
        dtype = self.action_models.in_mean.dtype
        observation, next_observation, reward = (x.to(dtype) for x in (observation, next_observation, reward))
        F._check_finite(observation=observation, next_observation=next_observation, reward=reward)
        pred_obs, pred_rew, jac, rho = self.action_models.explain(observation, action)
        accuracy = F.one_step_accuracy(
            (pred_obs, pred_rew), (next_observation, reward), self.max_prediction_error, **self.error_kwargs
        )
        return dict(zip(self.out_keys, (pred_obs, pred_rew, jac, rho, accuracy)))

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        out = self.explain(*(self._get(tensordict, key) for key in self.in_keys))
        for key, value in out.items():
            tensordict.set(key, value)
        return tensordict

    # A replay buffer's inverted transform (and a Compose around it) calls `_call` on whole
    # transitions; in an env, `_step` below is used instead.
    _call = forward

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        k = self.tensor_keys
        out = self.explain(
            self._get(tensordict, k.observation),
            self._get(tensordict, k.action),
            self._get(next_tensordict, k.observation),
            self._get(next_tensordict, k.reward),
        )
        for key, value in out.items():
            next_tensordict.set(key, value)
        return next_tensordict

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        obs = self._get(tensordict_reset, self.tensor_keys.observation)
        dtype, d = self.action_models.in_mean.dtype, self.action_models.obs_dim
        lead = obs.shape[:-1]
        zeros = {key: obs.new_zeros(*lead, *shape, dtype=dtype) for key, shape in zip(self.out_keys, self._shapes(d))}
        zeros[self.tensor_keys.predicted_observation] = obs.to(dtype).clone()
        for key, value in zeros.items():
            tensordict_reset.set(key, value)
        return tensordict_reset

    @staticmethod
    def _shapes(d: int) -> tuple[tuple[int, ...], ...]:
        return (d,), (1,), (d, d), (d,), (1,)

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        d, dtype = self.action_models.obs_dim, self.action_models.in_mean.dtype
        batch = observation_spec.shape
        for key, shape in zip(self.out_keys, self._shapes(d)):
            observation_spec[key] = Unbounded(shape=(*batch, *shape), dtype=dtype, device=observation_spec.device)
        return observation_spec


class AccuracyWeighting(_KeyedTransform):
    """E3: the slope weight ``C_t`` of every step, over whole episodes.

    ``mode="lob"``: LOB*, ``C_t = ∏_{k=t}^{t_end} c_k`` (:func:`ebnn_rl.functional.n_step_accuracy`);
    ``mode="uniform"``: ``C_t = 1`` (slopes always trusted, the paper's Fig. 4b);
    ``mode="none"``: ``C_t = 0`` (slopes unused: purely inductive learning).

    It needs the future of every step, so it runs on collected trajectories and replay buffers
    (``[*B, T]`` with time last, or a flat ``"cat"`` batch delimited by ``("next", "done")``),
    not inside an env.
    """

    MODES = ("lob", "uniform", "none")

    @dataclasses.dataclass
    class _AcceptedKeys:
        accuracy: NestedKey = keys.ACCURACY
        done: NestedKey = keys.DONE
        slope_weight: NestedKey = keys.SLOPE_WEIGHT

    def __init__(self, mode: str = "lob"):
        super().__init__()
        if mode not in self.MODES:
            raise ValueError(f"mode must be one of {self.MODES}, got {mode!r}")
        self.mode = mode
        self._init_keys()

    def _sync_keys(self) -> None:
        k = self.tensor_keys
        self.in_keys = [k.accuracy, ("next", k.done)]
        self.out_keys = [k.slope_weight]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        k = self.tensor_keys
        accuracy = self._get(tensordict, k.accuracy)
        if self.mode == "lob":
            done = self._get(tensordict, ("next", k.done))
            weight = F.n_step_accuracy(accuracy, done, time_dim=_time_dim(tensordict) - tensordict.ndim - 1)
        else:
            weight = torch.full_like(accuracy, 1.0 if self.mode == "uniform" else 0.0)
        tensordict.set(k.slope_weight, weight)
        return tensordict

    _IN_ENV = (
        "AccuracyWeighting needs whole episodes: apply it to collected trajectories or a replay buffer, "
        "not inside an env"
    )

    def _step(self, tensordict, next_tensordict):
        raise RuntimeError(self._IN_ENV)

    def transform_observation_spec(self, observation_spec):
        raise RuntimeError(self._IN_ENV)

    _call = forward  # what a replay buffer's inverted transform calls on written episodes


def _time_dim(tensordict: TensorDictBase) -> int:
    """The batch dim named ``"time"``, else the last one (TorchRL's convention)."""
    if tensordict._has_names():
        names = tensordict.names
        if "time" in names:
            return names.index("time")
    return tensordict.ndim - 1
