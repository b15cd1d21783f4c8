"""The domain theory: one small network per discrete action, ``M_a: s -> (s', r)``.

Mitchell & Thrun (1993), section 3: "Each of the five actions was modeled by a separate neural
network (12 hidden units)". The networks are trained beforehand on transitions of the world and
are independent of the reward the controller later learns for; the explainer differentiates them.
"""

from __future__ import annotations

import itertools
import math
import os
from collections.abc import Sequence

import torch
from tensordict import TensorDictBase
from torch import nn

from ebnn_rl.functional import check_angle_dims, checks_value, model_curvature_explanation, wrap_angle
from ebnn_rl.io import atomic_write

_FORMAT = "ebnn_rl.ActionModels"
_FORMAT_VERSION = 1
_STD_FLOOR = 1e-2  # a normaliser never divides by less (constant targets, tiny training sets)


def action_index(action: torch.Tensor, num_actions: int, batch_shape: torch.Size) -> torch.Tensor:
    """One-hot ``[*B, A]`` (TorchRL's convention) or index ``[*B]`` -> index ``[*B]``."""
    batch_shape = torch.Size(batch_shape)
    if action.shape == (*batch_shape, num_actions):
        if checks_value(action) and not (action.sum(-1) == 1).all():
            raise ValueError(f"action of shape {tuple(action.shape)} is not one-hot over {num_actions} actions")
        return action.argmax(-1)
    if action.shape != batch_shape:
        raise ValueError(
            f"action must be one-hot {(*batch_shape, num_actions)} or an index {tuple(batch_shape)}, "
            f"got shape {tuple(action.shape)}"
        )
    if action.dtype.is_floating_point or (checks_value(action) and ((action < 0) | (action >= num_actions)).any()):
        raise ValueError(f"action indices must be integers in [0, {num_actions}), got {action.unique().tolist()}")
    return action.long()


def _encode_angles(observation: torch.Tensor, angle_mask: torch.Tensor, angle_dims: tuple) -> torch.Tensor:
    if not angle_dims:
        return observation
    cos = torch.where(angle_mask, observation.cos(), observation)
    # the sines by slices, not a list index: the same numbers, and inductor's backward through
    # forward-mode tangents of an index_select crashed on the zero tangents it gets (torch 2.13, CPU)
    return torch.cat([cos, *(observation[..., i : i + 1].sin() for i in angle_dims)], dim=-1)


def _wrap_entries(x: torch.Tensor, angle_mask: torch.Tensor, angle_dims: tuple) -> torch.Tensor:
    """``x`` with its angle entries wrapped to (−π, π] (a next state, an increment)."""
    return torch.where(angle_mask, wrap_angle(x), x) if angle_dims else x


class AngleEncoding(nn.Module):
    """``[*B, d] -> [*B, d + n_angles]``: each angle ``θ`` (an entry of ``angle_dims``) replaced by
    ``cos θ``, and ``sin θ`` appended, the other entries unchanged. Put it first in a Q network
    over bearings so the network is continuous across the ±π cut; autograd then gives
    ``∂Q/∂θ = −sin θ ∂Q/∂cos + cos θ ∂Q/∂sin`` through it, which Tangent Prop needs."""

    def __init__(self, obs_dim: int, angle_dims=()):
        super().__init__()
        self.angle_dims = check_angle_dims(angle_dims, obs_dim)
        self.obs_dim, self.out_features = obs_dim, obs_dim + len(self.angle_dims)
        mask = torch.zeros(obs_dim, dtype=torch.bool)
        mask[list(self.angle_dims)] = True
        self.register_buffer("angle_mask", mask, persistent=False)

    def forward(self, observation: torch.Tensor) -> torch.Tensor:
        if observation.shape[-1:] != (self.obs_dim,):
            raise ValueError(f"observation must have last dim {self.obs_dim}, got shape {tuple(observation.shape)}")
        return _encode_angles(observation, self.angle_mask, self.angle_dims)


