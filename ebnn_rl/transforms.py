"""EBNN's *explain* step and LOB* weighting as TorchRL transforms (E1-E3).

Both are thin: they move tensordict keys and call :mod:`ebnn_rl.functional` and
:meth:`ebnn_rl.models.ActionModels.explain`.
"""

from __future__ import annotations

import dataclasses
from functools import partial

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey, unravel_key
from torchrl.envs import EnvBase
from torchrl.envs.transforms import Compose, Transform

from ebnn_rl import functional as F
from ebnn_rl import keys
from ebnn_rl._utils import renamed_keys, require
from ebnn_rl.models import ActionModels
from ebnn_rl.state_action_model import StateActionModel

WEIGHTINGS = ("lob", "uniform", "none")  # how slopes are trusted: LOB*, always, never (AccuracyWeighting, EBNNLoss)


class _OffEnv(Transform):
    """A transform that refuses to run inside an env (alone or in a ``Compose``), saying why in
    ``_IN_ENV``: at ``append_transform`` / ``TransformedEnv(...)``, and at any step or reset."""

    _IN_ENV: str

    def set_container(self, container) -> None:
        if _in_env(container):
            raise RuntimeError(self._IN_ENV)
        super().set_container(container)

    def _step(self, tensordict, next_tensordict):
        raise RuntimeError(self._IN_ENV)

    def _reset(self, tensordict, tensordict_reset):
        raise RuntimeError(self._IN_ENV)

    def transform_observation_spec(self, observation_spec):
        raise RuntimeError(self._IN_ENV)


