"""EBNN for real-valued actions: TorchRL's TD3 loss with LOB*-weighted Tangent Prop.

The critic ``Q(s, a)`` fits TD3's value target and, where the theory explained the step, the
slopes of that target through the model with respect to the state *and* the action
(:func:`ebnn_rl.functional.td_lambda_action_slope_estimate` with ``λ = 0``, TD3's one-step
target); the actor is TD3's, whose gradient ``∂Q/∂a · ∂π/∂s`` reads the action slope the critic
was taught. A user's TD3 recipe swaps one class: ``TD3Loss(...)`` becomes
``EBNNTD3Loss(..., slope_coef=β)``, with the explainer and the weighting on the replay buffer;
a DDPG recipe ``DDPGLoss`` for :class:`EBNNDDPGLoss` (one critic, the same term).
"""

from __future__ import annotations

import dataclasses

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torchrl.objectives import DDPGLoss, TD3Loss
from torchrl.objectives.value import TD0Estimator

from ebnn_rl import _checks, keys
from ebnn_rl import functional as F

__all__ = ["EBNNDDPGLoss", "EBNNTD3Loss", "MAGELoss"]


class _ActionSlopes(_checks.CheckedWeights):
    """E6's slope term for an actor-critic loss: its constructor takes the parent's arguments plus
    ``slope_coef`` / ``action_slope_coef``; the keys of the explained transitions
    (:class:`EBNNTD3Loss`, :class:`EBNNDDPGLoss`). The loss
    supplies ``_critic_slopes(td) -> ([n, B, d], [n, B, m])`` and
    ``_target_value(next_td, observation) -> [B, 1]``, its bootstrap."""

    _SLOPE_KEYS = ("model_jacobian", "reward_gradient", "model_action_jacobian", "reward_action_gradient",
                   "slope_weight")  # fmt: skip

    def __init__(self, actor_network, critic, *, slope_coef: float = 0.1, action_slope_coef: float | None = None,
                 **loss_kwargs):  # fmt: skip
        super().__init__(actor_network, critic, **loss_kwargs)
        self.slope_coef = _checks.coefficient("slope_coef", slope_coef)
        action_slope_coef = self.slope_coef if action_slope_coef is None else action_slope_coef
        self.action_slope_coef = _checks.coefficient("action_slope_coef", action_slope_coef)

    def _checked_critic_loss(self, parent_loss, tensordict: TensorDictBase):
        """The parent's critic loss on a checked batch (:func:`ebnn_rl._checks.transitions`), plus
        :meth:`slope_loss`."""
        k = self.tensor_keys
        _checks.transitions(self, tensordict, k, real_actions=True, flat=True)
        with _checks.networks_on(self, tensordict, k.observation, k.action):
            return self._plus_slopes(parent_loss(tensordict), tensordict)

    def _checked_actor_loss(self, parent_loss, tensordict: TensorDictBase):
        _checks.observations(self, tensordict, self.tensor_keys.observation)
        with _checks.networks_on(self, tensordict, self.tensor_keys.observation):
            return parent_loss(tensordict)

    def _plus_slopes(self, critic_loss: tuple[torch.Tensor, dict], tensordict: TensorDictBase):
        """The parent's ``(critic loss, metadata)`` plus :meth:`slope_loss` and its diagnostics."""
        loss, metadata = critic_loss
        slope, info = self.slope_loss(tensordict)
        metadata.update(info)
        return loss + slope, metadata

    def _set_in_keys(self):
        super()._set_in_keys()
        extra = [getattr(self.tensor_keys, name) for name in self._SLOPE_KEYS]
        self._in_keys = list({*self._in_keys, *extra})

    def slope_loss(self, tensordict: TensorDictBase) -> tuple[torch.Tensor, dict]:
        """``L_slope`` (a scalar) and its diagnostics."""
        k, name = self.tensor_keys, type(self).__name__
        missing = [key for key in (getattr(k, n) for n in self._SLOPE_KEYS) if key not in tensordict.keys(True)]
        if missing:
            raise KeyError(
                f"{name} needs explained, weighted transitions; missing {missing}: put a StateActionExplainer "
                "and an AccuracyWeighting on the replay buffer's writes"
            )
        if tensordict.batch_dims != 1:
            raise ValueError(f"{name} takes a flat batch of transitions [B], got {tuple(tensordict.batch_size)}")
        self._check_explanations(tensordict)
        state_target, action_target = self.slope_targets(tensordict)
        state_slope, action_slope = self._critic_slopes(tensordict)  # [n, B, d], [n, B, m]
        weight = tensordict.get(k.slope_weight).reshape(-1).to(state_slope.dtype)  # C_t [B]
        state_sq = (state_slope - state_target).pow(2).sum(-1)  # [n, B]
        action_sq = (action_slope - action_target).pow(2).sum(-1)
        per_step = (weight * (self.slope_coef * state_sq + self.action_slope_coef * action_sq)).sum(0)  # [B]
        # the loss's own reduction: its `reduction`, loss masks and prioritized-replay weights, as on the value term
        loss = self._reduce_loss(per_step, tensordict=tensordict, weights=self._maybe_get_priority_weight(tensordict))
        info = {"slope_error": state_sq.mean().detach(), "action_slope_error": action_sq.mean().detach(),
                "slope_weight": weight.mean().detach()}  # fmt: skip
        return loss, info

    def _check_explanations(self, tensordict: TensorDictBase) -> None:
        """The explainer's keys of the batch's sizes (``B`` steps, ``d`` state and ``m`` action
        entries), finite, and ``C_t`` in ``[0, 1]``."""
        k, get = self.tensor_keys, tensordict.get
        (b, d), m = get(k.observation).shape, get(k.action).shape[-1]
        for key, shape in ((k.model_jacobian, (b, d, d)), (k.reward_gradient, (b, d)),
                           (k.model_action_jacobian, (b, d, m)), (k.reward_action_gradient, (b, m))):  # fmt: skip
            _checks.shaped(key, get(key), shape)
        _checks.unit_interval(k.slope_weight, get(k.slope_weight), b)

    @torch.no_grad()
    def slope_targets(self, tensordict: TensorDictBase) -> tuple[torch.Tensor, torch.Tensor]:
        """``(∇̂ˢ [B, d], ∇̂ᵃ [B, m])``, constants."""
        if not isinstance(self.value_estimator, TD0Estimator):
            raise ValueError(
                f"{type(self).__name__}'s slope targets are one-step targets; the value estimator is "
                f"{type(self.value_estimator).__name__}, not TD0Estimator (make_value_estimator(ValueEstimators.TD0))"
            )
        k = self.tensor_keys
        get = tensordict.get
        g = self._bootstrap_gradient(tensordict)
        done = get(("next", k.done)).reshape(-1, 1)
        terminated = get(("next", k.terminated)).reshape(-1, 1)
        return F.td_lambda_action_slope_estimate(
            float(self.value_estimator.gamma), 0.0, g,
            get(k.reward_gradient).to(g), get(k.reward_action_gradient).to(g),
            get(k.model_jacobian).to(g), get(k.model_action_jacobian).to(g), done, terminated,
        )  # fmt: skip

    def _bootstrap_gradient(self, tensordict: TensorDictBase) -> torch.Tensor:
        """``g = ∇_s V'(s)`` at the batch's next observations ``[B, d]``, ``V'`` the bootstrap."""
        k = self.tensor_keys
        with torch.enable_grad():
            nxt = tensordict.get(("next", k.observation)).detach().clone().requires_grad_(True)
            (grad,) = torch.autograd.grad(self._target_value(tensordict.get("next"), nxt).sum(), nxt)
        return grad.detach()


