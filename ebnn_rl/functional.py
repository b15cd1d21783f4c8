"""EBNN's math as pure tensor functions (DESIGN section 4, equations E2-E5, and E5's curvature).

Conventions, as in ``torchrl.objectives.value.functional``: trajectories are ``[*B, T, F]`` with
time at ``time_dim`` (default ``-2``, the dimension before the features); ``done[..., t]``
marks the last step of an episode (or a cut: truncation, the end of a sampled slice) and
``terminated[..., t]`` a true ending, after which nothing is bootstrapped. Slopes are row
vectors: ``(v J)_j = Σ_i v_i J_ij`` with ``J[i, j] = ∂s'_i/∂s_j``.

Reference: Mitchell & Thrun (1993), "Explanation-Based Neural Network Learning for Robot
Control", NIPS 5, sections 2.3 (LOB*) and 2.4 (Eq. 1 and its derivative).
"""

from __future__ import annotations

import contextlib
import contextvars
import math
from collections.abc import Sequence

import torch
from torchrl.objectives.value.functional import td_lambda_return_estimate

__all__ = [
    "check_angle_dims",
    "checks_value",
    "input_gradient",
    "input_hessian",
    "model_curvature_explanation",
    "model_explanation",
    "n_step_accuracy",
    "one_step_accuracy",
    "prediction_error",
    "prediction_residual",
    "residual_error",
    "state_action_explanation",
    "successor_cuts",
    "td_lambda_action_slope_estimate",
    "td_lambda_curvature_estimate",
    "td_lambda_slope_estimate",
    "td_lambda_value_estimate",
    "value_checks",
    "wrap_angle",
]

_MODES = ("host", "always", "never")
# A context variable, not a module global: each thread and asyncio task sees its own setting.
_VALUE_CHECKS: contextvars.ContextVar[str] = contextvars.ContextVar("ebnn_rl_value_checks", default="host")


@contextlib.contextmanager
def value_checks(mode: str):
    """Sets, for the block, when the library checks tensor *values* (NaN, ranges) in its hot paths:
    ``"host"`` (default) on CPU tensors only, where a check costs no device sync; ``"always"``
    (debugging on an accelerator: each check synchronises); ``"never"``. Shapes are always
    checked, and nothing is checked while ``torch.compile`` traces (no graph breaks).

        with ebnn_rl.functional.value_checks("always"): loss(batch)
    """
    if mode not in _MODES:
        raise ValueError(f"mode must be one of {_MODES}, got {mode!r}")
    token = _VALUE_CHECKS.set(mode)
    try:
        yield
    finally:
        _VALUE_CHECKS.reset(token)


def checks_value(tensor: torch.Tensor) -> bool:
    """Whether a value check on ``tensor`` runs now (see :func:`value_checks`)."""
    if torch.compiler.is_compiling():  # first: dynamo cannot trace a ContextVar read (a graph break)
        return False
    mode = _VALUE_CHECKS.get()
    return mode == "always" or (mode == "host" and tensor.device.type == "cpu")


def wrap_angle(angle):
    """``wrap(θ) = π − ((π − θ) mod 2π)`` in (−π, π]; derivative 1 everywhere but at the cut.
    Tensors, numpy arrays and floats alike (``%`` is ``torch.remainder`` / ``np.mod``: the
    divisor's sign), so the task's numpy code and the library wrap the same way."""
    return math.pi - (math.pi - angle) % (2 * math.pi)


def check_angle_dims(angle_dims, obs_dim: int) -> tuple[int, ...]:
    """The bearing entries ``angle_dims`` as sorted distinct indices in ``[0, obs_dim)``, or a
    ``ValueError`` naming them."""
    dims = tuple(sorted(int(i) for i in angle_dims))
    if any(not 0 <= i < obs_dim for i in dims) or len(set(dims)) != len(dims):
        raise ValueError(f"angle_dims must be distinct indices in [0, {obs_dim}), got {tuple(angle_dims)}")
    return dims


def _check_unit_interval(**values) -> None:
    for name, value in values.items():
        v = torch.as_tensor(value)
        if not checks_value(v):
            continue
        if v.numel() == 1:  # a scalar is compared on the host: one read instead of four ops
            inside = 0 <= v.item() <= 1  # False for NaN
        else:
            inside = bool(torch.isfinite(v).all() and (v >= 0).all() and (v <= 1).all())
        if not inside:
            got = repr(value) if v.numel() == 1 else _extent(v)
            raise ValueError(f"{name} must lie in [0, 1], got {got}")


def _extent(t: torch.Tensor) -> str:
    """A tensor's range in a few words, for an error message (a batch's values would fill a screen)."""
    finite = t[torch.isfinite(t)]
    where = f"min {finite.min().item():.3g}, max {finite.max().item():.3g}" if finite.numel() else "no finite entry"
    return f"{where}, {int((~torch.isfinite(t)).sum())} NaN or inf of {t.numel()}"


def _check_finite(**tensors) -> None:
    checked = {name: t for name, t in tensors.items() if t.dtype.is_floating_point and checks_value(t)}
    if len(checked) > 1:  # one read for all: a sum in float64 is finite iff every entry is
        sums = torch.stack([t.sum(dtype=torch.float64).to(next(iter(checked.values())).device)
                            for t in checked.values()])  # fmt: skip
        if bool(torch.isfinite(sums).all()):
            return
    for name, t in checked.items():  # name the first at fault
        if not torch.isfinite(t).all():
            raise ValueError(f"{name} has NaN or inf entries")


def _check_trailing(name: str, tensor: torch.Tensor, ndim_min: int, trailing: tuple) -> None:
    if tensor.ndim < ndim_min or tuple(tensor.shape[len(tensor.shape) - len(trailing) :]) != trailing:
        want = ", ".join(["*B", "T", *map(str, trailing)])
        raise ValueError(f"{name} must have shape [{want}], got {tuple(tensor.shape)}")


