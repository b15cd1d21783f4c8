"""TD(λ) value and slope targets (E4, E5) as a TorchRL value estimator."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from contextlib import nullcontext

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey
from torchrl.objectives.value.advantages import ValueEstimatorBase

from ebnn_rl import functional as F
from ebnn_rl import keys
from ebnn_rl._utils import network_keys, require


class TDLambdaSlopeEstimator(ValueEstimatorBase):
    """Writes ``Q̂_t`` (E4, TorchRL's TD(λ) return) and ``∇̂_t`` (E5) for ``[*B, T]`` trajectories.

    The value network maps observations to action values ``Q(s, ·)`` ``[*B, A]``: a TorchRL
    module in the ``QValueActor`` mould (reads ``observation``, writes ``action_value``), or any
    callable ``observation -> action values``. At every next state it gives
    ``V(s_{t+1}) = max_a Q(s_{t+1}, a)`` and ``g_{t+1} = ∂Q(s, a*)/∂s`` for the greedy ``a*``:
    read from ``action_value_grad`` ``[*B, A, d]`` when the network writes it (an approximator
    with its own gradients, such as :class:`~ebnn_rl.instance_q.LocalQuadraticQ`), by autograd
    otherwise. Targets are detached. The explainer's ``model_jacobian`` and
    ``reward_gradient`` must be in the data (unless ``slopes=False``).

    Any data, trajectory or not. The recursion chains a step to the one after it in the data
    only where that one is its successor in the world (:func:`ebnn_rl.functional.successor_cuts`:
    ``("next", "observation")`` equals the next step's ``observation`` and the trajectory ids,
    where present, agree); everywhere else, and at the end of the data, the return is cut and
    bootstrapped from ``V(s_{t+1})``. So a ``[slices, T]`` sample from ``SliceSampler`` gets TD(λ)
    targets over each slice, and a batch of several envs flattened with ``reshape(-1)`` is cut at
    each seam instead of chaining one env's last step to the next env's first. A
    ``RandomSampler`` sample gets each transition's one-step target, except where the sample
    happens to hold a transition right before its own successor: those two chain, as in a slice
    (a λ-return over a true piece of trajectory, so right, but not independent of the sample's
    order). With ``lmbda=0`` (``ValueEstimators.TD0``, ``DQNLoss``'s default) every target is
    the one-step one whatever the order.

    Args:
        gamma: discount ``γ`` (paper: 0.8).
        lmbda: trace parameter ``λ`` (paper: 0.7); 0 gives TD(0) targets, 1 Monte-Carlo ones.
        value_network: the (target) Q network.
        slopes: write ``slope_target`` too (E5); ``False`` gives value targets alone and needs
            no explanation in the data (the purely inductive learner).
        curvature: write ``curvature_target`` too (``Ĥ_t``,
            :func:`~ebnn_rl.functional.td_lambda_curvature_estimate`), from the explainer's
            ``model_hessian`` and ``reward_hessian`` and the value network's Hessian at the next
            states: ``action_value_hessian`` ``[*B, A, d, d]`` where the network writes it (a
            ``LocalQuadraticQ(curvature=True)``), by double backward otherwise (forward mode under
            ``torch.compile``).
        time_dim: the time dimension of the data; default: the one named ``"time"``, else the last.
    """

    @dataclasses.dataclass
    class _AcceptedKeys:
        observation: NestedKey = keys.OBSERVATION
        action_value: NestedKey = keys.ACTION_VALUE
        action_value_grad: NestedKey = keys.ACTION_VALUE_GRAD
        reward: NestedKey = keys.REWARD
        done: NestedKey = keys.DONE
        terminated: NestedKey = keys.TERMINATED
        model_jacobian: NestedKey = keys.MODEL_JACOBIAN
        reward_gradient: NestedKey = keys.REWARD_GRADIENT
        value_target: NestedKey = keys.VALUE_TARGET
        slope_target: NestedKey = keys.SLOPE_TARGET
        action_value_hessian: NestedKey = keys.ACTION_VALUE_HESSIAN
        model_hessian: NestedKey = keys.MODEL_HESSIAN
        reward_hessian: NestedKey = keys.REWARD_HESSIAN
        curvature_target: NestedKey = keys.CURVATURE_TARGET
        traj_ids: NestedKey = keys.TRAJ_IDS
        # unused, kept so TorchRL's loss plumbing (which forwards these names) finds them
        advantage: NestedKey = "advantage"
        value: NestedKey = keys.ACTION_VALUE
        steps_to_next_obs: NestedKey = "steps_to_next_obs"
        sample_log_prob: NestedKey = "sample_log_prob"

    default_keys = _AcceptedKeys

    def __init__(
        self,
        *,
        gamma: float,
        lmbda: float,
        value_network: TensorDictModuleBase | Callable[[torch.Tensor], torch.Tensor],
        slopes: bool = True,
        curvature: bool = False,
        time_dim: int | None = None,
        device: torch.device | None = None,
    ):
        F._check_unit_interval(gamma=gamma, lmbda=lmbda)
        if curvature and not slopes:
            raise ValueError("curvature=True needs slopes=True: the curvature recursion carries the slopes")
        if value_network is None or not callable(value_network):
            raise TypeError("value_network must be a module mapping observations to action values")
        super().__init__(value_network=value_network, differentiable=False, device=device)
        self.register_buffer("gamma", torch.tensor(float(gamma)))
        self.register_buffer("lmbda", torch.tensor(float(lmbda)))
        self.time_dim = time_dim
        self.slopes, self.curvature = bool(slopes), bool(curvature)
        self._one_step = float(lmbda) == 0  # TD(0): the one-step targets in closed form

    @property
    def in_keys(self):
        k = self.tensor_keys
        ins = [k.observation, ("next", k.observation), ("next", k.reward), ("next", k.done), ("next", k.terminated)]
        if self.curvature:
            ins += [k.model_hessian, k.reward_hessian]
        return [*ins, k.model_jacobian, k.reward_gradient] if self.slopes else ins

    @property
    def out_keys(self):
        k = self.tensor_keys
        if self.curvature:
            return [k.value_target, k.slope_target, k.curvature_target]
        return [k.value_target, k.slope_target] if self.slopes else [k.value_target]

    def forward(
        self, tensordict: TensorDictBase, *, params=None, target_params: TensorDictBase | None = None, **kwargs
    ) -> TensorDictBase:
        """Writes ``value_target`` ``[*B, T, 1]``, (with ``slopes``) ``slope_target`` ``[*B, T, d]``
        and (with ``curvature``) ``curvature_target`` ``[*B, T, d, d]``."""
        for key, target in zip(self.out_keys, self.estimate(tensordict, target_params=target_params)):
            tensordict.set(key, target)
        return tensordict

    def value_estimate(self, tensordict, target_params=None, next_value=None, **kwargs) -> torch.Tensor:
        """``Q̂`` only (``[*B, T, 1]``), for losses that ask TorchRL's way."""
        return self.estimate(tensordict, target_params=target_params)[0]

    def estimate(self, tensordict: TensorDictBase, *, target_params=None) -> tuple[torch.Tensor, ...]:
        """``(Q̂, ∇̂)`` (``(Q̂,)`` without ``slopes``, ``(Q̂, ∇̂, Ĥ)`` with ``curvature``) for the data
        in ``tensordict``, without writing them."""
        k = self.tensor_keys
        reward, done, terminated = (self._get(tensordict, ("next", key)) for key in (k.reward, k.done, k.terminated))
        obs, next_obs = self._get(tensordict, k.observation), self._get(tensordict, ("next", k.observation))
        F._check_finite(**{repr(k.observation): obs, repr(("next", k.observation)): next_obs,
                            repr(("next", k.reward)): reward})  # fmt: skip
        time_dim = self._get_time_dim(None, tensordict) - tensordict.ndim - 1
        # a step whose successor in the data is not its successor in the world ends its return there
        cut = done.bool() | F.successor_cuts(obs, next_obs, done, tensordict.get(k.traj_ids, None), time_dim=time_dim)
        if self.curvature:
            value, grad, hessian = self.next_state_value_grad_hessian(next_obs, target_params=target_params)
        else:
            value, grad = self.next_state_value_and_grad(next_obs, target_params=target_params, grad=self.slopes)
        value_target = F.td_lambda_value_estimate(
            self.gamma, self._trace, value, reward.to(value.dtype), cut, terminated, time_dim=time_dim
        )
        if not self.slopes:
            return (value_target,)
        jacobian, reward_grad = self._get(tensordict, k.model_jacobian), self._get(tensordict, k.reward_gradient)
        if self.curvature:
            model_hessian, reward_hessian = (self._get(tensordict, key) for key in (k.model_hessian, k.reward_hessian))
            slope_target, curvature_target = F.td_lambda_curvature_estimate(
                self.gamma, self._trace, grad, hessian, reward_grad, reward_hessian, jacobian, model_hessian, cut,
                terminated, time_dim=time_dim,
            )  # fmt: skip
            return value_target, slope_target, curvature_target
        slope_target = F.td_lambda_slope_estimate(
            self.gamma, self._trace, grad, reward_grad, jacobian, cut, terminated, time_dim=time_dim
        )
        return value_target, slope_target

    def next_state_value_and_grad(self, observation: torch.Tensor, *, target_params=None, grad: bool = True):
        """``V(s) = max_a Q(s, a)`` ``[*B, 1]`` and ``g = ∂Q(s, a*)/∂s`` ``[*B, d]`` (``None``
        without ``grad``), detached."""
        F._check_finite(**{"next observation": observation})
        context = target_params.to_module(self.value_network) if target_params is not None else nullcontext()
        if grad and torch.compiler.is_compiling() and not self._writes_grad():
            # compiled: g by forward mode (one jvp per state entry), as the loss's ∂Q/∂s; autograd.grad
            # inside a compiled region breaks the graph
            with context, torch.no_grad():
                best = lambda o: self._action_values(o)[0].max(-1, keepdim=True).values  # noqa: E731
                return F.input_gradient(best, observation.detach())
        obs = observation.detach().requires_grad_(grad)
        with context, torch.set_grad_enabled(grad):
            action_value, action_value_grad, _ = self._action_values(obs)
            value, best = action_value.max(-1, keepdim=True)
            if not grad:
                return value.detach(), None
            if action_value_grad is None:
                (slope,) = torch.autograd.grad(value.sum(), obs)
            else:
                index = best.unsqueeze(-1).expand(*best.shape, action_value_grad.shape[-1])
                slope = action_value_grad.gather(-2, index).squeeze(-2)
        return value.detach(), slope.detach()

    def next_state_value_grad_hessian(self, observation: torch.Tensor, *, target_params=None):
        """``V(s)`` ``[*B, 1]``, ``g = ∂Q(s, a*)/∂s`` ``[*B, d]`` and ``G = ∂²Q(s, a*)/∂s²``
        ``[*B, d, d]`` for the greedy ``a*``, detached: the network's own ``action_value_hessian``
        where it writes one, else by double backward (compiled: forward mode,
        :func:`~ebnn_rl.functional.input_hessian`, the same numbers)."""
        F._check_finite(**{"next observation": observation})
        context = target_params.to_module(self.value_network) if target_params is not None else nullcontext()
        obs = observation.detach()
        with context, torch.no_grad():
            if self._writes_hessian():
                action_value, grads, hessians = self._action_values(obs)
                value, best = action_value.max(-1, keepdim=True)
                slope = grads.gather(-2, best.unsqueeze(-1).expand(*best.shape, grads.shape[-1])).squeeze(-2)
                index = best[..., None, None].expand(*best.shape, *hessians.shape[-2:])
                return value, slope, hessians.gather(-3, index).squeeze(-3)
            if torch.compiler.is_compiling():  # autograd.grad inside a compiled region breaks the graph
                return F.input_hessian(lambda o: self._action_values(o)[0].max(-1, keepdim=True).values, obs)
            with torch.enable_grad():  # reverse over reverse, d + 1 backward passes: 14x faster than forward mode
                x = obs.requires_grad_(True)
                value = self._action_values(x)[0].max(-1, keepdim=True).values  # the greedy branch's value
                (slope,) = torch.autograd.grad(value.sum(), x, create_graph=True)
                entries = range(x.shape[-1])
                columns = [torch.autograd.grad(slope[..., j].sum(), x, retain_graph=True, allow_unused=True,
                                               materialize_grads=True)[0] for j in entries]  # 0 for a linear Q
            hessian = torch.stack(columns, dim=-1)
            return value.detach(), slope.detach(), 0.5 * (hessian + hessian.mT)

    def _writes_hessian(self) -> bool:
        """Whether the value network writes its own ``action_value_hessian``."""
        return self.tensor_keys.action_value_hessian in getattr(self.value_network, "out_keys", ())

    def _load_from_state_dict(self, *args, **kwargs):
        super()._load_from_state_dict(*args, **kwargs)
        self._one_step = float(self.lmbda) == 0  # follows a loaded λ (read once, on the host)

    @property
    def _trace(self):
        """``λ`` for the math: a Python 0 for TD(0) (no recursion), else the buffer."""
        return 0.0 if self._one_step else self.lmbda

    def _writes_grad(self) -> bool:
        """Whether the value network writes its own ``action_value_grad`` (a LocalQuadraticQ)."""
        out_keys = getattr(self.value_network, "out_keys", ())
        return self.tensor_keys.action_value_grad in out_keys

    def _action_values(self, obs: torch.Tensor):
        """``Q(s, ·)`` ``[*B, A]``, and the network's own gradients and Hessians if it writes them (else ``None``)."""
        k = self.tensor_keys
        net = self.value_network
        if isinstance(net, TensorDictModuleBase):
            in_key, out_key = network_keys(net, k.observation, k.action_value)
            out = net(TensorDict({in_key: obs}, batch_size=obs.shape[:-1]))
            action_value = out.get(out_key, None)
            if action_value is None:
                raise KeyError(f"the value network wrote no {out_key!r} (its out_keys: {net.out_keys})")
            return action_value, out.get(k.action_value_grad, None), out.get(k.action_value_hessian, None)
        return net(obs), None, None

    def _get(self, tensordict: TensorDictBase, key: NestedKey) -> torch.Tensor:
        return require(tensordict, key, self)


class PrecomputedTargets(ValueEstimatorBase):
    """An estimator that uses the ``value_target`` and ``slope_target`` already in the data.

    For :class:`~ebnn_rl.objectives.EBNNLoss` when targets are computed elsewhere, e.g. once per
    replay sweep by a :class:`TDLambdaSlopeEstimator` over whole stored episodes, or given.
    """

    @dataclasses.dataclass
    class _AcceptedKeys(TDLambdaSlopeEstimator._AcceptedKeys):
        pass

    default_keys = _AcceptedKeys

    def __init__(self):
        super().__init__(value_network=None)

    @property
    def in_keys(self):
        return [self.tensor_keys.value_target, self.tensor_keys.slope_target]

    @property
    def out_keys(self):
        return self.in_keys

    def forward(self, tensordict: TensorDictBase, **kwargs) -> TensorDictBase:
        for key in self.in_keys:
            require(tensordict, key, self)
        return tensordict

    def value_estimate(self, tensordict, target_params=None, next_value=None, **kwargs) -> torch.Tensor:
        return require(tensordict, self.tensor_keys.value_target, self)