@dataclasses.dataclass
class _SlopeKeys:
    observation: NestedKey = keys.OBSERVATION
    model_jacobian: NestedKey = keys.MODEL_JACOBIAN
    reward_gradient: NestedKey = keys.REWARD_GRADIENT
    model_action_jacobian: NestedKey = keys.MODEL_ACTION_JACOBIAN
    reward_action_gradient: NestedKey = keys.REWARD_ACTION_GRADIENT
    slope_weight: NestedKey = keys.SLOPE_WEIGHT


class EBNNTD3Loss(_ActionSlopes, TD3Loss):
    """TD3's loss (``torchrl.objectives.TD3Loss``, every argument its own) plus E6's slope term on
    each of the twin critics ``Q_i``:

        ``L_slope = mean_t Σ_i C_t (β_s ‖∂Q_i/∂s − ∇̂ˢ_t‖² + β_a ‖∂Q_i/∂a − ∇̂ᵃ_t‖²)`` at ``(s_t, a_t)``,

        ``∇̂ˢ_t = ρˢ_t + γ (1 − term_t) g_{t+1} Jˢ_t``,  ``∇̂ᵃ_t = ρᵃ_t + γ (1 − term_t) g_{t+1} Jᵃ_t``,

    ``g_{t+1} = ∇_s min_i Q'_i(s, clamp(π'(s)))`` at ``s_{t+1}``, the total derivative of TD3's
    bootstrap through the target actor (its target-policy smoothing noise left out: the noise does
    not depend on the state, and the slope taught is the noise-free bootstrap's). ``C_t`` is
    ``("ebnn", "slope_weight")`` (LOB*, :class:`~ebnn_rl.transforms.AccuracyWeighting`), the Jacobians the
    :class:`~ebnn_rl.transforms.StateActionExplainer`'s. The term is added to :meth:`value_loss`
    (TorchRL's TD3 recipe calls it directly) and reported as ``slope_error`` /
    ``action_slope_error`` (unweighted mean squared slope errors) and ``slope_weight`` (mean
    ``C_t``). Gradients reach the critics' parameters only: the targets are constants.

    Args:
        actor_network, qvalue_network: as ``TD3Loss``'s; the critic reads ``observation`` and
            ``action`` (``set_keys`` renames them) and must be differentiable in both.
        slope_coef: ``β_s``. The default is a generic starting point (the point_mass study's kept
            value); each task's tuned one is in ``recipes/config/td3/task/<task>.yaml``.
        action_slope_coef: ``β_a`` (default ``β_s``; ``0`` fits the state slopes only, the ablation).
        **td3_kwargs: ``TD3Loss``'s (``action_spec`` or ``bounds``, ``num_qvalue_nets``,
            ``policy_noise``, ...). The value estimator must be TD(0), TD3's default.
    """

    @dataclasses.dataclass
    class _AcceptedKeys(_SlopeKeys, TD3Loss._AcceptedKeys):
        pass

    default_keys = _AcceptedKeys

    def value_loss(self, tensordict: TensorDictBase) -> tuple[torch.Tensor, dict]:
        """TD3's critic loss plus :meth:`slope_loss`, on a checked batch."""
        return self._checked_critic_loss(super().value_loss, tensordict)

    def actor_loss(self, tensordict: TensorDictBase) -> tuple[torch.Tensor, dict]:
        """TD3's actor loss, on a checked batch."""
        return self._checked_actor_loss(super().actor_loss, tensordict)

    def _critic_slopes(self, tensordict):
        return _critic_slopes(self, tensordict)

    def _target_value(self, next_tensordict, observation):
        return _target_value(self, next_tensordict, observation)