def prediction_error(
    predicted_observation: torch.Tensor,
    observation: torch.Tensor,
    predicted_reward: torch.Tensor,
    reward: torch.Tensor,
    *,
    state_scale: float | torch.Tensor = 1.0,
    reward_scale: float = 1.0,
    angle_dims: Sequence[int] = (),
) -> torch.Tensor:
    """E2's error of one explained step:
    ``e = ‖(ŝ' − s') / σ_s‖₂ + |r̂ − r| / σ_r``, entries in ``angle_dims`` differenced on the circle.

    Shapes: ``predicted_observation``, ``observation`` ``[*B, d]``; rewards ``[*B, 1]``;
    ``state_scale`` a scalar or ``[d]``. Returns ``e`` ``[*B, 1]``.
    """
    delta = _scaled_state_delta(predicted_observation, observation, predicted_reward, reward, state_scale,
                                reward_scale, angle_dims)  # fmt: skip
    return torch.linalg.vector_norm(delta, dim=-1, keepdim=True) + (predicted_reward - reward).abs() / reward_scale


def residual_error(residual: torch.Tensor) -> torch.Tensor:
    """E2's error of a scaled residual ``ρ = [δ_s, δ_r]`` (:func:`prediction_residual`):
    ``e = ‖δ_s‖₂ + |δ_r|``; ``residual [*B, d + 1]`` -> ``[*B, 1]``. Of one step's residual it is
    :func:`prediction_error`; of the mean residual of several steps, the error of the theory's
    mean prediction there, in which zero-mean noise in the outcomes averages out and a bias does not.
    """
    if residual.ndim < 1 or residual.shape[-1] < 2:
        raise ValueError(f"residual must be [*B, d + 1] with d >= 1, got shape {tuple(residual.shape)}")
    return torch.linalg.vector_norm(residual[..., :-1], dim=-1, keepdim=True) + residual[..., -1:].abs()


def prediction_residual(
    predicted_observation: torch.Tensor,
    observation: torch.Tensor,
    predicted_reward: torch.Tensor,
    reward: torch.Tensor,
    *,
    state_scale: float | torch.Tensor = 1.0,
    reward_scale: float = 1.0,
    angle_dims: Sequence[int] = (),
) -> torch.Tensor:
    """E2's signed, scaled residual of one explained step:
    ``ρ = [(ŝ' − s') / σ_s, (r̂ − r) / σ_r]``, entries in ``angle_dims`` differenced on the circle.

    Shapes as :func:`prediction_error`'s; returns ``ρ`` ``[*B, d + 1]``.
    """
    delta = _scaled_state_delta(predicted_observation, observation, predicted_reward, reward, state_scale,
                                reward_scale, angle_dims)  # fmt: skip
    return torch.cat([delta, (predicted_reward - reward) / reward_scale], dim=-1)


def _scaled_state_delta(predicted_observation, observation, predicted_reward, reward, state_scale, reward_scale,
                        angle_dims) -> torch.Tensor:  # fmt: skip
    """``(ŝ' − s') / σ_s`` ``[*B, d]`` (angles on the circle), the arguments checked first."""
    if predicted_observation.shape != observation.shape:
        raise ValueError(
            f"predicted_observation {tuple(predicted_observation.shape)} and observation "
            f"{tuple(observation.shape)} must have the same shape"
        )
    if predicted_reward.shape != reward.shape or reward.shape != (*observation.shape[:-1], 1):
        raise ValueError(
            f"predicted_reward {tuple(predicted_reward.shape)} and reward {tuple(reward.shape)} "
            f"must both be [*B, 1] for observations {tuple(observation.shape)}"
        )
    state_scale = torch.as_tensor(state_scale, dtype=observation.dtype, device=observation.device)
    if checks_value(state_scale) and ((state_scale <= 0).any() or not reward_scale > 0):
        raise ValueError(f"state_scale and reward_scale must be positive, got {state_scale.tolist()}, {reward_scale}")
    _check_finite(predicted_observation=predicted_observation, observation=observation, reward=reward)
    delta = predicted_observation - observation
    if angle_dims:
        is_angle = torch.zeros(delta.shape[-1], dtype=torch.bool, device=delta.device)
        is_angle[list(angle_dims)] = True
        delta = torch.where(is_angle, wrap_angle(delta), delta)
    return delta / state_scale


def one_step_accuracy(predicted, observed, max_error: float, **error_kwargs) -> torch.Tensor:
    """E2, LOB*'s one-step accuracy: ``c = clamp(1 − e / e_max, 0, 1)``.

    ``predicted`` and ``observed`` are ``(ŝ', r̂)`` and ``(s', r)`` pairs of ``[*B, d]`` and
    ``[*B, 1]`` tensors, ``e`` their :func:`prediction_error` (``error_kwargs`` go to it) and
    ``e_max = max_error`` the error at which a step is trusted no more. Returns ``[*B, 1]``.
    """
    if not max_error > 0 or not math.isfinite(max_error):
        raise ValueError(f"max_error must be positive and finite, got {max_error!r}")
    (pred_obs, pred_rew), (obs, rew) = predicted, observed
    error = prediction_error(pred_obs, obs, pred_rew, rew, **error_kwargs)
    return (1.0 - error / max_error).clamp(0.0, 1.0)


