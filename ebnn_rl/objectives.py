"""EBNN's *learn* step for a differentiable Q: the value + slope (Tangent Prop) loss, E6."""

from __future__ import annotations

import dataclasses

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModule, TensorDictModuleBase
from tensordict.utils import NestedKey
from torchrl.objectives import LossModule
from torchrl.objectives.value.advantages import ValueEstimatorBase

from ebnn_rl import functional as F
from ebnn_rl import keys
from ebnn_rl._utils import network_keys, require
from ebnn_rl.estimators import TDLambdaSlopeEstimator

WEIGHTINGS = ("lob", "uniform", "none")
PAPER_GAMMA, PAPER_LMBDA = 0.8, 0.7  # Mitchell & Thrun (1993), section 3


class EBNNLoss(LossModule):
    """E6: ``L = mean_t (Q(s_t, a_t) − Q̂_t)² + β · mean_t C_t ‖∂Q(s, a_t)/∂s |_{s_t} − ∇̂_t‖²``.

    Tangent Prop (Simard et al. 1992) with LOB*'s slope weights, the paper's section 2.2. The
    targets ``Q̂`` and ``∇̂`` come from the value estimator (default:
    :class:`~ebnn_rl.estimators.TDLambdaSlopeEstimator` with the paper's ``γ = 0.8``,
    ``λ = 0.7``; change it with :meth:`make_value_estimator`) under the target network; they are
    constants. ``∂Q/∂s`` at ``s_t`` is taken by double backward, so ``loss_slope`` trains the
    network's parameters through its input gradient.

    Args:
        value_network: observations -> action values, e.g. a ``QValueActor`` (a plain module
            is wrapped to read ``observation`` and write ``action_value``).
        slope_coef: ``β``; a buffer, so ``loss.slope_coef = 0.1`` schedules it.
        weighting: ``"lob"`` weights slopes by ``("ebnn", "slope_weight")`` (``C_t``);
            ``"uniform"`` by 1; ``"none"`` drops them (purely inductive: the value loss alone).
        delay_value: keep target parameters (for ``SoftUpdate`` / ``HardUpdate``).
        reduction: ``"mean"`` (default) or ``"sum"``.

    ``forward`` returns ``loss_value``, ``loss_slope`` and the diagnostics ``value_error``
    (mean squared value error), ``slope_error`` (mean squared slope error, unweighted) and
    ``slope_weight`` (mean ``C_t``). Padded ``[slices, T]`` batches are masked by
    ``("collector", "mask")`` as in TorchRL.
    """

    @dataclasses.dataclass
    class _AcceptedKeys:
        observation: NestedKey = keys.OBSERVATION
        action: NestedKey = keys.ACTION
        action_value: NestedKey = keys.ACTION_VALUE
        value_target: NestedKey = keys.VALUE_TARGET
        slope_target: NestedKey = keys.SLOPE_TARGET
        slope_weight: NestedKey = keys.SLOPE_WEIGHT
        reward: NestedKey = keys.REWARD
        done: NestedKey = keys.DONE
        terminated: NestedKey = keys.TERMINATED
        model_jacobian: NestedKey = keys.MODEL_JACOBIAN
        reward_gradient: NestedKey = keys.REWARD_GRADIENT
        priority: NestedKey = "td_error"

    default_keys = _AcceptedKeys
    default_value_estimator = TDLambdaSlopeEstimator
    _schedulable_buffers = frozenset({"slope_coef"})
    out_keys = ("loss_value", "loss_slope", "value_error", "slope_error", "slope_weight")

    value_network: TensorDictModule
    value_network_params: TensorDictBase
    target_value_network_params: TensorDictBase

    def __init__(
        self,
        value_network: TensorDictModuleBase | torch.nn.Module,
        *,
        slope_coef: float = 1.0,
        weighting: str = "lob",
        delay_value: bool = True,
        reduction: str = "mean",
    ):
        if weighting not in WEIGHTINGS:
            raise ValueError(f"weighting must be one of {WEIGHTINGS}, got {weighting!r}")
        if not float(slope_coef) >= 0:
            raise ValueError(f"slope_coef must be non-negative, got {slope_coef!r}")
        if reduction not in ("mean", "sum"):
            raise ValueError(f"reduction must be 'mean' or 'sum', got {reduction!r}")
        super().__init__()
        self._tensor_keys = self._AcceptedKeys()
        if not isinstance(value_network, TensorDictModuleBase):
            value_network = TensorDictModule(value_network, in_keys=[keys.OBSERVATION], out_keys=[keys.ACTION_VALUE])
        self.delay_value = delay_value
        self.convert_to_functional(value_network, "value_network", create_target_params=delay_value)
        self.register_coeff_buffer("slope_coef", float(slope_coef))
        self.weighting = weighting
        self.reduction = reduction

    # ----------------------------------------------------------------------- value estimator

    def make_value_estimator(self, value_type=None, **hyperparams) -> EBNNLoss:
        """Builds the estimator of targets; by default ``TDLambdaSlopeEstimator(γ=0.8, λ=0.7)``
        on this loss's value network. ``hyperparams`` (``gamma``, ``lmbda``, ...) override."""
        if isinstance(value_type, ValueEstimatorBase):
            self._value_estimator = value_type
        else:
            cls = self.default_value_estimator if value_type is None else value_type
            if not (isinstance(cls, type) and issubclass(cls, ValueEstimatorBase)):
                raise TypeError(f"value_type must be a ValueEstimatorBase subclass or instance, got {value_type!r}")
            hp = {"gamma": PAPER_GAMMA, "lmbda": PAPER_LMBDA, "value_network": self.value_network, **hyperparams}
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
            estimator.set_keys(**{name: k[name] for name in k if name in accepted and name != "priority"})

    @property
    def in_keys(self):
        k = self.tensor_keys
        ins = [k.observation, k.action, k.model_jacobian, k.reward_gradient]
        ins += [("next", key) for key in (k.observation, k.reward, k.done, k.terminated)]
        if self.weighting == "lob":
            ins.append(k.slope_weight)
        return ins

    # ---------------------------------------------------------------------------- the loss

    def forward(self, tensordict: TensorDictBase) -> TensorDict:
        k = self.tensor_keys
        if tensordict.batch_size.numel() == 0:  # a mean over nothing is NaN: no loss to step on
            raise ValueError(f"{type(self).__name__} got an empty batch (shape {tuple(tensordict.shape)})")
        target_params = self.target_value_network_params if self.delay_value else self.value_network_params.detach()
        self.value_estimator(tensordict, target_params=target_params)  # writes Q̂ and ∇̂
        value_target = self._get(tensordict, k.value_target).detach()
        slope_target = self._get(tensordict, k.slope_target).detach()
        action = self._get(tensordict, k.action)
        observation = self._get(tensordict, k.observation).detach()
        use_slopes = self.weighting != "none"
        if use_slopes:
            observation = observation.requires_grad_(True)
        # ∂Q/∂s needs autograd even when the caller evaluates under no_grad
        with torch.set_grad_enabled(use_slopes or torch.is_grad_enabled()):
            result = self._losses(tensordict, observation, action, value_target, slope_target, use_slopes)
        for name in ("value_error", "slope_error", "slope_weight"):
            result[name] = self._reduce_loss(result[name], tensordict, reduction="mean")
        return TensorDict(result, batch_size=[])

    def _losses(self, tensordict, observation, action, value_target, slope_target, use_slopes) -> dict:
        k = self.tensor_keys
        in_key, out_key = network_keys(self.value_network, k.observation, k.action_value)
        with self.value_network_params.to_module(self.value_network, preserve_module_state=False):
            out = self.value_network(TensorDict({in_key: observation}, batch_size=observation.shape[:-1]))
        action_value = out.get(out_key)
        if action.shape != action_value.shape:
            raise ValueError(
                f"{k.action!r} must be one-hot like the action values {tuple(action_value.shape)}, "
                f"got {tuple(action.shape)}"
            )
        chosen = (action_value * action.to(action_value.dtype)).sum(-1, keepdim=True)  # Q(s_t, a_t)
        value_sq = (chosen - value_target).square().squeeze(-1)
        with torch.no_grad():
            tensordict.set(k.priority, value_sq.detach().unsqueeze(-1))
        result = {"loss_value": self._reduce_loss(value_sq, tensordict), "value_error": value_sq.detach()}
        if use_slopes:
            (slope,) = torch.autograd.grad(chosen.sum(), observation, create_graph=True)  # ∂Q(s, a_t)/∂s
            slope_sq = (slope - slope_target).square().sum(-1)
            weight = self._slope_weight(tensordict, slope_sq)
            result["loss_slope"] = self.slope_coef * self._reduce_loss(weight * slope_sq, tensordict)
            result["slope_error"] = slope_sq.detach()
            result["slope_weight"] = weight.detach()
        else:
            result["loss_slope"] = torch.zeros((), dtype=chosen.dtype, device=chosen.device)
            result["slope_error"] = torch.zeros_like(value_sq)
            result["slope_weight"] = torch.zeros_like(value_sq)
        return result

    def _slope_weight(self, tensordict: TensorDictBase, like: torch.Tensor) -> torch.Tensor:
        if self.weighting == "uniform":
            return torch.ones_like(like)
        weight = self._get(tensordict, self.tensor_keys.slope_weight).squeeze(-1)
        F._check_finite(slope_weight=weight)
        return weight.to(like.dtype)

    def _get(self, tensordict: TensorDictBase, key: NestedKey) -> torch.Tensor:
        return require(tensordict, key, self)