class EBNNDDPGLoss(_ActionSlopes, DDPGLoss):
    """DDPG's loss (``torchrl.objectives.DDPGLoss``, every argument its own) plus E6's slope term
    on its one critic, :class:`EBNNTD3Loss`'s with ``n = 1`` and DDPG's bootstrap:

        ``L_slope = mean_t C_t (β_s ‖∂Q/∂s − ∇̂ˢ_t‖² + β_a ‖∂Q/∂a − ∇̂ᵃ_t‖²)`` at ``(s_t, a_t)``,
        ``g_{t+1} = ∇_s Q'(s, π'(s))`` at ``s_{t+1}`` (the target actor and critic).

    Added to :meth:`loss_value` (so ``forward``'s ``loss_value`` carries it, as TorchRL's DDPG
    recipe reads it) with the same diagnostics; gradients reach the critic only.

    Args:
        actor_network, value_network: as ``DDPGLoss``'s; the critic reads ``observation`` and
            ``action`` and must be differentiable in both.
        slope_coef, action_slope_coef: as :class:`EBNNTD3Loss`'s.
        **ddpg_kwargs: ``DDPGLoss``'s (``delay_actor``, ``delay_value``, ``reduction``, ...). The
            value estimator must be TD(0), DDPG's default.
    """

    @dataclasses.dataclass
    class _AcceptedKeys(_SlopeKeys, DDPGLoss._AcceptedKeys):
        action: NestedKey = keys.ACTION

    default_keys = _AcceptedKeys

    def loss_value(self, tensordict: TensorDictBase) -> tuple[torch.Tensor, dict]:
        """DDPG's critic loss plus :meth:`slope_loss`, on a checked batch."""
        return self._checked_critic_loss(super().loss_value, tensordict)

    def loss_actor(self, tensordict: TensorDictBase) -> tuple[torch.Tensor, dict]:
        """DDPG's actor loss, on a checked batch."""
        return self._checked_actor_loss(super().loss_actor, tensordict)

    def _critic_slopes(self, tensordict):
        """``∂Q/∂s`` ``[1, B, d]`` and ``∂Q/∂a`` ``[1, B, m]``, differentiable in the critic (a double backward)."""
        k = self.tensor_keys
        td = tensordict.select(*self.value_network.in_keys, strict=False).clone()
        obs, act = (td.get(key).detach().clone().requires_grad_(True) for key in (k.observation, k.action))
        td.set(k.observation, obs)
        td.set(k.action, act)
        with self.value_network_params.to_module(self.value_network, preserve_module_state=False):
            q = self.value_network(td).get(k.state_action_value)
        slopes = torch.autograd.grad(q.sum(), (obs, act), create_graph=True)
        return tuple(x.unsqueeze(0) for x in slopes)

    def _target_value(self, next_tensordict, observation):
        """DDPG's bootstrap ``Q'(s, π'(s))`` ``[B, 1]``, differentiable in ``observation``."""
        k = self.tensor_keys
        td = next_tensordict.select(*self.actor_in_keys, *self.value_exclusive_keys, strict=False).clone(False)
        td.set(k.observation, observation)
        with self.target_actor_network_params.to_module(self.actor_network, preserve_module_state=False):
            td = self.actor_network(td)
        with self.target_value_network_params.to_module(self.value_network, preserve_module_state=False):
            return self.value_network(td).get(k.state_action_value)