def n_step_accuracy(accuracy: torch.Tensor, done: torch.Tensor, *, time_dim: int = -2) -> torch.Tensor:
    """E3, LOB*'s n-step accuracy: ``C_t = ∏_{k=t}^{t_end} c_k``, the product of the one-step
    accuracies from step ``t`` to the last step ``t_end`` of its episode.

    The product restarts after every ``done``, so it works on ``[*B, T, 1]`` batches and on a
    flat ``"cat"`` layout ``[ΣT, 1]`` of several episodes back to back. An episode running off
    the end of the data is multiplied to the end of the data. Properties (paper, section 2.3):
    ``C = 1`` for a perfect theory, non-increasing toward the episode start, ``C >= 0``.

    Shapes: ``accuracy``, ``done`` ``[*B, T, 1]``. Returns ``[*B, T, 1]``.
    """
    if accuracy.shape != done.shape:
        raise ValueError(f"accuracy {tuple(accuracy.shape)} and done {tuple(done.shape)} must have the same shape")
    if accuracy.ndim < 2:
        raise ValueError(f"accuracy must have shape [*B, T, 1], got {tuple(accuracy.shape)}")
    _check_finite(accuracy=accuracy)
    if checks_value(accuracy) and ((accuracy < 0).any() or (accuracy > 1).any()):
        raise ValueError("accuracy must lie in [0, 1]")
    acc, done = accuracy.movedim(time_dim, 0), done.movedim(time_dim, 0).bool()
    out = torch.empty_like(acc)
    if acc.shape[0] == 0:  # no steps: nothing to weight
        return out.movedim(0, time_dim)
    carry = torch.ones_like(acc[0])
    for t in reversed(range(acc.shape[0])):
        carry = acc[t] * torch.where(done[t], torch.ones_like(carry), carry)
        out[t] = carry
    return out.movedim(0, time_dim)


def successor_cuts(
    observation: torch.Tensor,
    next_observation: torch.Tensor,
    done: torch.Tensor,
    traj_ids: torch.Tensor | None = None,
    *,
    time_dim: int = -2,
) -> torch.Tensor:
    """Where the data's next step is not the world's next step:

        ``cut_t = ¬done_t ∧ (s'_t ≠ s_{t+1} ∨ id_t ≠ id_{t+1})``  for ``t < T − 1``, else ``False``,

    with ``s'_t`` the next observation of step ``t``, ``s_{t+1}`` the observation of the step
    that follows it in the data and ``id`` the trajectory ids (when given). A TD(λ) recursion
    may chain step ``t`` to step ``t + 1`` only where ``cut_t`` is ``False``; where it is
    ``True``, the return is cut there (bootstrapped from ``V(s'_t)``), exactly as at the end of a
    sampled slice. That makes E4 and E5 right on data that is not one trajectory: a
    ``RandomSampler`` sample (a cut at every step but where a transition happens to precede its
    own successor), a batch of several envs flattened with ``reshape(-1)`` (a cut at each seam),
    a cut ``frames_per_batch`` batch.
    Stitching at an identical observation is no cut: under the Markov property the steps after
    it are a trajectory from that state.

    Shapes: ``observation``, ``next_observation`` ``[*B, T, d]``; ``done`` ``[*B, T, 1]``;
    ``traj_ids`` ``[*B, T]`` or ``[*B, T, 1]``. Returns ``[*B, T, 1]`` bool.
    """
    if observation.shape != next_observation.shape:
        raise ValueError(
            f"observation {tuple(observation.shape)} and next observation {tuple(next_observation.shape)} "
            "must have the same shape"
        )
    if tuple(done.shape) != (*observation.shape[:-1], 1):
        raise ValueError(f"done must have shape {(*observation.shape[:-1], 1)}, got {tuple(done.shape)}")
    obs, nxt, done = (x.movedim(time_dim, 0) for x in (observation, next_observation, done))
    T = obs.shape[0]
    cut = torch.zeros_like(done, dtype=torch.bool)
    if T < 2:
        return cut.movedim(0, time_dim)
    broken = (nxt[:-1] != obs[1:]).any(-1, keepdim=True)
    if traj_ids is not None:
        ids = traj_ids.reshape(done.movedim(0, time_dim).shape).movedim(time_dim, 0)
        broken = broken | (ids[:-1] != ids[1:])
    cut[:-1] = broken & ~done[:-1].bool()
    return cut.movedim(0, time_dim)


def model_explanation(model, observation: torch.Tensor, action: torch.Tensor):
    """E1 for any model ``M(s, a) -> (ŝ', r̂)``: ``(ŝ', r̂, J, ρ)`` with

        ``J[..., i, j] = ∂ŝ'_i/∂s_j``,  ``ρ[..., j] = ∂r̂/∂s_j``,

    by forward-mode autograd (``torch.func.jvp``): one pass per state entry ``j`` with the tangent
    ``e_j`` at every sample at once, so the model must treat the samples of a batch
    independently (no batch statistics). No gradient flows into the model.

    Shapes: ``observation`` ``[*B, d]``; ``action`` as the model takes it. Returns ``[*B, d]``,
    ``[*B, 1]``, ``[*B, d, d]``, ``[*B, d]``.
    """
    obs = observation.detach()
    with torch.no_grad():  # forward-mode tangents still flow; no graph into the model's parameters
        columns = [torch.func.jvp(lambda s: model(s, action), (obs,), (_basis(obs, j),)) for j in range(obs.shape[-1])]
    (next_obs, reward), _ = columns[0]
    _check_model_outputs(next_obs, reward, obs)
    jac = torch.stack([tangent[0] for _, tangent in columns], dim=-1)  # column j: ∂ŝ'/∂s_j
    rho = torch.cat([tangent[1] for _, tangent in columns], dim=-1)
    return next_obs, reward, jac, rho


