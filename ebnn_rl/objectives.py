"""EBNN's *learn* step for a differentiable Q: the value + slope (Tangent Prop) loss, E6."""

from __future__ import annotations

import dataclasses

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModule, TensorDictModuleBase
from tensordict.utils import NestedKey
from torchrl.data.utils import _find_action_space
from torchrl.objectives import LossModule
from torchrl.objectives.utils import ValueEstimators
from torchrl.objectives.value.advantages import ValueEstimatorBase

from ebnn_rl import _checks, keys
from ebnn_rl import functional as F
from ebnn_rl._utils import network_keys, require
from ebnn_rl.estimators import PrecomputedTargets, TDLambdaSlopeEstimator
from ebnn_rl.models import action_index
from ebnn_rl.transforms import WEIGHTINGS

PAPER_GAMMA, PAPER_LMBDA = 0.8, 0.7  # Mitchell & Thrun (1993), section 3
# TorchRL's value-estimator enum, as DQNLoss takes it: each is EBNN's TD(λ) with that λ
_TRACE = {ValueEstimators.TD0: 0.0, ValueEstimators.TD1: 1.0, ValueEstimators.TDLambda: None}
_INPUT_GRADIENTS = ("auto", "backward", "forward")


class EBNNLoss(_checks.CheckedWeights, LossModule):
    """E6: ``L = mean_t (Q(s_t, a_t) − Q̂_t)² + β · mean_t C_t ‖∂Q(s, a_t)/∂s |_{s_t} − ∇̂_t‖²``.

    Tangent Prop (Simard et al. 1992) with LOB*'s slope weights, the paper's section 2.2, in
    ``DQNLoss``'s mould: the same constructor arguments, keys, value-estimator enum, priority
    writing and importance weights, so a TorchRL DQN recipe swaps one class. The targets ``Q̂``
    and ``∇̂`` come from the value estimator (default:
    :class:`~ebnn_rl.estimators.TDLambdaSlopeEstimator` with the paper's ``γ = 0.8``,
    ``λ = 0.7``; change it with :meth:`make_value_estimator`) under the target network; they are
    constants. Any batch is right: the estimator cuts the return wherever the next step in the
    data is not the successor, so a ``[slices, T]`` ``SliceSampler`` sample gets TD(λ) targets
    along each slice and a ``RandomSampler`` sample one-step targets (exactly so, whatever the
    order, with ``ValueEstimators.TD0``, the estimator a random sampler calls for).

    ``∂Q/∂s`` at ``s_t`` is taken by double backward in eager mode; under ``torch.compile``
    (whose aot_autograd has no double backward) by forward mode, one ``torch.func.jvp`` per state
    entry, which gives the same numbers and gradients (``input_gradient`` forces either).

    Args:
        value_network: observations -> action values, e.g. a ``QValueActor`` (a plain module
            is wrapped to read ``observation`` and write ``action_value``).
        slope_coef: ``β``; a buffer, so ``loss.slope_coef = 0.3`` schedules it. The default is the
            neural Q's tuned value on the navigation task (``recipes/config/learner/mlp.yaml``).
        weighting: ``"lob"`` weights slopes by ``("ebnn", "slope_weight")`` (``C_t``);
            ``"uniform"`` by 1; ``"none"`` drops them (purely inductive: the value loss alone,
            with value targets only, so no theory or explanation is needed).
        action_space: ``"one_hot"`` or ``"categorical"`` (or a spec), as for ``DQNLoss``; by
            default the value network's own (a ``QValueActor``'s), else read from the action's
            shape (one-hot ``[*B, A]`` or indices ``[*B]`` / ``[*B, 1]``).
        delay_value: keep target parameters (for ``SoftUpdate`` / ``HardUpdate``).
        reduction: ``"mean"`` (default), ``"sum"`` or ``"none"`` (per-step losses).
        input_gradient: how ``∂Q/∂s`` is taken: ``"auto"``, ``"backward"`` or ``"forward"``.
        curvature_coef: ``κ`` of an optional curvature loss (off at 0, the default),
            ``κ · mean_t u_t ‖∇²Q(s, a_t) v_t − Ĥ_t v_t‖²`` with ``v_t ~ N(0, I)`` drawn afresh each
            call (so the mean of ``‖A v‖²`` is ``‖A‖²_F``: the Hessian is fitted along random
            directions, one Hessian-vector product per step, never the whole Hessian), ``Ĥ_t`` the
            estimator's ``curvature_target`` and ``u_t`` the ``curvature_weight`` (``C_t²``,
            :class:`~ebnn_rl.transforms.AccuracyWeighting`; 1 with ``"uniform"``). Needs slopes.

    ``forward`` returns ``loss_value``, ``loss_slope`` (the total loss is their sum, TorchRL's
    idiom: ``sum(v for k, v in out.items() if k.startswith("loss_"))``) and the diagnostics
    ``value_error`` (mean squared value error), ``slope_error`` (mean squared slope error,
    unweighted) and ``slope_weight`` (mean ``C_t``); with ``curvature_coef`` also ``loss_curvature``
    and ``curvature_error`` (mean ``‖(∇²Q − Ĥ) v‖²``, unweighted). Importance weights
    (``"priority_weight"``, as TorchRL's prioritized samplers write them) weight both losses'
    means; the priority written back (``"td_error"``) is each step's own loss,
    ``(Q − Q̂)² + β C_t ‖∂Q/∂s − ∇̂‖²`` (``DQNLoss``'s squared TD error when slopes are off).
    Padded ``[slices, T]`` batches are masked by ``("collector", "mask")`` as in TorchRL. The
    input tensordict is left as it was, but for the priority.
    """

    @dataclasses.dataclass
    class _AcceptedKeys:
        observation: NestedKey = keys.OBSERVATION
        action: NestedKey = keys.ACTION
        action_value: NestedKey = keys.ACTION_VALUE
        value_target: NestedKey = keys.VALUE_TARGET
        slope_target: NestedKey = keys.SLOPE_TARGET
        slope_weight: NestedKey = keys.SLOPE_WEIGHT
        curvature_target: NestedKey = keys.CURVATURE_TARGET
        curvature_weight: NestedKey = keys.CURVATURE_WEIGHT
        model_hessian: NestedKey = keys.MODEL_HESSIAN
        reward_hessian: NestedKey = keys.REWARD_HESSIAN
        reward: NestedKey = keys.REWARD
        done: NestedKey = keys.DONE
        terminated: NestedKey = keys.TERMINATED
        model_jacobian: NestedKey = keys.MODEL_JACOBIAN
        reward_gradient: NestedKey = keys.REWARD_GRADIENT
        traj_ids: NestedKey = keys.TRAJ_IDS
        priority: NestedKey = "td_error"
        priority_weight: NestedKey = "priority_weight"

    default_keys = _AcceptedKeys
    default_value_estimator = TDLambdaSlopeEstimator
    _schedulable_buffers = frozenset({"slope_coef", "curvature_coef"})

    value_network: TensorDictModule
    value_network_params: TensorDictBase
    target_value_network_params: TensorDictBase

    def __init__(
        self,
        value_network: TensorDictModuleBase | torch.nn.Module,
        *,
        slope_coef: float = 0.1,
        weighting: str = "lob",
        action_space: str | None = None,
        delay_value: bool = True,
        reduction: str = "mean",
        input_gradient: str = "auto",
        curvature_coef: float = 0.0,
    ):
        if weighting not in WEIGHTINGS:
            raise ValueError(f"weighting must be one of {WEIGHTINGS}, got {weighting!r}")
        slope_coef = _checks.coefficient("slope_coef", slope_coef)
        curvature_coef = _checks.coefficient("curvature_coef", curvature_coef)
        if curvature_coef and weighting == "none":
            raise ValueError("curvature_coef needs slopes: weighting='none' uses no explanation")
        if reduction not in ("mean", "sum", "none"):
            raise ValueError(f"reduction must be 'mean', 'sum' or 'none', got {reduction!r}")
        if input_gradient not in _INPUT_GRADIENTS:
            raise ValueError(f"input_gradient must be one of {_INPUT_GRADIENTS}, got {input_gradient!r}")
        super().__init__()
        self._tensor_keys = self._AcceptedKeys()
        self.action_space = _find_action_space(action_space) if action_space is not None else _own_space(value_network)
        if self.action_space not in (None, "one_hot", "categorical"):
            raise ValueError(f"action_space must be one-hot or categorical, got {self.action_space!r}")
        if not isinstance(value_network, TensorDictModuleBase):
            value_network = TensorDictModule(value_network, in_keys=[keys.OBSERVATION], out_keys=[keys.ACTION_VALUE])
        self.delay_value = delay_value
        self.convert_to_functional(value_network, "value_network", create_target_params=delay_value)
        self.register_coeff_buffer("slope_coef", float(slope_coef))
        self.register_coeff_buffer("curvature_coef", float(curvature_coef))
        self.curvature = bool(curvature_coef)  # fixed at construction: it decides the keys read and written
        self.weighting = weighting
        self.reduction = reduction
        self.input_gradient = input_gradient

    # ----------------------------------------------------------------------- value estimator

    def make_value_estimator(self, value_type=None, **hyperparams) -> EBNNLoss:
        """Builds the estimator of targets, as ``DQNLoss.make_value_estimator`` does.

        ``value_type``: ``None`` (``TDLambdaSlopeEstimator`` with the paper's ``γ = 0.8``,
        ``λ = 0.7``); TorchRL's ``ValueEstimators.TD0`` / ``TD1`` / ``TDLambda`` (EBNN's TD(λ)
        with ``λ = 0``, ``1`` or ``lmbda``: each gives slope targets as well as values); an
        estimator class or instance that gives slope targets (``TDLambdaSlopeEstimator``,
        ``PrecomputedTargets``). TorchRL's own estimators give values only and are refused.
        ``hyperparams`` (``gamma``, ``lmbda``, ``device``, ...) go to the estimator.
        """
        if isinstance(value_type, ValueEstimators):
            if value_type not in _TRACE:
                supported = ", ".join(f"ValueEstimators.{v.name}" for v in _TRACE)
                raise NotImplementedError(f"EBNNLoss supports {supported} (TD(λ) targets), got {value_type}")
            if _TRACE[value_type] is not None:
                if "lmbda" in hyperparams:
                    raise ValueError(f"{value_type} fixes λ = {_TRACE[value_type]}: pass no lmbda")
                hyperparams["lmbda"] = _TRACE[value_type]
            value_type = None
        if isinstance(value_type, ValueEstimatorBase):
            _require_slope_estimator(type(value_type))
            self._value_estimator = value_type
        else:
            cls = self.default_value_estimator if value_type is None else value_type
            _require_slope_estimator(cls)
            if cls is PrecomputedTargets:
                self._value_estimator = cls(**hyperparams)
            else:
                hp = {"gamma": PAPER_GAMMA, "lmbda": PAPER_LMBDA, "value_network": self.value_network, **hyperparams}
                hp.setdefault("slopes", self.weighting != "none")
                if self.curvature and issubclass(cls, TDLambdaSlopeEstimator):
                    hp.setdefault("curvature", True)
                self._value_estimator = cls(**hp)
        self.value_type = type(self._value_estimator)
        self._forward_value_estimator_keys()
        return self

    def _forward_value_estimator_keys(self, **kwargs) -> None:
        """Passes this loss's key names on to the estimator, for every key it accepts."""
        estimator = getattr(self, "_value_estimator", None)
        if estimator is not None:
            accepted = {f.name for f in dataclasses.fields(estimator._AcceptedKeys)}
            k = dataclasses.asdict(self.tensor_keys)
            estimator.set_keys(**{name: k[name] for name in k if name in accepted and not name.startswith("priority")})

    @property
    def in_keys(self):
        k = self.tensor_keys
        ins = [k.observation, k.action, *(("next", key) for key in (k.observation, k.reward, k.done, k.terminated))]
        if self.weighting != "none":
            ins += [k.model_jacobian, k.reward_gradient]
        if self.weighting == "lob":
            ins.append(k.slope_weight)
        if self.curvature:
            ins += [k.model_hessian, k.reward_hessian] + ([k.curvature_weight] if self.weighting == "lob" else [])
        return ins

    @property
    def out_keys(self):
        out = ("loss_value", "loss_slope", "value_error", "slope_error", "slope_weight")
        return (*out, "loss_curvature", "curvature_error") if self.curvature else out

    # ---------------------------------------------------------------------------- the loss

    def forward(self, tensordict: TensorDictBase) -> TensorDict:
        k = self.tensor_keys
        if tensordict.batch_size.numel() == 0:  # a mean over nothing is NaN: no loss to step on
            raise ValueError(f"{type(self).__name__} got an empty batch (shape {tuple(tensordict.shape)})")
        data = tensordict.copy()  # the targets are written here: the caller's data is left as it was
        target_params = self.target_value_network_params if self.delay_value else self.value_network_params.detach()
        self.value_estimator(data, target_params=target_params)  # writes Q̂ (and ∇̂)
        use_slopes = self.weighting != "none"
        value_target = self._get(data, k.value_target).detach()
        slope_target = self._get(data, k.slope_target).detach() if use_slopes else None
        curvature_target = self._get(data, k.curvature_target).detach() if self.curvature else None
        action = self._get(data, k.action)
        observation = self._get(data, k.observation).detach()
        F._check_finite(**{repr(k.observation): observation})
        if use_slopes and self._backward_slopes():
            observation = observation.requires_grad_(True)
        # ∂Q/∂s needs autograd even when the caller evaluates under no_grad
        with torch.set_grad_enabled(use_slopes or torch.is_grad_enabled()):
            result, priority = self._losses(data, observation, action, value_target, slope_target, curvature_target)
        tensordict.set(k.priority, priority.to(tensordict.device) if tensordict.device else priority)
        for name in ("value_error", "slope_error", "slope_weight") + (("curvature_error",) if self.curvature else ()):
            result[name] = self._reduce_loss(result[name], data, reduction="mean")
        return TensorDict(result, batch_size=[])

    def _backward_slopes(self) -> bool:
        if self.input_gradient == "auto":
            return not torch.compiler.is_compiling()
        return self.input_gradient == "backward"

    def _losses(self, data, observation, action, value_target, slope_target, curvature_target=None):
        k = self.tensor_keys
        in_key, out_key = network_keys(self.value_network, k.observation, k.action_value)

        valid = data.get(keys.COLLECTOR_MASK, None)  # a padded batch's real steps
        valid = None if valid is None else valid.reshape(observation.shape[:-1]).bool()

        def chosen_value(obs: torch.Tensor) -> torch.Tensor:  # Q(s_t, a_t) [*B, 1]
            out = self.value_network(TensorDict({in_key: obs}, batch_size=obs.shape[:-1]))
            return self._chosen(out.get(out_key), action, valid)

        weights = self._maybe_get_priority_weight(data)
        direction = torch.randn_like(observation) if curvature_target is not None else None  # v_t
        curved = None
        with self.value_network_params.to_module(self.value_network, preserve_module_state=False):
            if slope_target is None:
                chosen, slope = chosen_value(observation), None
            elif self._backward_slopes():
                chosen = chosen_value(observation)
                (slope,) = torch.autograd.grad(chosen.sum(), observation, create_graph=True)  # ∂Q(s, a_t)/∂s
                if direction is not None:  # ∇²Q v = ∂(∇Q · v)/∂s (0 for a Q linear in s: materialised)
                    (curved,) = torch.autograd.grad((slope * direction).sum(), observation, create_graph=True,
                                                    allow_unused=True, materialize_grads=True)  # fmt: skip
            else:
                chosen, slope = F.input_gradient(chosen_value, observation)
                if direction is not None:  # ∇²Q v: the forward-mode derivative of ∇Q along v
                    grad_along = lambda s: F.input_gradient(chosen_value, s)[1]  # noqa: E731
                    curved = torch.func.jvp(grad_along, (observation,), (direction,))[1]
        value_sq = (chosen - value_target).square().squeeze(-1)
        result = {"loss_value": self._reduce_loss(value_sq, data, weights=weights), "value_error": value_sq.detach()}
        if slope is None:
            result["loss_slope"] = self._reduce_loss(torch.zeros_like(value_sq), data, weights=weights)
            result["slope_error"] = torch.zeros_like(value_sq)
            result["slope_weight"] = torch.zeros_like(value_sq)
            return result, value_sq.detach().unsqueeze(-1)
        slope_sq = (slope - slope_target).square().sum(-1)
        weight = self._trust(data, self.tensor_keys.slope_weight, slope_sq)
        result["loss_slope"] = self.slope_coef * self._reduce_loss(weight * slope_sq, data, weights=weights)
        result["slope_error"] = slope_sq.detach()
        result["slope_weight"] = weight.detach()
        priority = value_sq + self.slope_coef * weight * slope_sq
        if curved is not None:
            curved_sq = (curved - (curvature_target @ direction.unsqueeze(-1)).squeeze(-1)).square().sum(-1)
            u = self._trust(data, self.tensor_keys.curvature_weight, curved_sq)
            result["loss_curvature"] = self.curvature_coef * self._reduce_loss(u * curved_sq, data, weights=weights)
            result["curvature_error"] = curved_sq.detach()
            priority = priority + self.curvature_coef * u * curved_sq
        return result, priority.detach().unsqueeze(-1)

    def _chosen(self, action_value: torch.Tensor, action: torch.Tensor, valid=None) -> torch.Tensor:
        """``Q(s_t, a_t)`` ``[*B, 1]`` for one-hot ``[*B, A]`` or index ``[*B]`` / ``[*B, 1]`` actions
        (checked as :func:`~ebnn_rl.models.action_index` checks them). A gather, not a product with
        the one-hot: the same numbers, and inductor's backward of the product through forward-mode
        tangents crashed (torch 2.13, CPU)."""
        lead, num_actions = action_value.shape[:-1], action_value.shape[-1]
        if self.action_space == "categorical" and (action.shape == action_value.shape or action.is_floating_point()):
            raise ValueError(
                f"{self.tensor_keys.action!r}: categorical actions must be integer indices of shape "
                f"{tuple(lead)} or {(*lead, 1)}, got {tuple(action.shape)} {action.dtype}"
            )
        if action.shape == (*lead, 1) and num_actions != 1:
            action = action.squeeze(-1)
        if valid is not None and action.shape == action_value.shape:  # padded steps carry no action
            if F.checks_value(action):  # the real steps' one-hots, where value checks run
                real = action[valid]
                action_index(real, num_actions, real.shape[:-1])
            return action_value.gather(-1, action.argmax(-1, keepdim=True))
        return action_value.gather(-1, action_index(action, num_actions, lead).unsqueeze(-1))

    def _trust(self, tensordict: TensorDictBase, key: NestedKey, like: torch.Tensor) -> torch.Tensor:
        """The slope (or curvature) weight at ``key`` in ``[0, 1]``, shaped as ``like``; 1 with ``"uniform"``."""
        if self.weighting == "uniform":
            return torch.ones_like(like)
        weight = _checks.unit_interval(key, self._get(tensordict, key), like.numel())
        return weight.reshape(like.shape).to(like.dtype)

    def _get(self, tensordict: TensorDictBase, key: NestedKey) -> torch.Tensor:
        return require(tensordict, key, self)


def _own_space(value_network) -> str | None:
    """DQNLoss's rule: the actor's spec, else its ``action_space``; ``None`` where it has neither."""
    try:
        return _find_action_space(value_network.spec)
    except (AttributeError, KeyError, ValueError):
        space = getattr(value_network, "action_space", None)
        return None if space is None else _find_action_space(space)


def _require_slope_estimator(cls) -> None:
    if not (isinstance(cls, type) and issubclass(cls, TDLambdaSlopeEstimator | PrecomputedTargets)):
        raise TypeError(
            f"EBNNLoss needs value and slope targets, which {getattr(cls, '__name__', cls)!r} does not give: "
            "pass ValueEstimators.TD0 / TD1 / TDLambda (EBNN's TD(λ), slopes included), TDLambdaSlopeEstimator "
            "or PrecomputedTargets"
        )