class MAGELoss(_checks.CheckedWeights, TD3Loss):
    """The action-gradient critic of MAGE (D'Oro & Jaśkowski 2020), a baseline for EBNN-TD3 on the
    same theory: the critic is trained to make the *action gradient* of its TD error through the
    model vanish, at the actor's actions on real states,

        ``δ_i(s, a) = r̂(s, a) + γ (1 − term) min_j Q'_j(ŝ', clamp(π'(ŝ'))) − Q_i(s, a)``,  ``(ŝ', r̂) = M(s, a)``,
        ``L = β_TD · L_TD3 + β_a · mean_s Σ_i ‖∇_a δ_i(s, a)|_{a = π(s)}‖₁``,

    with ``L_TD3`` TD3's critic loss on the real transitions (the paper's TD regulariser) and
    ``term`` the real step's termination (the theory predicts none). Added in :meth:`value_loss`,
    as :class:`EBNNTD3Loss`'s term is; ``action_gradient_norm`` reports the mean norm.

    Args:
        actor_network, qvalue_network, **td3_kwargs: as ``TD3Loss``'s.
        model: the theory ``model(observation, action) -> (next_observation, reward)``,
            differentiable in the action.
        gradient_coef: ``β_a``.
        td_coef: ``β_TD``.
    """

    @dataclasses.dataclass
    class _AcceptedKeys(TD3Loss._AcceptedKeys):
        observation: NestedKey = keys.OBSERVATION

    default_keys = _AcceptedKeys

    def __init__(self, actor_network, qvalue_network, *, model, gradient_coef: float = 1.0, td_coef: float = 0.05,
                 **td3_kwargs):  # fmt: skip
        super().__init__(actor_network, qvalue_network, **td3_kwargs)
        if not callable(model):
            raise TypeError(f"model must be a model(observation, action) -> (next_observation, reward), got {model!r}")
        self.model = model
        self.gradient_coef = _checks.coefficient("gradient_coef", gradient_coef)
        self.td_coef = _checks.coefficient("td_coef", td_coef)
        for p in getattr(model, "parameters", lambda: [])():
            p.requires_grad_(False)  # the theory is given, not learned here

    def value_loss(self, tensordict: TensorDictBase) -> tuple[torch.Tensor, dict]:
        """``β_TD`` TD3's critic loss plus the action-gradient term, on a checked batch."""
        k = self.tensor_keys
        _checks.transitions(self, tensordict, k, real_actions=True, flat=True)
        with _checks.networks_on(self, tensordict, k.observation, k.action):
            loss, metadata = super().value_loss(tensordict)
        if not isinstance(self.value_estimator, TD0Estimator):
            raise ValueError("MAGELoss's TD error is one-step: use TD3's TD0Estimator")
        with _checks.networks_on(self, tensordict, k.observation, k.action):
            norm = self.action_gradient_norm(tensordict)  # [n, B]
        metadata["action_gradient_norm"] = norm.mean().detach()
        per_step = norm.sum(0)
        term = self._reduce_loss(per_step, tensordict=tensordict, weights=self._maybe_get_priority_weight(tensordict))
        return self.td_coef * loss + self.gradient_coef * term, metadata

    def action_gradient_norm(self, tensordict: TensorDictBase) -> torch.Tensor:
        """``‖∇_a δ_i(s, a)|_{a = π(s)}‖₁`` ``[n, B]``, differentiable in the critics."""
        k = self.tensor_keys
        obs = tensordict.get(k.observation).detach()
        with torch.no_grad(), self.actor_network_params.to_module(self.actor_network, preserve_module_state=False):
            acting = self.actor_network(tensordict.select(*self.actor_network.in_keys, strict=False).clone(False))
        action = acting.get(k.action).detach().requires_grad_(True)
        # ∇_a δ_i = ∇_a [r̂ + γ (1 − term) V'(ŝ')] − ∂Q_i/∂a: the model's part is the same for every critic
        live = (~tensordict.get(("next", k.terminated)).bool()).reshape(-1, 1)
        with torch.enable_grad():
            nxt, reward = _checks.model_outputs(self, self.model, obs, action)
            bootstrap = reward + float(self.value_estimator.gamma) * live.to(reward.dtype) * _target_value(
                self, tensordict, nxt
            )
            (through_model,) = torch.autograd.grad(bootstrap.sum(), action)  # [B, m], constant for the critics
        acted = tensordict.select(*self.qvalue_network.in_keys, strict=False).clone(False)
        acted.set(k.observation, obs)
        acted.set(k.action, action.detach())
        _, critic_slope = _critic_slopes(self, acted)  # [n, B, m], differentiable in the critics
        grad = through_model - critic_slope
        return grad.abs().sum(-1)

    def actor_loss(self, tensordict: TensorDictBase) -> tuple[torch.Tensor, dict]:
        """TD3's actor loss, on a checked batch."""
        _checks.observations(self, tensordict, self.tensor_keys.observation)
        with _checks.networks_on(self, tensordict, self.tensor_keys.observation):
            return super().actor_loss(tensordict)