def _check_model_outputs(next_obs: torch.Tensor, reward: torch.Tensor, obs: torch.Tensor) -> None:
    if next_obs.shape != obs.shape or reward.shape != (*obs.shape[:-1], 1):
        raise ValueError(
            f"the model must return next observations {tuple(obs.shape)} and rewards {(*obs.shape[:-1], 1)}, "
            f"got {tuple(next_obs.shape)} and {tuple(reward.shape)}"
        )


def state_action_explanation(model, observation: torch.Tensor, action: torch.Tensor):
    """E1 for a model of real-valued actions ``M(s, a) -> (ŝ', r̂)``: ``(ŝ', r̂, Jˢ, ρˢ, Jᵃ, ρᵃ)``

        ``Jˢ[..., i, j] = ∂ŝ'_i/∂s_j``, ``ρˢ[..., j] = ∂r̂/∂s_j``,
        ``Jᵃ[..., i, k] = ∂ŝ'_i/∂a_k``, ``ρᵃ[..., k] = ∂r̂/∂a_k``,

    by forward mode (``torch.func.jvp``), one pass per state and action entry for every sample
    at once (the model must treat samples independently). No gradient flows into the model.

    Shapes: ``observation`` ``[*B, d]``, ``action`` ``[*B, m]`` (floating). Returns ``[*B, d]``,
    ``[*B, 1]``, ``[*B, d, d]``, ``[*B, d]``, ``[*B, d, m]``, ``[*B, m]``.
    """
    obs, act = observation.detach(), action.detach()
    if not act.dtype.is_floating_point or act.ndim < 1 or act.shape[:-1] != obs.shape[:-1]:
        raise ValueError(
            f"action must be a real-valued [*B, m] batch beside observations {tuple(obs.shape)}, got "
            f"{act.dtype} {tuple(act.shape)}"
        )
    act = act.to(obs.dtype)
    zero_s, zero_a = torch.zeros_like(obs), torch.zeros_like(act)
    with torch.no_grad():
        state_cols = [torch.func.jvp(model, (obs, act), (_basis(obs, j), zero_a))[1] for j in range(obs.shape[-1])]
        action_cols = [torch.func.jvp(model, (obs, act), (zero_s, _basis(act, k)))[1] for k in range(act.shape[-1])]
        next_obs, reward = model(obs, act)
    _check_model_outputs(next_obs, reward, obs)

    def columns(cols):  # [*B, d, n] and [*B, n] from n (∂ŝ', ∂r̂) tangents
        return torch.stack([c[0] for c in cols], dim=-1), torch.cat([c[1] for c in cols], dim=-1)

    (jac_s, rho_s), (jac_a, rho_a) = columns(state_cols), columns(action_cols)
    return next_obs, reward, jac_s, rho_s, jac_a, rho_a