class ActionModels(nn.Module):
    """``num_actions`` MLPs ``s -> (s', r)``, their weights stacked along a leading action dim.

    Each network is ``tanh`` with one hidden layer (or several, ``hidden=(h1, h2, ...)``), smooth
    in the state. Callers pass raw observations; normalisation lives in buffers set by
    :meth:`fit`.

    Bearings. Entries listed in ``angle_dims`` are angles in (−π, π]. They enter the network as
    ``(cos θ, sin θ)``, so the input is continuous across the ±π cut, and the network predicts
    the *increment* of every state entry; the predicted next angle is ``wrap(θ + Δθ)``. Both
    steps are differentiable (``wrap`` has derivative 1 away from the cut, a null set), and the
    regression targets ``wrap(θ' − θ)`` stay small and continuous where ``θ'`` itself jumps
    from π to −π. Predicting increments (``s' = s + Δ(s)``) is also the usual parametrisation of
    learned dynamics: the Jacobian is ``I + ∂Δ/∂s``.

    Args:
        obs_dim: state dimension ``d``.
        num_actions: number of discrete actions ``A``.
        hidden: hidden units per layer (int for one layer, as in the paper, or a sequence).
        angle_dims: state entries that are angles.
    """

    def __init__(self, obs_dim: int, num_actions: int, hidden: int | Sequence[int] = 12, angle_dims=()):
        super().__init__()
        hidden = tuple(hidden) if isinstance(hidden, Sequence) else (hidden,)
        _check_sizes(obs_dim=obs_dim, num_actions=num_actions, hidden=hidden)
        angle_dims = check_angle_dims(angle_dims, obs_dim)
        self.obs_dim, self.num_actions, self.hidden, self.angle_dims = obs_dim, num_actions, hidden, angle_dims
        in_dim = obs_dim + len(angle_dims)
        sizes = (in_dim, *hidden, obs_dim + 1)
        self.weights = nn.ParameterList(
            nn.Parameter(torch.empty(num_actions, i, o)) for i, o in itertools.pairwise(sizes)
        )
        self.biases = nn.ParameterList(nn.Parameter(torch.zeros(num_actions, o)) for o in sizes[1:])
        self.register_buffer("in_mean", torch.zeros(num_actions, in_dim))
        self.register_buffer("in_std", torch.ones(num_actions, in_dim))
        self.register_buffer("out_mean", torch.zeros(num_actions, obs_dim + 1))
        self.register_buffer("out_std", torch.ones(num_actions, obs_dim + 1))
        angle_mask = torch.zeros(obs_dim, dtype=torch.bool)
        angle_mask[list(angle_dims)] = True
        self.register_buffer("angle_mask", angle_mask, persistent=False)
        self.metadata: dict = {}
        self.reset_parameters()

    def reset_parameters(self, generator: torch.Generator | None = None) -> None:
        for w in self.weights:  # Glorot-uniform per action
            bound = math.sqrt(6.0 / (w.shape[1] + w.shape[2]))
            with torch.no_grad():
                w.uniform_(-bound, bound, generator=generator)
        for b in self.biases:
            nn.init.zeros_(b)

    def encode(self, observation: torch.Tensor) -> torch.Tensor:
        """``[*B, d]`` -> ``[*B, d + n_angles]``: angles replaced by their cosine, sines appended."""
        return _encode_angles(observation, self.angle_mask, self.angle_dims)

    def _layers(self, denormalise: bool = False):
        """Every layer's per-action weights ``[A, in, out]`` and biases ``[A, out]``; the input
        normaliser is folded into layer 1 and, with ``denormalise``, the output normaliser into
        the last."""
        w0 = self.weights[0] / self.in_std.unsqueeze(-1)
        b0 = self.biases[0] - torch.einsum("ai,aio->ao", self.in_mean, w0)
        weights, biases = [w0, *self.weights[1:]], [b0, *self.biases[1:]]
        if denormalise:
            weights[-1] = weights[-1] * self.out_std.unsqueeze(1)
            biases[-1] = biases[-1] * self.out_std + self.out_mean
        return list(zip(weights, biases))

    def _propagate(self, observation: torch.Tensor, index: torch.Tensor, tangents: bool = False, denormalise=False):
        """Forward pass of ``observation [N, d]`` through action ``index [N]``'s network, in
        forward mode when ``tangents``: the ``d`` directional derivatives ``∂/∂s_j`` are carried
        beside the values. A linear layer maps them without its bias; ``tanh`` multiplies them
        by ``1 − h²``. The samples are grouped by action (one stable sort), so each action's
        network is a few dense matrix products over its own samples: a loop over the ``A``
        actions, none over samples, and no work spent on the other actions' weights. With one
        hidden layer (the paper's networks) the tangents are in closed form
        (:meth:`_one_hidden_layer`); deeper networks carry them layer by layer. The first
        layer's tangents come from the encoding's sparse derivative (``∂x_j/∂s_j = 1`` for a
        distance, ``∂cos θ/∂θ = −sin θ`` and ``∂sin θ/∂θ = cos θ`` for an angle). Returns
        outputs ``[N, d + 1]`` (normalised, or in raw units with ``denormalise``) and, with
        ``tangents``, their derivatives ``[N, d, d + 1]`` (row ``j``: ``∂/∂s_j``), else ``None``.
        """
        n, d = observation.shape
        order = torch.argsort(index, stable=True)
        counts = torch.bincount(index, minlength=self.num_actions).tolist()
        layers = self._layers(denormalise)
        sine_rows = None
        if tangents:  # ∂(encoding)/∂s_j: the cosine's row (or the distance's) and the sine's row
            w0 = layers[0][0]
            sine_rows = torch.zeros_like(w0[:, :d])
            sine_rows[:, list(self.angle_dims)] = w0[:, d:]
        blocks = observation[order].split(counts)
        if tangents and len(layers) == 2:
            values, slopes = self._one_hidden_layer(blocks, layers, sine_rows)
        else:
            values, slopes = self._through_layers(blocks, layers, sine_rows)
        inverse = torch.empty_like(order)
        inverse[order] = torch.arange(n, device=order.device)
        value = torch.cat(values)[inverse]
        return value, (torch.cat(slopes)[inverse] if tangents else None)

    def _encoding_slopes(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``∂x_j/∂s_j`` of the encoding, ``[n, d, 1]`` each: 1 for a distance and ``−sin θ`` for an
        angle (its cosine input), and ``cos θ`` for an angle's sine input (0 for a distance)."""
        slope = torch.where(self.angle_mask, -obs.sin(), torch.ones_like(obs))
        cos = torch.where(self.angle_mask, obs.cos(), torch.zeros_like(obs))
        return slope.unsqueeze(-1), cos.unsqueeze(-1)

    def _through_layers(self, blocks, layers, sine_rows):
        """Values (and, given ``sine_rows``, tangents) of each action's block, layer by layer."""
        d = self.obs_dim
        values, slopes = [], []
        for a, obs in enumerate(blocks):
            value, tangent = self.encode(obs), None
            for i, (w, b) in enumerate(layers):
                if tangent is not None:
                    tangent = tangent @ w[a]
                elif sine_rows is not None:  # first layer: ∂x/∂s_j = 1 (distance), −sin θ and cos θ (angle)
                    slope, cos = self._encoding_slopes(obs)
                    tangent = torch.addcmul(slope * w[a, :d], cos, sine_rows[a])
                value = torch.addmm(b[a], value, w[a])
                if i < len(layers) - 1:
                    value = torch.tanh(value)
                    if tangent is not None:
                        tangent.mul_(1 - value.square().unsqueeze(1))
            values.append(value)
            slopes.append(tangent)
        return values, slopes

    def _one_hidden_layer(self, blocks, layers, sine_rows):
        """Values and tangents through one hidden layer (the paper's networks) in closed form:
        ``∂out_o/∂s_j = slope_j Σ_h g_h W0[j, h] W1[h, o] + cos_j Σ_h g_h S[j, h] W1[h, o]`` with
        ``g = 1 − h²``, so each action's tangents are one product of ``g [n, H]`` with the
        precomputed ``[H, 2 d (d + 1)]`` weight products, not ``d`` tangent rows through the layer."""
        (w0, b0), (w1, b1) = layers
        d, out = self.obs_dim, w1.shape[-1]
        pairs = torch.cat([w0[:, :d, :, None] * w1[:, None], sine_rows[..., None] * w1[:, None]], dim=1)
        pairs = pairs.permute(0, 2, 1, 3).reshape(self.num_actions, w1.shape[1], 2 * d * out)  # [A, H, 2 d o]
        values, slopes = [], []
        for a, obs in enumerate(blocks):
            hidden = torch.tanh(torch.addmm(b0[a], self.encode(obs), w0[a]))
            values.append(torch.addmm(b1[a], hidden, w1[a]))
            through = ((1 - hidden.square()) @ pairs[a]).view(len(obs), 2, d, out)
            slope, cos = self._encoding_slopes(obs)
            slopes.append(torch.addcmul(slope * through[:, 0], cos, through[:, 1]))
        return values, slopes

    def _check(self, observation: torch.Tensor) -> None:
        if observation.shape[-1:] != (self.obs_dim,):
            raise ValueError(f"observation must have last dim {self.obs_dim}, got shape {tuple(observation.shape)}")

    def _flat(self, observation, action):
        self._check(observation)
        lead = observation.shape[:-1]
        index = action_index(action, self.num_actions, lead).reshape(-1)
        return observation.reshape(-1, self.obs_dim), index, lead

    def forward(self, observation: torch.Tensor, action: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(predicted_observation [*B, d], predicted_reward [*B, 1])`` for ``M_{action}(observation)``.

        ``action`` is one-hot ``[*B, A]`` or an index ``[*B]``.
        """
        obs, index, lead = self._flat(observation, action)
        out = self._propagate(obs, index, denormalise=True)[0]
        nxt = self._next_state(obs, out[:, :-1])
        return nxt.reshape(*lead, self.obs_dim), out[:, -1:].reshape(*lead, 1)

    def _next_state(self, observation: torch.Tensor, increment: torch.Tensor) -> torch.Tensor:
        return _wrap_entries(observation + increment, self.angle_mask, self.angle_dims)

    def increments(self, observation: torch.Tensor, next_observation: torch.Tensor) -> torch.Tensor:
        """Regression targets ``s' − s``, angle entries wrapped to (−π, π]."""
        return _wrap_entries(next_observation - observation, self.angle_mask, self.angle_dims)

    @torch.no_grad()
    def explain(self, observation: torch.Tensor, action: torch.Tensor):
        """E1 for a batch: ``(ŝ', r̂, J, ρ)`` with ``J [*B, d, d] = ∂ŝ'/∂s``, ``ρ [*B, d] = ∂r̂/∂s``.

        ``J[..., i, j] = ∂ŝ'_i/∂s_j``, in closed form: one forward-mode pass carrying the ``d``
        input tangents beside the input (:meth:`_propagate`), so ``ŝ' = s + Δ(s)`` gives
        ``J = I + ∂Δ/∂s`` (the wrap of angles has derivative 1). Tested against ``torch.func``.
        No gradient flows into the models (explanations are constants for learning).
        """
        obs, index, lead = self._flat(observation.detach(), action)
        value, tangent = self._propagate(obs, index, tangents=True, denormalise=True)  # tangent row j: ∂(Δs, r̂)/∂s_j
        d = self.obs_dim
        jac = tangent[:, :, :d].transpose(1, 2) + torch.eye(d, dtype=obs.dtype, device=obs.device)
        return (
            self._next_state(obs, value[:, :d]).reshape(*lead, d),
            value[:, d:].reshape(*lead, 1),
            jac.reshape(*lead, d, d),
            tangent[:, :, d].reshape(*lead, d),
        )

    @torch.no_grad()
    def explain_curvature(self, observation: torch.Tensor, action: torch.Tensor):
        """E1 with second derivatives: :meth:`explain`'s ``(ŝ', r̂, J, ρ)`` and
        ``∇²M [*B, d, d, d]`` (``[..., k, i, j] = ∂²ŝ'_k/∂s_i∂s_j``) and ``∇²r̂ [*B, d, d]``.

        One hidden layer (the paper's networks) in closed form: with ``z = W₀ᵀ x(s) + b₀``,
        ``h = tanh z``, ``g = 1 − h²`` and outputs ``W₁ᵀ h + b₁``,

            ``∂²out_o/∂s_i∂s_j = Σ_h W₁[h, o] (−2 h_h g_h ∂_i z_h ∂_j z_h + g_h ∂²_{ij} z_h)``,

        where ``∂_j z = slope_j W₀[j] + cos_j S[j]`` (:meth:`_one_hidden_layer`) and the encoding's
        second derivative is diagonal and lives on the angles only (``∂²cos θ/∂θ² = −cos θ``,
        ``∂² sin θ/∂θ² = −sin θ``). ``ŝ' = s + Δ(s)`` and the wrap are linear, so ``∇²ŝ' = ∇²Δ``.
        Deeper networks by ``torch.func`` (:func:`~ebnn_rl.functional.model_curvature_explanation`).
        Tested against both. No gradient flows into the models.
        """
        if len(self.hidden) != 1:
            return model_curvature_explanation(self, observation, action)
        next_obs, reward, jac, rho = self.explain(observation, action)
        obs, index, lead = self._flat(observation.detach(), action)
        d = self.obs_dim
        (w0, b0), (w1, _) = self._layers(denormalise=True)
        sine_rows = torch.zeros_like(w0[:, :d])
        sine_rows[:, list(self.angle_dims)] = w0[:, d:]
        second = obs.new_empty(len(obs), d + 1, d, d)
        for a in range(self.num_actions):
            rows = torch.nonzero(index == a).squeeze(-1)
            if not len(rows):
                continue
            x = obs[rows]
            hidden = torch.tanh(torch.addmm(b0[a], self.encode(x), w0[a]))
            g = 1 - hidden.square()
            slope, cos = self._encoding_slopes(x)  # [n, d, 1] each
            dz = slope * w0[a, :d] + cos * sine_rows[a]  # [n, d, H]: ∂z/∂s_j
            # ∂²z/∂s_j²: the cosine input's −cos θ and the sine input's −sin θ (0 for a distance)
            d2z = torch.where(self.angle_mask, -x.cos(), 0.0).unsqueeze(-1) * w0[a, :d]
            d2z = d2z + torch.where(self.angle_mask, -x.sin(), 0.0).unsqueeze(-1) * sine_rows[a]
            cross = torch.einsum("nh,nih,njh,ho->noij", -2 * hidden * g, dz, dz, w1[a])
            second[rows] = cross + torch.diag_embed(torch.einsum("nh,njh,ho->noj", g, d2z, w1[a]))
        return (next_obs, reward, jac, rho, second[:, :d].reshape(*lead, d, d, d), second[:, d].reshape(*lead, d, d))

    # ----------------------------------------------------------------------------------- fitting

    def set_normalisation(self, observation, action, next_observation, reward) -> None:
        """Per-action mean and std of encoded inputs and of targets ``(Δs, r)``."""
        for buffer, value in zip(
            (self.in_mean, self.in_std, self.out_mean, self.out_std),
            self._statistics(observation, action, next_observation, reward),
        ):
            buffer.copy_(value)

    def _statistics(self, observation, action, next_observation, reward):
        index = action_index(action, self.num_actions, observation.shape[:-1])
        x = self.encode(observation)
        y = torch.cat([self.increments(observation, next_observation), reward], dim=-1)
        stats = [b.clone() for b in (self.in_mean, self.in_std, self.out_mean, self.out_std)]
        for a in range(self.num_actions):
            sel = index == a
            if sel.sum() == 0:
                raise ValueError(f"no transitions for action {a}: every action needs training data")
            for data, mean, std in ((x[sel], stats[0], stats[1]), (y[sel], stats[2], stats[3])):
                mean[a] = data.mean(0)
                std[a] = data.std(0, correction=0).clamp_min(_STD_FLOOR) if len(data) > 1 else 1.0
        return stats

    @torch.no_grad()
    def renormalise(self, observation, action, next_observation, reward) -> None:
        """Sets the normalisation from new data *without changing the function*: the first and
        last layers absorb the change (``W₀' = W₀ σ'_in / σ_in``, ``b₀' = b₀ + (μ'_in − μ_in) W₀ / σ_in``;
        ``W' = W σ_out / σ'_out``, ``b' = (b σ_out + μ_out − μ'_out) / σ'_out``), so predictions
        and Jacobians stay as they were while the scales fit the data a refit trains on (a
        theory whose few training rewards were all 0 would otherwise see a reward of 1 as a
        hundred standard deviations)."""
        in_mean, in_std, out_mean, out_std = self._statistics(observation, action, next_observation, reward)
        w0 = self.weights[0] / self.in_std.unsqueeze(-1)  # the effective first layer, on raw encodings
        self.biases[0].add_(torch.einsum("ai,aio->ao", in_mean - self.in_mean, w0))
        self.weights[0].copy_(w0 * in_std.unsqueeze(-1))
        self.biases[-1].copy_((self.biases[-1] * self.out_std + self.out_mean - out_mean) / out_std)
        self.weights[-1].mul_((self.out_std / out_std).unsqueeze(1))
        for buffer, value in zip(
            (self.in_mean, self.in_std, self.out_mean, self.out_std), (in_mean, in_std, out_mean, out_std)
        ):
            buffer.copy_(value)

    def loss(self, observation, action, next_observation, reward) -> torch.Tensor:
        """Mean squared error of the normalised outputs (state increments and reward)."""
        obs, index, _ = self._flat(observation, action)
        target = torch.cat([self.increments(observation, next_observation), reward], dim=-1).reshape(len(obs), -1)
        target = (target - self.out_mean[index]) / self.out_std[index]
        out = self._propagate(obs, index)[0]
        return (out - target).pow(2).mean()

    def fit(
        self,
        transitions: TensorDictBase,
        *,
        steps: int = 3000,
        batch_size: int = 256,
        lr: float = 1e-2,
        prior: float | Sequence[float] = 3.0,
        seed: int = 0,
        progress: bool = False,
        warm_start: bool = False,
        desc: str = "fit",
    ) -> ActionModels:
        """Supervised regression on ``transitions`` (keys ``observation``, ``action``,
        ``("next", "observation")``, ``("next", "reward")``), Adam with a cosine schedule for a
        fixed budget of ``steps``; each step draws ``batch_size`` transitions per action
        (all of them when an action has fewer). The loss is the normalised squared error plus
        ``prior_a / n_a · ‖W_a‖²`` (a Gaussian prior on action ``a``'s weights, ``n_a`` its
        examples); ``prior`` is one value for every action or one per action. Seeded: same data
        and seed, same weights. ``warm_start`` continues from the current function (a refit on
        more data, :class:`~ebnn_rl.refinement.TheoryRefinement`): the normalisation is reset from
        ``transitions`` by :meth:`renormalise`, which keeps every prediction; otherwise the
        weights are drawn afresh and the normalisation set from ``transitions``. ``progress``
        shows a bar over the steps, labelled ``desc``.
        """
        _check_budget(steps=steps, batch_size=batch_size, lr=lr)
        prior = torch.as_tensor(prior, dtype=torch.float32)
        if prior.shape not in ((), (self.num_actions,)) or not ((prior >= 0) & torch.isfinite(prior)).all():
            raise ValueError(f"prior must be non-negative (one value, or one per action), got {prior.tolist()}")
        obs, act, nxt, rew = _unpack(transitions, self.obs_dim, self.in_mean)
        generator = torch.Generator().manual_seed(seed)
        if warm_start:
            self.renormalise(obs, act, nxt, rew)
        else:
            self.set_normalisation(obs, act, nxt, rew)
            self.reset_parameters(generator)
        index = action_index(act, self.num_actions, obs.shape[:-1])
        groups = [torch.nonzero(index == a).squeeze(-1) for a in range(self.num_actions)]
        # A Gaussian prior on the weights (MAP): the penalty per example shrinks as 1/n, so a
        # theory trained on few examples stays near the mean prediction instead of overfitting.
        penalty = prior.to(obs.device) / torch.tensor(
            [max(len(g), 1) for g in groups], dtype=obs.dtype, device=obs.device
        )

        def step_loss():
            batch = torch.cat(
                [
                    g if len(g) <= batch_size else g[torch.randint(len(g), (batch_size,), generator=generator)]
                    for g in groups
                ]
            )
            return self.loss(obs[batch], index[batch], nxt[batch], rew[batch]) + self._penalty(penalty)

        adam_cosine(self.parameters(), step_loss, steps=steps, lr=lr, progress=progress, desc=desc)
        self.metadata["examples_per_action"] = min(len(g) for g in groups)
        return self

    def _penalty(self, per_action: torch.Tensor) -> torch.Tensor:
        squares = sum(w.pow(2).sum((1, 2)) for w in self.weights)  # [A]
        return (per_action * squares).sum() / self.num_actions

    @torch.no_grad()
    def evaluate(self, transitions: TensorDictBase) -> dict[str, float]:
        """Held-out squared error: ``state`` (mean over entries of ``(ŝ' − s')²``, angle
        differences wrapped) and ``reward`` (mean ``(r̂ − r)²``)."""
        obs, act, nxt, rew = _unpack(transitions, self.obs_dim, self.in_mean)
        pred_obs, pred_rew = self(obs, act)
        return {
            "state": self.increments(nxt, pred_obs).pow(2).mean().item(),
            "reward": (pred_rew - rew).pow(2).mean().item(),
        }

    # ------------------------------------------------------------------------------ save / load

    def save(self, path: str | os.PathLike) -> None:
        """Weights and metadata to ``path``, atomically (a temporary file, then a rename)."""
        payload = {
            "format": _FORMAT,
            "version": _FORMAT_VERSION,
            "config": {
                "obs_dim": self.obs_dim,
                "num_actions": self.num_actions,
                "hidden": list(self.hidden),
                "angle_dims": list(self.angle_dims),
            },
            "metadata": self.metadata,
            "state_dict": self.state_dict(),
        }
        with atomic_write(path, "wb") as f:
            torch.save(payload, f)

    @classmethod
    def load(
        cls,
        path: str | os.PathLike,
        *,
        obs_dim: int | None = None,
        num_actions: int | None = None,
        task: dict | None = None,
    ) -> ActionModels:
        """Loads a file written by :meth:`save`.

        ``obs_dim``, ``num_actions`` and ``task`` (the task arguments of the env it will be used
        with) are checked against the file when given. Raises ``FileNotFoundError`` for a missing
        file and ``ValueError`` for a corrupt, truncated, foreign or mismatching one.
        """
        path = os.fspath(path)
        if not os.path.exists(path):
            raise FileNotFoundError(f"no domain theory file at {path}")
        try:
            payload = torch.load(path, map_location="cpu", weights_only=True)
        except Exception as err:  # pickle, zip and EOF errors alike: the file is unreadable
            raise ValueError(f"{path} is not a readable ActionModels file (corrupt or truncated?): {err}") from None
        if not isinstance(payload, dict) or payload.get("format") != _FORMAT:
            raise ValueError(f"{path} is not an ActionModels file (no {_FORMAT!r} header)")
        if payload.get("version") != _FORMAT_VERSION:
            raise ValueError(f"{path} has format version {payload.get('version')}, this code reads {_FORMAT_VERSION}")
        config = payload["config"]
        expected = {"obs_dim": obs_dim, "num_actions": num_actions}
        for key, want in expected.items():
            if want is not None and config[key] != want:
                raise ValueError(f"{path} was trained for {key}={config[key]}, but the env has {key}={want}")
        metadata = payload.get("metadata", {})
        if task is not None and metadata.get("task") is not None and dict(metadata["task"]) != dict(task):
            raise ValueError(f"{path} was trained on task {metadata['task']}, but the env's task is {dict(task)}")
        models = cls(config["obs_dim"], config["num_actions"], config["hidden"], config["angle_dims"])
        try:
            models.load_state_dict(payload["state_dict"])
        except (RuntimeError, KeyError) as err:
            raise ValueError(f"{path} has weights that do not fit its own config: {err}") from None
        _check_finite_weights(path, models)
        models.metadata = dict(metadata)
        return models


def _check_sizes(**sizes) -> None:
    """A theory's sizes: positive integers (``hidden`` a non-empty sequence of them)."""
    flat = [v for value in sizes.values() for v in (value if isinstance(value, tuple) else (value,))]
    whole = all(isinstance(v, int) and not isinstance(v, bool) for v in flat)
    if not whole or min(flat, default=0) <= 0 or not sizes.get("hidden", (1,)):
        raise ValueError(f"{', '.join(sizes)} must be positive integers, got {sizes}")


def _check_budget(*, steps, batch_size, lr) -> None:
    """A fit's budget: whole positive ``steps`` and ``batch_size``, a finite positive ``lr``; one
    ``ValueError`` naming each one at fault."""
    bad = []
    for name, value in (("steps", steps), ("batch_size", batch_size)):
        if not (isinstance(value, int) and not isinstance(value, bool) and value > 0):
            bad.append(f"{name} must be a positive integer, got {value!r}")
    if not (isinstance(lr, int | float) and 0 < lr < math.inf):
        bad.append(f"lr must be a finite number > 0, got {lr!r}")
    if bad:
        raise ValueError("; ".join(bad))


def _check_finite_weights(path: str, model: nn.Module) -> None:
    """A loaded theory whose weights or normalisation hold NaN or inf predicts nothing: refused."""
    if not all(torch.isfinite(t).all() for t in model.state_dict().values() if t.is_floating_point()):
        raise ValueError(f"{path} holds NaN or inf weights: a theory that predicts nothing")


def _unpack(transitions: TensorDictBase, obs_dim: int, like: torch.Tensor):
    """The transitions' tensors, flat, in the dtype and on the device of the models (``like``)."""
    keys = ("observation", "action", ("next", "observation"), ("next", "reward"))
    missing = [k for k in keys if k not in transitions.keys(True)]
    if missing:
        raise KeyError(f"transitions lack the keys {missing}")
    obs, act, nxt, rew = (transitions.get(k) for k in keys)
    for name, value, n in (("observation", obs, obs_dim), (("next", "observation"), nxt, obs_dim),
                           (("next", "reward"), rew, 1)):  # fmt: skip
        if value.numel() != transitions.batch_size.numel() * n:
            raise ValueError(f"transitions[{name!r}] must hold {n} entries per transition, got shape "
                             f"{tuple(value.shape)} for batch {tuple(transitions.batch_size)}")  # fmt: skip
    obs, nxt, rew = (x.to(like).reshape(-1, n) for x, n in ((obs, obs_dim), (nxt, obs_dim), (rew, 1)))
    act = act.to(like.device)
    act = act.reshape(len(obs), -1) if act.ndim > transitions.batch_dims else act.reshape(len(obs))
    for name, value in (("observation", obs), (("next", "observation"), nxt), (("next", "reward"), rew)):
        if not torch.isfinite(value).all():
            raise ValueError(f"transitions[{name!r}] has NaN or inf entries")
    return obs, act, nxt, rew


def adam_cosine(parameters, step_loss, *, steps: int, lr: float, progress: bool = False, desc: str = "fit") -> None:
    """The theories' fixed training budget: ``steps`` Adam steps on ``step_loss()`` (a fresh
    minibatch's loss each call) under a cosine schedule from ``lr``, with a progress bar
    labelled ``desc``."""
    opt = torch.optim.Adam(parameters, lr=lr)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, steps)
    bar = _progress(steps, progress, desc)
    for _ in range(steps):
        loss = step_loss()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        sched.step()
        bar.update()
    bar.close()


def _progress(total: int, enabled: bool, desc: str = "fit"):
    from tqdm.auto import tqdm

    return tqdm(total=total, disable=not enabled, desc=desc, leave=False)


def fit_action_models(
    transitions: TensorDictBase, num_actions: int, hidden, prior, *, steps: int, batch_size: int, lr: float,
    seed: int, angle_dims=(), progress: bool = False, desc: str = "fit",
) -> ActionModels:  # fmt: skip
    """A fresh :class:`ActionModels` of ``hidden`` units fitted on ``transitions`` (one-hot
    ``action [N, num_actions]``) under the weight ``prior`` (:meth:`ActionModels.fit`; ``progress``
    a bar labelled ``desc``)."""
    obs_dim = transitions["observation"].shape[-1]
    models = ActionModels(obs_dim, num_actions, hidden, angle_dims=angle_dims)
    return models.fit(
        transitions, steps=steps, batch_size=batch_size, lr=lr, prior=prior, seed=seed, progress=progress, desc=desc
    )


def select_prior(
    transitions: TensorDictBase, priors, *, folds: int, steps: int, batch_size: int, hidden, lr: float, seed: int,
    angle_dims=(), progress: bool = False,
) -> tuple[float, dict[str, float]]:  # fmt: skip
    """The weight prior of one theory, chosen from ``priors`` by K-fold cross-validation on its
    own training ``transitions`` [N] (one-hot ``action [N, A]``, laid out a start at a time: rows
    ``iA .. iA + A − 1`` are start ``i``'s ``A`` actions, in fold ``i mod K``): the prior with the
    least mean validation loss (squared errors of the state increments and the reward, each over
    its spread in ``transitions``) wins. A single prior skips it.

    A prior fixed for every size (``3/n`` per example) shrank the 5-example theory to constants
    (``J = I``, ``ρ = 0``): no theory at all. Chosen this way, every size gets the prior its own
    data support. All ``priors x K x A`` fits are one stacked :class:`ActionModels` (a
    "virtual action" each), trained for ``steps`` steps of ``batch_size`` each.

    ``progress`` shows a bar over the selection's steps. Returns ``(prior, {prior: validation loss})``.
    """
    priors = [float(p) for p in priors]
    if not priors:
        raise ValueError("select_prior: priors is empty")
    if len(priors) == 1:
        return priors[0], {}
    num_actions = transitions["action"].shape[-1]
    if transitions.batch_size.numel() % num_actions:
        raise ValueError(
            f"select_prior: {transitions.batch_size.numel()} transitions are not whole starts of {num_actions} actions"
        )
    n_starts = transitions.batch_size.numel() // num_actions
    folds = min(int(folds), n_starts)
    fold = torch.arange(transitions.numel()) // num_actions % folds
    action = transitions["action"].argmax(-1)
    split = {"train": ([], []), "valid": ([], [])}
    for p in range(len(priors)):
        for k in range(folds):
            virtual = (p * folds + k) * num_actions
            for name, rows in (("train", fold != k), ("valid", fold == k)):
                rows = rows.nonzero().squeeze(-1)
                split[name][0].append(rows)
                split[name][1].append(virtual + action[rows])
    n_virtual = len(priors) * folds * num_actions
    train, valid = (_relabel(transitions, *split[name], n_virtual) for name in ("train", "valid"))
    per_virtual = torch.tensor(priors).repeat_interleave(folds * num_actions)
    models = fit_action_models(
        train, n_virtual, hidden, per_virtual, steps=steps, batch_size=batch_size, lr=lr, seed=seed,
        angle_dims=angle_dims, progress=progress, desc=f"prior by {folds}-fold cross-validation",
    )  # fmt: skip
    which = valid["action"].argmax(-1) // (folds * num_actions)
    scale = _output_scale(models, transitions)
    with torch.no_grad():
        pred_obs, pred_rew = models(valid["observation"], valid["action"])
        error = torch.cat(
            [models.increments(valid["next", "observation"], pred_obs), pred_rew - valid["next", "reward"]], -1
        )
        loss = (error / scale).pow(2).mean(-1)
    scores = {str(prior): loss[which == p].mean().item() for p, prior in enumerate(priors)}
    best = min(priors, key=lambda prior: scores[str(prior)])
    return best, scores


def _relabel(transitions: TensorDictBase, rows: list, actions: list, n_virtual: int) -> TensorDictBase:
    data = transitions[torch.cat(rows)].clone()
    data["action"] = torch.nn.functional.one_hot(torch.cat(actions), n_virtual)
    return data


def _output_scale(models: ActionModels, transitions: TensorDictBase) -> torch.Tensor:
    """The spread of the outputs (increments, reward) over all of a size's transitions: one
    scale for every fold, so that a fold whose own rewards happen to be constant (a floored
    normaliser) does not dominate the score."""
    obs, nxt = transitions["observation"], transitions["next", "observation"]
    out = torch.cat([models.increments(obs, nxt), transitions["next", "reward"]], -1)
    return out.std(0, correction=0).clamp_min(_STD_FLOOR)


def explanation_size(models: ActionModels, transitions: TensorDictBase) -> dict[str, float]:
    """How far a theory's explanations are from "no theory" on ``transitions``: the mean
    ``‖J − I‖_F`` of its model Jacobians (0 for a constant increment, i.e. ``s' = s + const``)
    and the mean ``‖ρ‖`` of its reward gradients (0 for a constant reward head)."""
    _, _, jac, rho = models.explain(transitions["observation"], transitions["action"])
    eye = torch.eye(models.obs_dim, dtype=jac.dtype)
    return {
        "jacobian_deviation": (jac - eye).norm(dim=(-2, -1)).mean().item(),
        "reward_gradient_norm": rho.norm(dim=-1).mean().item(),
    }