def _critic_slopes(loss: TD3Loss, tensordict: TensorDictBase) -> tuple[torch.Tensor, torch.Tensor]:
    """``∂Q_i/∂s`` ``[n, B, d]`` and ``∂Q_i/∂a`` ``[n, B, m]`` of each critic at the batch's
    observations and actions, differentiable in the critics' parameters (a double backward)."""
    k, n = loss.tensor_keys, loss.num_qvalue_nets
    td = tensordict.select(*loss.qvalue_network.in_keys, strict=False).expand(n, *tensordict.batch_size).clone()
    obs, act = (td.get(key).detach().clone().requires_grad_(True) for key in (k.observation, k.action))
    td.set(k.observation, obs)
    td.set(k.action, act)
    q = loss._vmap_qvalue_network00(td, loss.qvalue_network_params).get(k.state_action_value)
    return torch.autograd.grad(q.sum(), (obs, act), create_graph=True)


def _target_value(loss: TD3Loss, tensordict: TensorDictBase, observation: torch.Tensor) -> torch.Tensor:
    """TD3's bootstrap without its noise, ``min_j Q'_j(s, clamp(π'(s)))`` ``[B, 1]`` at
    ``observation [B, d]`` (the target actor and critics), differentiable in ``observation``."""
    k = loss.tensor_keys
    td = tensordict.select(*loss.actor_network.in_keys, strict=False).clone(False)
    td.set(k.observation, observation)
    with loss.target_actor_network_params.to_module(loss.actor_network, preserve_module_state=False):
        td = loss.actor_network(td)
    td.set(k.action, td.get(k.action).clamp(loss.min_action, loss.max_action))
    q = loss._vmap_qvalue_network00(
        td.select(*loss.qvalue_network.in_keys, strict=False).expand(loss.num_qvalue_nets, *td.batch_size),
        loss.target_qvalue_network_params,
    ).get(k.state_action_value)
    return q.min(0).values