def input_gradient(f, observation: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """``(q, ∂q/∂s)`` for ``q = f(s)`` ``[*B, 1]`` at ``s = observation`` ``[*B, d]``, by forward
    mode: ``(∂q/∂s)_j = jvp(f, s, e_j)``, one pass per state entry for every sample at once
    (``f`` must treat samples independently). Differentiable in ``f``'s parameters without a
    double backward, so it runs under ``torch.compile``; E6's ``∂Q(s, a_t)/∂s``. Returns
    ``[*B, 1]`` and ``[*B, d]``."""
    columns = [torch.func.jvp(f, (observation,), (_basis(observation, j),)) for j in range(observation.shape[-1])]
    q = columns[0][0]
    if q.shape != (*observation.shape[:-1], 1):
        raise ValueError(f"f must map observations {tuple(observation.shape)} to [*B, 1], got {tuple(q.shape)}")
    return q, torch.cat([tangent for _, tangent in columns], dim=-1)


def model_curvature_explanation(model, observation: torch.Tensor, action: torch.Tensor):
    """E1 with second derivatives, for any model ``M(s, a) -> (ŝ', r̂)``: ``(ŝ', r̂, J, ρ, ∇²M, ∇²r̂)``

        ``∇²M[..., k, i, j] = ∂²ŝ'_k/∂s_i∂s_j``,  ``∇²r̂[..., i, j] = ∂²r̂/∂s_i∂s_j``,

    with ``J`` and ``ρ`` as :func:`model_explanation` gives them, by forward over forward mode
    (``torch.func.jvp`` of a ``jvp``): one pass per pair ``i <= j`` with the tangents ``e_i``,
    ``e_j`` at every sample at once (the model must treat samples independently), the other half
    by symmetry. No gradient flows into the model.

    Shapes: ``observation`` ``[*B, d]``. Returns ``[*B, d]``, ``[*B, 1]``, ``[*B, d, d]``, ``[*B, d]``,
    ``[*B, d, d, d]``, ``[*B, d, d]``.
    """
    next_obs, reward, jac, rho = model_explanation(model, observation, action)
    obs, d = observation.detach(), observation.shape[-1]

    def along(i):  # s -> ∂(ŝ', r̂)/∂s_i at s
        return lambda s: torch.func.jvp(lambda x: model(x, action), (s,), (_basis(s, i),))[1]

    second = obs.new_zeros(*obs.shape[:-1], d + 1, d, d)  # [*B, d + 1, d, d]: (ŝ', r̂) entries first
    with torch.no_grad():
        for i in range(d):
            for j in range(i, d):
                ds, dr = torch.func.jvp(along(i), (obs,), (_basis(obs, j),))[1]
                second[..., i, j] = second[..., j, i] = torch.cat([ds, dr], dim=-1)
    return next_obs, reward, jac, rho, second[..., :d, :, :], second[..., d, :, :]


def input_hessian(f, observation: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """``(q, ∂q/∂s, ∂²q/∂s²)`` for ``q = f(s)`` ``[*B, 1]`` at ``s = observation`` ``[*B, d]``:
    the Hessian column ``j`` is the forward-mode derivative of :func:`input_gradient` along
    ``e_j`` (``d`` passes of ``d`` passes, every sample at once; ``f`` must treat samples
    independently). The bootstrap's curvature ``∇²V(s_{t+1})`` of
    :func:`td_lambda_curvature_estimate`. Returns ``[*B, 1]``, ``[*B, d]``, ``[*B, d, d]``."""
    def slope_and_value(s):  # the slope, differentiated along e_j; the value rides along as aux
        q, slope = input_gradient(f, s)
        return slope, q

    columns = [torch.func.jvp(slope_and_value, (observation,), (_basis(observation, j),), has_aux=True)
               for j in range(observation.shape[-1])]  # fmt: skip
    slope, _, q = columns[0]
    hessian = torch.stack([column for _, column, _ in columns], dim=-1)
    return q, slope, 0.5 * (hessian + hessian.mT)  # symmetric up to rounding: made exactly so


def _basis(like: torch.Tensor, j: int) -> torch.Tensor:
    """``e_j`` at every sample: ``[*B, d]``, the state-entry basis vector ``j``. Contiguous: a
    broadcast view of ``eye[j]`` fails under ``torch.compile`` with dynamic shapes (a slice
    sampler's batches), whose forward-mode tangents must not carry a storage offset."""
    e = torch.arange(like.shape[-1], device=like.device) == j
    return e.to(like.dtype).expand(like.shape).contiguous()


def td_lambda_value_estimate(
    gamma: float,
    lmbda: float,
    next_state_value: torch.Tensor,
    reward: torch.Tensor,
    done: torch.Tensor,
    terminated: torch.Tensor,
    *,
    time_dim: int = -2,
) -> torch.Tensor:
    """E4 (Eq. 1 with general rewards), computed by TorchRL's ``td_lambda_return_estimate``:
    ``Q̂_t = r_t + γ (1 − term_t) [(1 − λ) V(s_{t+1}) + λ Q̂_{t+1}]``, with ``Q̂_{t+1}``
    replaced by ``V(s_{t+1})`` where the episode is cut (``done`` and not ``terminated``). A
    Python ``lmbda == 0`` is the one-step target ``r_t + γ (1 − term_t) V(s_{t+1})``, in closed form.

    Shapes: all ``[*B, T, 1]``; ``next_state_value = V(s_{t+1}) = max_a Q(s_{t+1}, a)``.
    """
    _check_unit_interval(gamma=gamma, lmbda=lmbda)
    for name, t in (("reward", reward), ("done", done), ("terminated", terminated)):
        if t.shape != next_state_value.shape:
            raise ValueError(f"{name} {tuple(t.shape)} must match next_state_value {tuple(next_state_value.shape)}")
    _check_finite(next_state_value=next_state_value, reward=reward)
    if isinstance(lmbda, int | float) and lmbda == 0:  # one step: no recursion, no layout (compiles whole)
        return reward + gamma * (~terminated.bool()).to(reward.dtype) * next_state_value
    if next_state_value.shape[time_dim] == 0:  # no steps: no targets (TorchRL's return needs one)
        return torch.empty_like(next_state_value)
    layout = _layout(done.movedim(time_dim, 0)[..., 0])
    value, rew, cut, term = (layout.pad(t.movedim(time_dim, 0)) for t in (next_state_value, reward, done, terminated))
    cut = cut.bool() | layout.last_step  # each episode ends in a cut (the data's end too)
    padded = td_lambda_return_estimate(gamma, lmbda, value, rew, cut, term.bool(), time_dim=0)
    return layout.unpad(padded).movedim(0, time_dim)


def td_lambda_slope_estimate(
    gamma: float,
    lmbda: float,
    next_state_value_grad: torch.Tensor,
    reward_grad: torch.Tensor,
    model_jacobian: torch.Tensor,
    done: torch.Tensor,
    terminated: torch.Tensor,
    *,
    time_dim: int = -2,
) -> torch.Tensor:
    """E5, the slope target (the derivative of Eq. 1 through the action models):

        ``∇̂_t = ρ_t + γ (1 − term_t) [(1 − λ) g_{t+1} + λ ∇̂_{t+1}] J_t``

    with ``ρ_t = ∂r̂_{a_t}/∂s (s_t)`` (``reward_grad``), ``J_t = ∂M_{a_t}/∂s (s_t)``
    (``model_jacobian``) and ``g_{t+1} = ∂Q(s, a*_{t+1})/∂s`` at ``s_{t+1}``
    (``next_state_value_grad``, ``a*`` the greedy action). Where the episode is cut (``done``
    and not ``terminated``), ``∇̂_{t+1}`` is replaced by ``g_{t+1}``; at a terminal step
    ``∇̂_t = ρ_t``. The masking is that of TorchRL's ``td_lambda_return_estimate``: the last
    step of the data is a cut. Unlike the seed's printed formula, ``J_t`` multiplies the ``λ``
    term too, as the chain rule requires (``∇̂_{t+1}`` is a derivative w.r.t. ``s_{t+1}``).

    Shapes: ``next_state_value_grad``, ``reward_grad`` ``[*B, T, d]``; ``model_jacobian``
    ``[*B, T, d, d]``; ``done``, ``terminated`` ``[*B, T, 1]``. Returns ``[*B, T, d]``.
    Vectorised over the batch; a reverse loop over time only.
    """
    _check_slope_inputs(gamma, lmbda, next_state_value_grad, reward_grad, model_jacobian, done, terminated)
    return _slope_recursion(
        gamma, lmbda, next_state_value_grad, reward_grad, model_jacobian, done, terminated, time_dim
    )


def td_lambda_action_slope_estimate(
    gamma: float,
    lmbda: float,
    next_state_value_grad: torch.Tensor,
    reward_grad: torch.Tensor,
    reward_action_grad: torch.Tensor,
    model_jacobian: torch.Tensor,
    model_action_jacobian: torch.Tensor,
    done: torch.Tensor,
    terminated: torch.Tensor,
    *,
    time_dim: int = -2,
) -> tuple[torch.Tensor, torch.Tensor]:
    """E5 for real-valued actions: the slopes of Eq. 1's target with respect to the state *and*
    the action of each step, through one model ``M(s, a) -> (ŝ', r̂)`` (the paper's open question a):

        ``D_{t+1} = (1 − term_t) [(1 − λ) g_{t+1} + λ ∇̂ˢ_{t+1}]``
        ``∇̂ˢ_t = ρˢ_t + γ D_{t+1} Jˢ_t``,   ``∇̂ᵃ_t = ρᵃ_t + γ D_{t+1} Jᵃ_t``

    with ``Jˢ_t = ∂M/∂s``, ``Jᵃ_t = ∂M/∂a``, ``ρˢ_t = ∂r̂/∂s``, ``ρᵃ_t = ∂r̂/∂a`` at
    ``(s_t, a_t)`` and ``g_{t+1} = ∇V(s_{t+1})`` the *total* derivative of the bootstrap
    ``V(s) = Q(s, π(s))``: ``g = ∂Q/∂s + (∂Q/∂a)(∂π/∂s)``, the actor's response included
    (:func:`input_gradient` of ``s -> Q(s, π(s))`` gives it). The observed later actions are held
    fixed, as E4's ``Q̂_{t+1}`` holds them; ``∇̂ˢ_{t+1}`` is replaced by ``g_{t+1}`` where the
    episode is cut, as in :func:`td_lambda_slope_estimate`, whose state slopes these are. The
    action slope ``∇̂ᵃ_t`` is the target of ``∂Q(s_t, a_t)/∂a``, the slope a deterministic
    actor's gradient reads.

    Shapes: ``next_state_value_grad``, ``reward_grad`` ``[*B, T, d]``; ``reward_action_grad``
    ``[*B, T, m]``; ``model_jacobian`` ``[*B, T, d, d]``; ``model_action_jacobian``
    ``[*B, T, d, m]``; ``done``, ``terminated`` ``[*B, T, 1]``. Returns ``[*B, T, d]`` and
    ``[*B, T, m]``.
    """
    _check_slope_inputs(gamma, lmbda, next_state_value_grad, reward_grad, model_jacobian, done, terminated)
    d, lead = next_state_value_grad.shape[-1], tuple(next_state_value_grad.shape[:-1])
    if reward_action_grad.ndim != len(lead) + 1 or tuple(reward_action_grad.shape[:-1]) != lead:
        raise ValueError(
            f"reward_action_grad must have shape [{', '.join(map(str, lead))}, m], "
            f"got {tuple(reward_action_grad.shape)}"
        )
    m = reward_action_grad.shape[-1]
    if tuple(model_action_jacobian.shape) != (*lead, d, m):
        raise ValueError(
            f"model_action_jacobian must have shape {(*lead, d, m)}, got {tuple(model_action_jacobian.shape)}"
        )
    _check_finite(reward_action_grad=reward_action_grad, model_action_jacobian=model_action_jacobian)
    both = _slope_recursion(
        gamma, lmbda, next_state_value_grad, torch.cat([reward_grad, reward_action_grad], -1),
        torch.cat([model_jacobian, model_action_jacobian], -1), done, terminated, time_dim,
    )  # fmt: skip
    return both[..., :d], both[..., d:]


def td_lambda_curvature_estimate(
    gamma: float,
    lmbda: float,
    next_state_value_grad: torch.Tensor,
    next_state_value_hessian: torch.Tensor,
    reward_grad: torch.Tensor,
    reward_hessian: torch.Tensor,
    model_jacobian: torch.Tensor,
    model_hessian: torch.Tensor,
    done: torch.Tensor,
    terminated: torch.Tensor,
    *,
    time_dim: int = -2,
) -> tuple[torch.Tensor, torch.Tensor]:
    """E5 and its derivative: the slope ``∇̂_t`` and the curvature ``Ĥ_t`` of Eq. 1's target
    with respect to the state, through the action models (the paper's open question d):

        ``D_{t+1} = (1 − term_t) [(1 − λ) g_{t+1} + λ ∇̂_{t+1}]``
        ``H̃_{t+1} = (1 − term_t) [(1 − λ) G_{t+1} + λ Ĥ_{t+1}]``
        ``∇̂_t = ρ_t + γ D_{t+1} J_t``
        ``Ĥ_t = ∇²r̂_t + γ [J_tᵀ H̃_{t+1} J_t + Σ_k D_{t+1,k} ∇²M_{t,k}]``

    with ``J_t``, ``ρ_t`` as in :func:`td_lambda_slope_estimate`, ``∇²M_{t,k} = ∂²ŝ'_k/∂s²``
    and ``∇²r̂_t = ∂²r̂/∂s²`` at ``s_t`` (``model_hessian``, ``reward_hessian``), and
    ``g_{t+1}``, ``G_{t+1} = ∇²Q(s, a*_{t+1})`` at ``s_{t+1}`` the bootstrap's slope and
    curvature. Where the episode is cut (``done`` and not ``terminated``), ``∇̂_{t+1}`` and
    ``Ĥ_{t+1}`` are replaced by ``g_{t+1}`` and ``G_{t+1}``; at a terminal step ``Ĥ_t = ∇²r̂_t``.
    Differentiating ``∇̂_t`` once more: ``D_{t+1}`` is the slope of the bracket of E4 at
    ``s_{t+1}`` and ``H̃_{t+1}`` its Hessian, and the chain rule for ``u(M(s))`` gives
    ``∂²u/∂s_i∂s_j = Σ_{kl} H̃_{kl} J_{ki} J_{lj} + Σ_k D_k ∂²M_k/∂s_i∂s_j``
    (docs/curvature.md derives it). The slope is the one :func:`td_lambda_slope_estimate` gives.

    Shapes: ``next_state_value_grad``, ``reward_grad`` ``[*B, T, d]``; ``next_state_value_hessian``,
    ``reward_hessian``, ``model_jacobian`` ``[*B, T, d, d]``; ``model_hessian`` ``[*B, T, d, d, d]``
    (``[..., k, i, j]``); ``done``, ``terminated`` ``[*B, T, 1]``. Returns ``[*B, T, d]`` and
    ``[*B, T, d, d]``.
    """
    _check_slope_inputs(gamma, lmbda, next_state_value_grad, reward_grad, model_jacobian, done, terminated)
    d, lead = next_state_value_grad.shape[-1], tuple(next_state_value_grad.shape[:-1])
    for name, t, shape in (
        ("next_state_value_hessian", next_state_value_hessian, (*lead, d, d)),
        ("reward_hessian", reward_hessian, (*lead, d, d)),
        ("model_hessian", model_hessian, (*lead, d, d, d)),
    ):
        if tuple(t.shape) != shape:
            raise ValueError(f"{name} must have shape {shape}, got {tuple(t.shape)}")
    _check_finite(next_state_value_hessian=next_state_value_hessian, reward_hessian=reward_hessian,
                  model_hessian=model_hessian)  # fmt: skip
    if isinstance(lmbda, int | float) and lmbda == 0:  # one step: D = (1 − term) g, H̃ = (1 − term) G
        live = (~terminated.bool()).to(reward_grad.dtype)
        return _curvature_step(gamma, live * next_state_value_grad, live.unsqueeze(-1) * next_state_value_hessian,
                               reward_grad, reward_hessian, model_jacobian, model_hessian)  # fmt: skip
    if reward_grad.shape[time_dim] == 0:  # no steps: no targets
        return torch.empty_like(reward_grad), torch.empty_like(reward_hessian)
    # time to the front, then episode by episode, as _slope_recursion
    t_dim = time_dim % (len(lead) + 1)
    layout = _layout(done.movedim(t_dim, 0)[..., 0])
    g, rho = (layout.pad(x.movedim(t_dim, 0)) for x in (next_state_value_grad, reward_grad))
    second = (next_state_value_hessian, reward_hessian, model_jacobian, model_hessian)
    G, rho2, jac, hess = (layout.pad(x.movedim(t_dim, 0)) for x in second)
    cut = layout.pad(done.movedim(t_dim, 0)).bool() | layout.last_step
    live = (~layout.pad(terminated.movedim(t_dim, 0)).bool()).to(g.dtype)
    g, G = g * live, G * live.unsqueeze(-1)  # g_{t+1}, G_{t+1}; 0 after an ending
    slopes, curvatures = [], []
    carry_s, carry_h = torch.zeros_like(g[0]), torch.zeros_like(G[0])
    for t in reversed(range(rho.shape[0])):
        carry_s = torch.where(cut[t], g[t], carry_s)  # ∇̂_{t+1}, or g_{t+1} at a cut
        carry_h = torch.where(cut[t].unsqueeze(-1), G[t], carry_h)
        slope, curvature = _curvature_step(
            gamma, (1 - lmbda) * g[t] + lmbda * carry_s, (1 - lmbda) * G[t] + lmbda * carry_h,
            rho[t], rho2[t], jac[t], hess[t],
        )  # fmt: skip
        slopes.append(slope)
        curvatures.append(curvature)
        carry_s, carry_h = slope, curvature
    back = (layout.unpad(torch.stack(x[::-1])).movedim(0, t_dim) for x in (slopes, curvatures))
    return tuple(back)


def _curvature_step(gamma, mixed_slope, mixed_hessian, rho, rho2, jac, hess):
    """One step of :func:`td_lambda_curvature_estimate` from ``D_{t+1}`` ``[*, d]`` and
    ``H̃_{t+1}`` ``[*, d, d]``: ``(ρ + γ D J, ∇²r̂ + γ [Jᵀ H̃ J + Σ_k D_k ∇²M_k])``."""
    slope = rho + gamma * (mixed_slope.unsqueeze(-2) @ jac).squeeze(-2)
    through = jac.mT @ mixed_hessian @ jac + torch.einsum("...k,...kij->...ij", mixed_slope, hess)
    return slope, rho2 + gamma * through


def _check_slope_inputs(gamma, lmbda, next_state_value_grad, reward_grad, model_jacobian, done, terminated) -> None:
    _check_unit_interval(gamma=gamma, lmbda=lmbda)
    _check_trailing("next_state_value_grad", next_state_value_grad, 2, tuple(next_state_value_grad.shape[-1:]))
    d = next_state_value_grad.shape[-1]
    lead = tuple(next_state_value_grad.shape[:-1])
    if tuple(reward_grad.shape) != (*lead, d):
        raise ValueError(f"reward_grad must have shape {(*lead, d)}, got {tuple(reward_grad.shape)}")
    if tuple(model_jacobian.shape) != (*lead, d, d):
        raise ValueError(f"model_jacobian must have shape {(*lead, d, d)}, got {tuple(model_jacobian.shape)}")
    for name, t in (("done", done), ("terminated", terminated)):
        if tuple(t.shape) != (*lead, 1):
            raise ValueError(f"{name} must have shape {(*lead, 1)}, got {tuple(t.shape)}")
    _check_finite(next_state_value_grad=next_state_value_grad, reward_grad=reward_grad, model_jacobian=model_jacobian)


def _slope_recursion(gamma, lmbda, g, rho, jac, done, terminated, time_dim):
    """E5's recursion over inputs of which the state is the first ``d`` of ``n``: ``g [*B, T, d]``,
    ``rho [*B, T, n]``, ``jac [*B, T, d, n]``; the carry is the state part of each step's slope."""
    d = g.shape[-1]
    if isinstance(lmbda, int | float) and lmbda == 0:  # one step: ∇̂_t = ρ_t + γ (1 − term_t) g_{t+1} J_t
        live = (~terminated.bool()).to(rho.dtype)
        return rho + gamma * live * (g.unsqueeze(-2) @ jac).squeeze(-2)
    # time to the front, then episode by episode: [L, E, n] and [L, E, d, n], L the longest episode
    jac_time_dim = time_dim - 1 if time_dim < 0 else time_dim
    if rho.shape[time_dim] == 0:  # no steps: no targets
        return torch.empty_like(rho)
    layout = _layout(done.movedim(time_dim, 0)[..., 0])
    g = layout.pad(g.movedim(time_dim, 0))
    rho = layout.pad(rho.movedim(time_dim, 0))
    jac = layout.pad(jac.movedim(jac_time_dim, 0))
    cut = layout.pad(done.movedim(time_dim, 0)).bool() | layout.last_step  # each episode's last step is a cut
    bootstrap = g * (~layout.pad(terminated.movedim(time_dim, 0)).bool()).to(g.dtype)  # g_{t+1}; 0 after an ending
    fresh = (1 - lmbda) * bootstrap  # what needs no recursion, for every step at once
    out = []
    carry = torch.zeros_like(g[0])
    for t in reversed(range(rho.shape[0])):
        carry = torch.where(cut[t], bootstrap[t], carry)  # ∇̂ˢ_{t+1}, or g_{t+1} at a cut
        row = gamma * (fresh[t] + lmbda * carry)
        slope = rho[t] + (row.unsqueeze(-2) @ jac[t]).squeeze(-2)  # row vector times J_t
        out.append(slope)
        carry = slope[..., :d]
    return layout.unpad(torch.stack(out[::-1])).movedim(0, time_dim)


_SHORT_DATA = 16  # steps up to which a loop over every step costs less than laying the episodes out


def _layout(cut: torch.Tensor) -> _EpisodeLayout | _Rows:
    """The time-first layout a reverse recursion loops over, for ``cut [T, *B]``: episode by
    episode for long data (replay's stored episodes), the data's own rows for short data
    (``[slices, T]`` batches). Either gives exactly the step-by-step recursion."""
    return _Rows(cut) if cut.shape[0] <= _SHORT_DATA else _EpisodeLayout(cut)


class _Rows:
    """Time-first data ``[T, *B, *F]`` as ``[T, E, *F]``, ``E = prod(B)`` rows looped over every
    step; each row's last step ends it (the same interface as :class:`_EpisodeLayout`)."""

    def __init__(self, cut: torch.Tensor):
        self.shape = cut.shape  # [T, *B]
        steps = torch.arange(cut.shape[0], device=cut.device)
        self.last_step = (steps == cut.shape[0] - 1)[:, None, None]  # [T, 1, 1]

    def pad(self, x: torch.Tensor) -> torch.Tensor:
        """``[T, *B, *F]`` -> ``[T, E, *F]``."""
        return x.reshape(self.shape[0], math.prod(self.shape[1:]), *x.shape[len(self.shape) :])

    def unpad(self, x: torch.Tensor) -> torch.Tensor:
        """``[T, E, *F]`` -> ``[T, *B, *F]``."""
        return x.reshape(*self.shape, *x.shape[2:])


class _EpisodeLayout:
    """Lays time-first data ``[T, *B, *F]`` out episode by episode, ``[L, E, *F]`` (``L`` the
    longest episode, shorter ones padded at the end), so that a reverse recursion over time
    loops ``L`` times instead of ``T``: replay's stored episodes are one long ``[T]`` sequence.
    An episode ends after every ``cut [T, *B]`` and at the end of each batch row. The padding
    repeats an episode's last step, so it stays finite, and is dropped by :meth:`unpad`."""

    def __init__(self, cut: torch.Tensor):
        self.shape = cut.shape  # [T, *B]
        flat = cut.movedim(0, -1).reshape(-1, cut.shape[0]).clone()  # [rows, T], rows = prod(B)
        flat[:, -1] = True
        ends = torch.nonzero(flat.reshape(-1)).squeeze(-1)
        starts = torch.cat([ends.new_zeros(1), ends[:-1] + 1])
        self.lengths = ends - starts + 1
        steps = torch.arange(int(self.lengths.max()), device=cut.device)[:, None]  # [L, 1]
        self.mask = steps < self.lengths  # [L, E]
        self.index = torch.minimum(starts + steps, ends)  # [L, E] into the row-major [rows * T]
        self.last_step = (steps == self.lengths - 1)[..., None]  # [L, E, 1]

    def pad(self, x: torch.Tensor) -> torch.Tensor:
        """``[T, *B, *F]`` -> ``[L, E, *F]``."""
        lead = len(self.shape)
        rows = x.movedim(0, lead - 1).reshape(-1, *x.shape[lead:])  # [*B, T, *F] flattened: row-major
        return rows[self.index]

    def unpad(self, x: torch.Tensor) -> torch.Tensor:
        """``[L, E, *F]`` -> ``[T, *B, *F]``."""
        feat = x.shape[2:]
        rows = x.new_empty(math.prod(self.shape), *feat)
        rows[self.index[self.mask]] = x[self.mask]
        B = self.shape[1:]
        return rows.reshape(*B, self.shape[0], *feat).movedim(len(B), 0)