class _KeyedTransform(_OffEnv):
    """A transform whose keys live in an ``_AcceptedKeys`` dataclass, renamable by ``set_keys``."""

    _AcceptedKeys: type

    def _init_keys(self) -> None:
        self.tensor_keys = self._AcceptedKeys()
        self._sync_keys()

    def set_keys(self, **kwargs: NestedKey) -> _KeyedTransform:
        """Renames keys, e.g. ``set_keys(accuracy=("ebnn", "c"))``; unknown names are refused."""
        self.tensor_keys = renamed_keys(self, self.tensor_keys, **kwargs)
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

    Where it runs (DESIGN section 5, "Placements"):

    * on a collected trajectory (``explainer(td)``): reads ``observation``, ``action`` and
      ``("next", "observation" / "reward")`` and writes the ``("ebnn", ...)`` keys beside
      ``action``, one per transition; flat (``"cat"``) or ``[B, T]``. A padded ``[B, T]`` batch
      (a collector's default ``traj_format``) is explained on the steps its
      ``("collector", "mask")`` marks valid; padded steps get ``c = 0``, ``ŝ = s`` and zeros;
    * on a replay buffer at write time: ``rb.append_transform(explainer, invert=True)`` (episodes
      are explained once, when they are stored), or at sample time (``transform=``): one
      transition needs nothing but itself, so both give the numbers of the first placement;
    * not inside a ``TransformedEnv``: refused. The explanation of a step needs the next
      observation, and TorchRL carries a step's next entries to the root of the following
      step, so the root keys every downstream module reads would hold the *previous* step's
      explanation (and a placeholder after each reset). Explain the collected rollout instead.

    Args:
        action_models: the domain theory: an :class:`~ebnn_rl.models.ActionModels` (Jacobians in
            closed form, ~3x faster) or any model ``model(observation, action) ->
            (next_observation, reward)`` over batches, the planners' interface (Jacobians by
            ``torch.func`` forward mode, :func:`ebnn_rl.functional.model_explanation`).
        max_prediction_error: ``e_max``, the error at which a step is no longer trusted.
        state_scale: ``σ_s``, a scalar or one per state entry.
        reward_scale: ``σ_r``.
        angle_dims: state entries that are angles, differenced on the circle in ``e_t``; by
            default an ``ActionModels``' own (none for another model).
        curvature: also write the models' second derivatives at ``s_t``, ``∇²M_t``
            (``("ebnn", "model_hessian")`` ``[*B, d, d, d]``, ``[..., k, i, j] = ∂²ŝ'_k/∂s_i∂s_j``)
            and ``∇²r̂_t`` (``("ebnn", "reward_hessian")`` ``[*B, d, d]``), which curvature targets
            need (:func:`ebnn_rl.functional.td_lambda_curvature_estimate`): closed form for an
            ``ActionModels`` of one hidden layer, ``torch.func`` otherwise.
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
        model_hessian: NestedKey = keys.MODEL_HESSIAN
        reward_hessian: NestedKey = keys.REWARD_HESSIAN

    def __init__(
        self,
        action_models,
        *,
        max_prediction_error: float,
        state_scale: float | torch.Tensor = 1.0,
        reward_scale: float = 1.0,
        angle_dims=None,
        curvature: bool = False,
    ):
        super().__init__()
        self.curvature = bool(curvature)
        if not callable(action_models):
            raise TypeError(
                "action_models must be an ActionModels or a model(observation, action) -> (next_observation, "
                f"reward), got {type(action_models).__name__}"
            )
        self.action_models = action_models
        own = isinstance(action_models, ActionModels | StateActionModel)
        if angle_dims is None:
            angle_dims = action_models.angle_dims if own else ()
        # an own model's entries are known now; a generic model's when the first data comes
        self.angle_dims = (
            F.check_angle_dims(angle_dims, action_models.obs_dim) if own else tuple(int(i) for i in angle_dims)
        )
        scale = torch.as_tensor(state_scale, dtype=torch.float32)
        self.reward_scale = float(reward_scale)
        self.max_prediction_error = float(max_prediction_error)
        if not self.max_prediction_error > 0 or self.max_prediction_error == float("inf"):
            raise ValueError(f"max_prediction_error must be positive and finite, got {max_prediction_error!r}")
        if not torch.isfinite(scale).all() or (scale <= 0).any() or not 0 < self.reward_scale < float("inf"):
            raise ValueError(f"state_scale and reward_scale must be positive, got {state_scale!r}, {reward_scale!r}")
        self.register_buffer("state_scale", scale)  # σ_s: moves with the module
        self._init_keys()

    def _sync_keys(self) -> None:
        k = self.tensor_keys
        self.in_keys = [k.observation, k.action, ("next", k.observation), ("next", k.reward)]
        self.out_keys = [k.predicted_observation, k.predicted_reward, k.model_jacobian, k.reward_gradient, k.accuracy]
        if self.curvature:
            self.out_keys += [k.model_hessian, k.reward_hessian]

    def _dtype(self, observation: torch.Tensor) -> torch.dtype:
        if isinstance(self.action_models, ActionModels | StateActionModel):
            return self.action_models.in_mean.dtype
        return observation.dtype if observation.dtype.is_floating_point else torch.get_default_dtype()

    def explain(self, observation, action, next_observation, reward) -> dict[NestedKey, torch.Tensor]:
        """E1 and E2 for a batch ``[*B]`` of transitions; returns ``{out_key: tensor}``."""
        self._check_angle_dims(observation)
        dtype = self._dtype(observation)
        observation, next_observation, reward = (x.to(dtype) for x in (observation, next_observation, reward))
        F._check_finite(observation=observation, next_observation=next_observation, reward=reward)
        own = isinstance(self.action_models, ActionModels)
        if self.curvature:
            explain = self.action_models.explain_curvature if own else partial(F.model_curvature_explanation,
                                                                                self.action_models)  # fmt: skip
            pred_obs, pred_rew, jac, rho, *second = explain(observation, action)
        else:
            explain = self.action_models.explain if own else partial(F.model_explanation, self.action_models)
            (pred_obs, pred_rew, jac, rho), second = explain(observation, action), []
        accuracy = self._accuracy(pred_obs, pred_rew, next_observation, reward)
        return dict(zip(self.out_keys, (pred_obs, pred_rew, jac, rho, accuracy, *second)))

    def _check_angle_dims(self, observation: torch.Tensor) -> None:
        """``angle_dims`` must index the observation's entries (a generic model's are unknown until now)."""
        if not isinstance(self.action_models, ActionModels | StateActionModel):  # those check their inputs
            F.check_angle_dims(self.angle_dims, observation.shape[-1])

    def _accuracy(self, pred_obs, pred_rew, next_observation, reward) -> torch.Tensor:
        return F.one_step_accuracy(
            (pred_obs, pred_rew),
            (next_observation, reward),
            self.max_prediction_error,
            state_scale=self.state_scale,
            reward_scale=self.reward_scale,
            angle_dims=self.angle_dims,
        )

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        inputs = [self._get(tensordict, key) for key in self.in_keys]
        mask = _valid_steps(tensordict)
        if mask is None:
            out = self.explain(*inputs)
        else:  # padded steps carry no transition: explain the valid ones, placeholders elsewhere
            out = self._placeholders(*inputs[:2])
            for key, value in self.explain(*(x[mask] for x in inputs)).items():
                out[key][mask] = value
        for key, value in out.items():
            tensordict.set(key, value)
        return tensordict

    _call = forward  # what a Compose around it calls on trajectories and replay-buffer data

    def _placeholders(self, observation: torch.Tensor, action: torch.Tensor) -> dict[NestedKey, torch.Tensor]:
        """``ŝ = s``, ``c = 0`` and zeros, for steps with no transition to explain."""
        dtype, d, lead = self._dtype(observation), observation.shape[-1], observation.shape[:-1]
        shapes = ((d,), (1,), (d, d), (d,), (1,), (d, d, d), (d, d))
        out = {key: observation.new_zeros(*lead, *shape, dtype=dtype) for key, shape in zip(self.out_keys, shapes)}
        out[self.tensor_keys.predicted_observation] = observation.to(dtype).clone()
        return out

    _IN_ENV = (
        "ModelJacobianExplainer cannot run inside an env: TorchRL carries a step's next entries to the root of "
        "the following step, so the root would hold the previous step's explanation. Explain the collected "
        "rollout instead (explainer(rollout)), or on replay-buffer writes (rb.append_transform(explainer, "
        "invert=True))"
    )


class StateActionExplainer(ModelJacobianExplainer):
    """E1 and E2 for real-valued actions: :class:`ModelJacobianExplainer`'s keys, and
    the slopes of the prediction with respect to the action, ``Jᵃ_t = ∂M/∂a (s_t, a_t)``
    (``("ebnn", "model_action_jacobian")`` ``[*B, d, m]``) and ``ρᵃ_t = ∂r̂/∂a (s_t, a_t)``
    (``("ebnn", "reward_action_gradient")`` ``[*B, m]``), which the action slope targets of
    :func:`ebnn_rl.functional.td_lambda_action_slope_estimate` need. The placements are
    :class:`ModelJacobianExplainer`'s (not inside an env).

    Args:
        action_models: a :class:`~ebnn_rl.state_action_model.StateActionModel` or any model
            ``model(observation [*B, d], action [*B, m]) -> (next_observation, reward)``
            (Jacobians by ``torch.func`` forward mode, :func:`ebnn_rl.functional.state_action_explanation`).
        max_prediction_error, state_scale, reward_scale, angle_dims: as :class:`ModelJacobianExplainer`'s.
    """

    @dataclasses.dataclass
    class _AcceptedKeys(ModelJacobianExplainer._AcceptedKeys):
        model_action_jacobian: NestedKey = keys.MODEL_ACTION_JACOBIAN
        reward_action_gradient: NestedKey = keys.REWARD_ACTION_GRADIENT

    def __init__(self, action_models, **kwargs):
        if kwargs.get("curvature"):
            raise NotImplementedError(
                "curvature targets are built for discrete actions (ModelJacobianExplainer); real-valued actions "
                "would need the mixed state-action second derivatives too"
            )
        if isinstance(action_models, ActionModels):
            raise TypeError(
                "ActionModels is a theory of discrete actions (one network each): its slopes with respect to a "
                "one-hot action are not the action's; explain it with ModelJacobianExplainer, or give a "
                "StateActionModel"
            )
        super().__init__(action_models, **kwargs)

    def _sync_keys(self) -> None:
        super()._sync_keys()
        self.out_keys = [
            *self.out_keys,
            self.tensor_keys.model_action_jacobian,
            self.tensor_keys.reward_action_gradient,
        ]

    def explain(self, observation, action, next_observation, reward) -> dict[NestedKey, torch.Tensor]:
        """E1 (with the action's slopes) and E2 for a batch ``[*B]``; returns ``{out_key: tensor}``."""
        self._check_angle_dims(observation)
        dtype = self._dtype(observation)
        if not action.dtype.is_floating_point:
            raise ValueError(
                f"StateActionExplainer explains real-valued actions, got {self.tensor_keys.action!r} of dtype "
                f"{action.dtype} (a discrete action goes to ModelJacobianExplainer)"
            )
        observation, action, next_observation, reward = (
            x.to(dtype) for x in (observation, action, next_observation, reward)
        )
        F._check_finite(observation=observation, action=action, next_observation=next_observation, reward=reward)
        pred_obs, pred_rew, jac, rho, jac_a, rho_a = F.state_action_explanation(self.action_models, observation, action)
        accuracy = self._accuracy(pred_obs, pred_rew, next_observation, reward)
        return dict(zip(self.out_keys, (pred_obs, pred_rew, jac, rho, accuracy, jac_a, rho_a)))

    def _placeholders(self, observation: torch.Tensor, action: torch.Tensor) -> dict[NestedKey, torch.Tensor]:
        out = super()._placeholders(observation, action)
        dtype, d, m, lead = self._dtype(observation), observation.shape[-1], action.shape[-1], observation.shape[:-1]
        out[self.tensor_keys.model_action_jacobian] = observation.new_zeros(*lead, d, m, dtype=dtype)
        out[self.tensor_keys.reward_action_gradient] = observation.new_zeros(*lead, m, dtype=dtype)
        return out


class AccuracyWeighting(_KeyedTransform):
    """E3: the slope weight ``C_t`` of every step, over whole episodes.

    ``mode="lob"``: LOB*, ``C_t = ∏_{k=t}^{t_end} c_k`` (:func:`ebnn_rl.functional.n_step_accuracy`);
    ``mode="uniform"``: ``C_t = 1`` (slopes always trusted, the paper's Fig. 4b);
    ``mode="none"``: ``C_t = 0`` (slopes unused: purely inductive learning).

    LOB* needs the future of every step to the end of its episode, so it runs on whole episodes:
    collected trajectories (``[*B, T]`` with time last, padded ones masked by
    ``("collector", "mask")``, or a flat ``"cat"`` batch delimited by ``("next", "done")``) and
    replay buffers at write time (``rb.append_transform(weighting, invert=True)``). Data whose
    last step is not the end of an episode (a sampled slice, a batch cut by
    ``frames_per_batch``) is refused: the product would stop at the end of the data, not of
    the episode. Not inside an env. ``"uniform"`` and ``"none"`` need no future and run anywhere.

    With ``curvature``, also the curvature targets' weight ``C_t^p`` (``("ebnn", "curvature_weight")``,
    ``p = curvature_power``; 1 and 0 for ``"uniform"`` and ``"none"``). ``p = 2`` by default: a
    curvature target uses each step's model twice where the slope uses it once (``Jᵀ H̃ J``, and
    the model's second derivative, which a fitted network gets less right than its first), so
    if ``C_t`` is the trust of a chain of single uses, ``C_t²`` is that of the curvature's.
    """

    @dataclasses.dataclass
    class _AcceptedKeys:
        accuracy: NestedKey = keys.ACCURACY
        done: NestedKey = keys.DONE
        slope_weight: NestedKey = keys.SLOPE_WEIGHT
        curvature_weight: NestedKey = keys.CURVATURE_WEIGHT

    def __init__(self, mode: str = "lob", *, curvature: bool = False, curvature_power: float = 2.0):
        super().__init__()
        if mode not in WEIGHTINGS:
            raise ValueError(f"mode must be one of {WEIGHTINGS}, got {mode!r}")
        if not (isinstance(curvature_power, int | float) and 0 < curvature_power < float("inf")):
            raise ValueError(f"curvature_power must be a positive number, got {curvature_power!r}")
        self.mode, self.curvature, self.curvature_power = mode, bool(curvature), float(curvature_power)
        self._init_keys()

    def _sync_keys(self) -> None:
        k = self.tensor_keys
        self.in_keys = [k.accuracy, ("next", k.done)]
        self.out_keys = [k.slope_weight, k.curvature_weight] if self.curvature else [k.slope_weight]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        tensordict = self._weights(tensordict)
        if self.curvature:  # C_t^p: 1 and 0 stay 1 and 0
            k = self.tensor_keys
            tensordict.set(k.curvature_weight, tensordict.get(k.slope_weight).pow(self.curvature_power))
        return tensordict

    def _weights(self, tensordict: TensorDictBase) -> TensorDictBase:
        k = self.tensor_keys
        if self.mode != "lob":  # constant weights need no explanation (its dtype where there is one)
            done, accuracy = self._get(tensordict, ("next", k.done)), tensordict.get(k.accuracy, None)
            dtype = torch.get_default_dtype() if accuracy is None else accuracy.dtype
            weight = torch.full(done.shape, 1.0 if self.mode == "uniform" else 0.0, dtype=dtype, device=done.device)
            tensordict.set(k.slope_weight, weight)
            return tensordict
        accuracy = self._get(tensordict, k.accuracy)
        time_dim = _time_dim(tensordict) - tensordict.ndim - 1
        done = self._get(tensordict, ("next", k.done)).bool()
        mask = _valid_steps(tensordict)
        if mask is not None:  # padded steps: outside every episode, weight 0
            mask = mask.unsqueeze(-1)
            accuracy, done = torch.where(mask, accuracy, torch.zeros_like(accuracy)), done | ~mask
        self._require_whole_episodes(tensordict, done, mask, time_dim)
        tensordict.set(k.slope_weight, F.n_step_accuracy(accuracy, done, time_dim=time_dim))
        return tensordict

    _NOT_WHOLE = (
        "AccuracyWeighting('lob') needs whole episodes, and got {what}: C_t is a product to the end of the "
        "episode, which a sampled slice or a batch cut by frames_per_batch does not hold. Weight collected "
        "episodes, or on replay-buffer writes (rb.append_transform(weighting, invert=True)), not as a sampling "
        "transform"
    )

    def _require_whole_episodes(self, tensordict, done: torch.Tensor, mask, time_dim: int) -> None:
        """Refuses replay-buffer samples (they carry the ``"index"`` TorchRL writes), data whose last
        valid step in a row is not ``done``, and trajectory ids that change without a ``done``."""
        if "index" in tensordict.keys():
            raise RuntimeError(self._NOT_WHOLE.format(what="a replay-buffer sample"))
        if done.shape[time_dim] == 0:
            return
        valid = torch.ones_like(done) if mask is None else mask
        nxt = torch.cat(
            [valid.narrow(time_dim, 1, valid.shape[time_dim] - 1), torch.zeros_like(valid.narrow(time_dim, 0, 1))],
            time_dim,
        )
        if not done[valid & ~nxt].all():  # the last valid step of every row
            raise RuntimeError(self._NOT_WHOLE.format(what="data in which an episode runs off the end"))
        ids = tensordict.get(keys.TRAJ_IDS, None)
        if ids is not None:
            ids = ids.reshape(done.shape)
            changes = ids.narrow(time_dim, 1, ids.shape[time_dim] - 1) != ids.narrow(
                time_dim, 0, ids.shape[time_dim] - 1
            )
            if not done.narrow(time_dim, 0, ids.shape[time_dim] - 1)[changes].all():
                raise RuntimeError(self._NOT_WHOLE.format(what="a trajectory that ends without done"))

    _IN_ENV = (
        "AccuracyWeighting needs whole episodes: apply it to collected trajectories or a replay buffer, "
        "not inside an env"
    )

    _call = forward  # what a replay buffer's inverted transform calls on written episodes


def _time_dim(tensordict: TensorDictBase) -> int:
    """The batch dim named ``"time"``, else the last one (TorchRL's convention)."""
    if tensordict._has_names():
        names = tensordict.names
        if "time" in names:
            return names.index("time")
    return tensordict.ndim - 1


def _in_env(container) -> bool:
    """Whether a transform placed in ``container`` would run inside an env."""
    while isinstance(container, Compose):
        ref = container.__dict__.get("_container")
        container = ref() if ref is not None else None
    return isinstance(container, EnvBase)


def _valid_steps(tensordict: TensorDictBase) -> torch.Tensor | None:
    """The padded-batch mask ``[*B]`` a TorchRL collector or ``SliceSampler`` writes, if any."""
    mask = tensordict.get(keys.COLLECTOR_MASK, None)
    if mask is None:
        return None
    mask = mask.bool()
    return mask.squeeze(-1) if mask.shape == (*tensordict.shape, 1) else mask


class WholeEpisodes(_OffEnv):
    """Holds each trajectory's steps until its last one arrives, then passes the whole episode on
    (to ``transform`` when given: e.g. ``Compose(explainer, AccuracyWeighting("lob"))``).

    For TorchRL's frames-per-batch loop, where a batch ends wherever ``frames_per_batch`` falls
    and LOB* (a product to the end of each episode) cannot weight it. As a replay buffer's write
    transform, ``rb.append_transform(WholeEpisodes(explain), invert=True)``, every
    ``rb.extend(data)`` of the loop stores the episodes that have ended so far, each explained
    and weighted whole, and keeps the steps of unfinished ones for a later batch; the loop
    itself is unchanged. Input: a flat batch (``data.reshape(-1)``, several envs' steps
    interleaved too) or ``[*B, T]`` (a padded one masked by ``("collector", "mask")``), with the
    trajectory ids a collector writes (``("collector", "traj_ids")``). Output: the ended episodes
    flat, each contiguous and in time order, episodes in the order of their ids; or ``None``
    (nothing to store yet), which a replay buffer takes as an empty write. The held steps are
    part of ``state_dict()``, so a checkpoint keeps them.
    """

    def __init__(self, transform: Transform | None = None, *, traj_key: NestedKey = keys.TRAJ_IDS):
        super().__init__()
        if transform is not None and not callable(transform):
            raise TypeError(f"transform must be a Transform or callable, got {type(transform).__name__}")
        self.transform = transform
        self.traj_key, self.done_key = unravel_key(traj_key), ("next", keys.DONE)
        self._pending: TensorDictBase | None = None

    @property
    def pending(self) -> int:
        """Steps held back: those of episodes that have not ended yet."""
        return 0 if self._pending is None else self._pending.batch_size.numel()

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase | None:
        data = self._flat(tensordict)
        if self._pending is not None:
            data = torch.cat([self._pending, data])
        ids = data.get(self.traj_key).reshape(-1)
        ended = torch.isin(ids, ids[data.get(self.done_key).reshape(-1).bool()])
        held = data[~ended]
        self._pending = held if held.batch_size.numel() else None  # (an empty TensorDict's numel() is 1)
        if not ended.any():
            return None
        episodes = data[ended]
        episodes = episodes[torch.sort(ids[ended], stable=True).indices]  # each episode contiguous, in time order
        return episodes if self.transform is None else self.transform(episodes)

    _call = forward

    def _flat(self, tensordict: TensorDictBase) -> TensorDictBase:
        for key in (self.traj_key, self.done_key):
            require(tensordict, key, self)
        mask = _valid_steps(tensordict)
        data = tensordict.exclude(keys.COLLECTOR_MASK) if mask is not None else tensordict
        return data[mask] if mask is not None else data.reshape(-1)

    def get_extra_state(self) -> dict:
        return {"pending": None if self._pending is None else self._pending.clone()}

    def set_extra_state(self, state: dict) -> None:
        self._pending = state["pending"]

    _IN_ENV = "WholeEpisodes holds collected steps until their episode ends: use it on a replay buffer, not in an env"
