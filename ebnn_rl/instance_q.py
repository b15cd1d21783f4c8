"""The paper's Q approximator: instance-based local quadratic fits to values and slopes (E7).

Mitchell & Thrun (1993), section 3: "this technique memorizes all training instances and their
slopes explicitly, and fits a local quadratic model over the l = 3 nearest neighbors to the
query point, fitting both target values and target slopes."
"""

from __future__ import annotations

import itertools

import torch
from tensordict.nn import TensorDictModule, TensorDictSequential
from torch import nn

from ebnn_rl import keys
from ebnn_rl.functional import _check_finite, wrap_angle
from ebnn_rl.models import action_index

_FIELDS = ("states", "actions", "values", "slopes", "weights")
_CDIST_BUDGET = 2**20  # distances held at once by one neighbour search (4 MiB of float32: cache-sized)


class LocalQuadraticQ(nn.Module):
    """E7: per action, a memory of instances ``(x_i, y_i, g_i, w_i)`` (state, value target,
    slope target, slope weight); ``Q(x, a)`` is the local quadratic fit around ``x``.

    To evaluate at ``x`` for action ``a``: take the nearest instances of ``a`` in the scaled
    metric (angles on the circle), write ``δ_i = (x_i − x) / σ`` (angle differences wrapped, ``σ``
    the ``feature_scale``) and fit ``q(δ) = c + bᵀδ + ½ δᵀHδ`` (``H`` symmetric) minimising

        ``Σ_{i ≤ l} κ_i [(q(δ_i) − y_i)² + w_i ‖∇q(δ_i) − σ ⊙ g_i‖²]
        + (1 − w̄) Σ_{l < i ≤ k} κ_i (q(δ_i) − y_i)² + ρ_H ‖H‖² + ρ_b ‖b‖²``

    and return ``Q = c`` and ``∂Q/∂x = b / σ`` (the slopes are scaled by the chain rule). The
    ``l = neighbours`` nearest carry values and slopes, as in the paper. ``κ_i ∝ 1 / (‖δ_i‖² + ε)``
    (normalised over the neighbours) makes the fit local: near an instance its value and slope
    dominate, so the fit passes close to each neighbour's first-order Taylor model, which is
    what makes slopes pay off between instances (the paper's Fig. 2). Weighting does not change
    an exact fit: a quadratic is still recovered exactly where the data determine it.

    The inductive fallback: ``w̄`` is the mean slope weight of those ``l``. When slopes are
    trusted (``w̄ = 1``) the fit is the paper's; as trust falls, the values of the next
    ``inductive_neighbours − l`` instances enter with weight ``1 − w̄``; with no slopes at all
    (``w = 0``, purely inductive learning) it is a ridge-regularised local quadratic regression
    on the values of ``inductive_neighbours`` instances. Values and slopes of three points fix a
    quadratic in ``d = 4`` only on their affine span, and values alone fix far less: three
    values cannot even determine a local linear model, so the baseline needs more neighbours.
    ``ridge`` (``ρ_H``) chooses the curvature the data leave open; ``linear_ridge`` (``ρ_b``,
    tiny) only keeps degenerate fits (duplicates, empty memory) defined. With an empty memory
    an action's value and gradient are 0.

    Args:
        obs_dim: ``d``.
        num_actions: ``A``.
        neighbours: ``l``, instances fitted with values and slopes (paper: 3).
        inductive_neighbours: ``k >= l``, instances whose values enter as slopes lose trust.
        ridge: ``ρ_H``.
        linear_ridge: ``ρ_b``.
        feature_scale: ``σ``, a scalar or one per state entry.
        angle_dims: state entries that are angles.
        epsilon: ``ε`` of the distance weights, in squared scaled units.
    """

    def __init__(
        self,
        obs_dim: int,
        num_actions: int,
        *,
        neighbours: int = 3,
        inductive_neighbours: int = 9,
        ridge: float = 1e-2,
        linear_ridge: float = 1e-6,
        feature_scale: float | torch.Tensor = 1.0,
        angle_dims=(),
        epsilon: float = 1e-2,
    ):
        super().__init__()
        if obs_dim <= 0 or num_actions <= 0:
            raise ValueError(f"obs_dim and num_actions must be positive, got {obs_dim}, {num_actions}")
        if neighbours < 1 or inductive_neighbours < neighbours:
            raise ValueError(f"need 1 <= neighbours <= inductive_neighbours, got {neighbours}, {inductive_neighbours}")
        if not ridge > 0 or not linear_ridge > 0 or not epsilon > 0:
            raise ValueError(
                f"ridge, linear_ridge and epsilon must be positive, got {ridge}, {linear_ridge}, {epsilon}"
            )
        scale = torch.as_tensor(feature_scale, dtype=torch.float32).expand(obs_dim).clone()
        if (scale <= 0).any():
            raise ValueError(f"feature_scale must be positive, got {scale.tolist()}")
        angle_dims = tuple(int(i) for i in angle_dims)
        if any(not 0 <= i < obs_dim for i in angle_dims):
            raise ValueError(f"angle_dims must be indices in [0, {obs_dim}), got {angle_dims}")
        self.obs_dim, self.num_actions = obs_dim, num_actions
        self.neighbours, self.inductive_neighbours = int(neighbours), int(inductive_neighbours)
        self.ridge, self.linear_ridge, self.epsilon = float(ridge), float(linear_ridge), float(epsilon)
        self.angle_dims = angle_dims
        self.register_buffer("feature_scale", scale)
        is_angle = torch.zeros(obs_dim, dtype=torch.bool)
        is_angle[list(angle_dims)] = True
        self.register_buffer("is_angle", is_angle, persistent=False)
        pairs = list(itertools.combinations_with_replacement(range(obs_dim), 2))
        self.register_buffer("_pair_j", torch.tensor([j for j, _ in pairs]), persistent=False)
        self.register_buffer("_pair_k", torch.tensor([k for _, k in pairs]), persistent=False)
        self.register_buffer("_pair_coef", torch.tensor([0.5 if j == k else 1.0 for j, k in pairs]), persistent=False)
        self.clear()

    # -------------------------------------------------------------------------------- memory

    def clear(self) -> None:
        """Forgets every instance."""
        d = self.obs_dim
        self.states, self.slopes = torch.zeros(0, d), torch.zeros(0, d)
        self.actions, self.values, self.weights = torch.zeros(0, dtype=torch.long), torch.zeros(0), torch.zeros(0)
        self._index = None

    def __len__(self) -> int:
        return len(self.states)

    def counts(self) -> torch.Tensor:
        """Instances per action ``[A]``."""
        return torch.bincount(self.actions, minlength=self.num_actions)

    def add(self, observation, action, value_target, slope_target, slope_weight) -> None:
        """Stores instances: ``observation [*B, d]``, ``action`` one-hot ``[*B, A]`` or index
        ``[*B]``, ``value_target [*B, 1]``, ``slope_target [*B, d]``, ``slope_weight [*B, 1]``."""
        lead = observation.shape[:-1]
        if observation.shape[-1:] != (self.obs_dim,):
            raise ValueError(f"observation must have last dim {self.obs_dim}, got {tuple(observation.shape)}")
        index = action_index(action, self.num_actions, lead).reshape(-1)
        values, slopes, weights = self._check_targets(value_target, slope_target, slope_weight, lead)
        obs = observation.detach().float().reshape(-1, self.obs_dim)
        _check_finite(observation=obs)
        self.states = torch.cat([self.states, obs])
        self.actions = torch.cat([self.actions, index])
        self.values = torch.cat([self.values, values])
        self.slopes = torch.cat([self.slopes, slopes])
        self.weights = torch.cat([self.weights, weights])
        self._index = None

    def set_targets(self, value_target, slope_target, slope_weight) -> None:
        """Overwrites the targets of all stored instances at once, in the order they were added
        (experience replay re-targets them after every episode)."""
        self.values, self.slopes, self.weights = self._check_targets(
            value_target, slope_target, slope_weight, torch.Size([len(self)])
        )

    def _check_targets(self, value_target, slope_target, slope_weight, lead):
        want = {"value_target": (*lead, 1), "slope_target": (*lead, self.obs_dim), "slope_weight": (*lead, 1)}
        got = {"value_target": value_target, "slope_target": slope_target, "slope_weight": slope_weight}
        for name, tensor in got.items():
            if tuple(tensor.shape) != want[name]:
                raise ValueError(f"{name} must have shape {want[name]}, got {tuple(tensor.shape)}")
        _check_finite(**got)
        if (slope_weight < 0).any():
            raise ValueError("slope_weight must be non-negative")
        return (
            value_target.detach().float().reshape(-1),
            slope_target.detach().float().reshape(-1, self.obs_dim),
            slope_weight.detach().float().reshape(-1),
        )

    def get_extra_state(self) -> dict:
        return {name: getattr(self, name) for name in _FIELDS}

    def set_extra_state(self, state: dict) -> None:
        for name in _FIELDS:
            setattr(self, name, state[name])
        self._index = None

    # ---------------------------------------------------------------------------- evaluation

    def forward(self, observation: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(action_value [*B, A], action_value_grad [*B, A, d])``; see :meth:`evaluate`."""
        return self.evaluate(observation)

    @torch.no_grad()
    def evaluate(self, observation: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Action values ``Q(x, ·)`` ``[*B, A]`` and their state gradients ``[*B, A, d]`` (the fits'
        own ``b``), for every action; all local fits are solved as one batched linear solve."""
        if observation.shape[-1:] != (self.obs_dim,):
            raise ValueError(f"observation must have last dim {self.obs_dim}, got {tuple(observation.shape)}")
        _check_finite(observation=observation)
        lead, dtype = observation.shape[:-1], observation.dtype
        query = observation.detach().float().reshape(-1, self.obs_dim)
        if len(self) == 0:  # nothing stored: every value and gradient is 0
            value, grad = (
                query.new_zeros(len(query), self.num_actions),
                query.new_zeros(len(query), self.num_actions, self.obs_dim),
            )
        else:
            value, grad = self._fit(query, self._neighbours(query))  # neighbours [N, A, k], -1 where none
        return value.reshape(*lead, self.num_actions).to(dtype), grad.reshape(*lead, self.num_actions, -1).to(dtype)

    def _embed(self, x: torch.Tensor) -> torch.Tensor:
        """Search features: scaled entries, angles as scaled (cos, sin) (chord ≈ arc)."""
        scaled = x / self.feature_scale
        if not self.angle_dims:
            return scaled
        dims = list(self.angle_dims)
        r = 1.0 / self.feature_scale[dims]
        flat = scaled[:, ~self.is_angle]
        return torch.cat([flat, r * x[:, dims].cos(), r * x[:, dims].sin()], dim=-1)

    def _per_action(self):
        if self._index is None:
            embedded = self._embed(self.states) if len(self) else self.states
            self._index = [
                (idx, embedded[idx])
                for idx in (torch.nonzero(self.actions == a).squeeze(-1) for a in range(self.num_actions))
            ]
        return self._index

    def _neighbours(self, query: torch.Tensor) -> torch.Tensor:
        k = self.inductive_neighbours
        out = torch.full((len(query), self.num_actions, k), -1, dtype=torch.long)
        q = self._embed(query)
        for a, (idx, points) in enumerate(self._per_action()):  # a loop over the A actions only
            n = len(idx)
            if n == 0:
                continue
            kk = min(k, n)
            rows = max(1, _CDIST_BUDGET // n)
            for start in range(0, len(q), rows):  # chunks bound the distance matrix
                dist = torch.cdist(q[start : start + rows], points)
                nearest = dist.topk(kk, dim=-1, largest=False).indices
                out[start : start + rows, a, :kk] = idx[nearest]
        return out

    def _fit(self, query: torch.Tensor, neighbours: torch.Tensor):
        d, near = self.obs_dim, self.neighbours
        valid = neighbours >= 0  # [N, A, k]
        safe = neighbours.clamp_min(0)
        delta = self.states[safe] - query[:, None, None, :]
        delta = torch.where(self.is_angle, wrap_angle(delta), delta) / self.feature_scale  # [N, A, k, d]
        y = self.values[safe]  # [N, A, k]
        g = self.slopes[safe] * self.feature_scale  # slopes in scaled coordinates
        w = self.weights[safe].clamp(0, 1) * valid
        kernel = 1.0 / (delta.square().sum(-1) + self.epsilon)  # κ_i: the nearest instance counts most
        kernel = kernel * valid / (kernel * valid).sum(-1, keepdim=True).clamp_min(1e-30)
        # per-row weights: values of the l nearest with weight 1, of the others with 1 − w̄
        trust = (w[..., :near].sum(-1, keepdim=True) / valid[..., :near].sum(-1, keepdim=True).clamp_min(1)).clamp(0, 1)
        value_w = torch.cat([torch.ones_like(w[..., :near]), (1 - trust).expand_as(w[..., near:])], dim=-1) * kernel
        slope_w = torch.cat([w[..., :near], torch.zeros_like(w[..., near:])], dim=-1) * kernel
        # Weighted least squares as a stack of rows: the k value rows, then d slope rows for each
        # of the l nearest (the others carry no slope); normal equations in float64, since the
        # quadratic features of spread-out neighbours are ill-conditioned.
        delta = delta.double()
        phi, dphi = self._features(delta), self._feature_slopes(delta[..., :near, :])  # [N,A,k,P], [N,A,l,d,P]
        sv, ss = value_w.double().sqrt().unsqueeze(-1), slope_w[..., :near].double().sqrt()[..., None, None]
        rows = torch.cat([phi * sv, (dphi * ss).flatten(-3, -2)], dim=-2)
        targets = torch.cat(
            [y.double() * sv.squeeze(-1), (g[..., :near, :].double() * ss.squeeze(-1)).flatten(-2)], dim=-1
        )
        M = rows.transpose(-1, -2) @ rows  # [N, A, P, P]
        rhs = (rows.transpose(-1, -2) @ targets.unsqueeze(-1)).squeeze(-1)
        P = phi.shape[-1]
        ridge = [torch.full((1,), 1e-9), torch.full((d,), self.linear_ridge), torch.full((P - 1 - d,), self.ridge)]
        M = M + torch.diag(torch.cat(ridge).double())
        theta = torch.linalg.solve(M, rhs.unsqueeze(-1)).squeeze(-1).float()  # [N, A, P]
        return theta[..., 0], theta[..., 1 : 1 + d] / self.feature_scale

    def _features(self, delta: torch.Tensor) -> torch.Tensor:
        """``φ(δ) = [1, δ, ½δ_j², δ_jδ_k (j<k)]`` ``[..., P]``: ``q(δ) = θ·φ(δ)``."""
        quad = self._pair_coef * delta[..., self._pair_j] * delta[..., self._pair_k]
        return torch.cat([torch.ones_like(delta[..., :1]), delta, quad], dim=-1)

    def _feature_slopes(self, delta: torch.Tensor) -> torch.Tensor:
        """``∂φ/∂δ_m`` ``[..., d, P]``: ``∇q(δ) = (∂φ/∂δ) θ``."""
        d = self.obs_dim
        J, K, coef = self._pair_j, self._pair_k, self._pair_coef
        m = torch.arange(d, device=delta.device).unsqueeze(-1)
        dquad = coef * ((J == m) * delta[..., None, K] + (K == m) * delta[..., None, J])  # [..., d, Q]
        eye = torch.eye(d, dtype=delta.dtype, device=delta.device).expand(*delta.shape[:-1], d, d)
        return torch.cat([torch.zeros_like(delta[..., None]), eye, dquad], dim=-1)

    # ------------------------------------------------------------------------------ adapters

    def as_value_network(self) -> TensorDictModule:
        """A TensorDict module writing ``action_value`` and ``action_value_grad`` from
        ``observation``: the value network of :class:`~ebnn_rl.estimators.TDLambdaSlopeEstimator`
        (which then uses these gradients instead of autograd)."""
        return TensorDictModule(self, in_keys=[keys.OBSERVATION], out_keys=[keys.ACTION_VALUE, keys.ACTION_VALUE_GRAD])

    def greedy_policy(self) -> TensorDictSequential:
        """The greedy policy in TorchRL's ``QValueModule`` convention: writes a one-hot
        ``action`` and ``chosen_action_value``. Ties (an empty memory gives all zeros) go to the
        lowest index, where ``QValueModule``'s one-hot would mark every tied action."""
        greedy = TensorDictModule(
            _greedy_one_hot, in_keys=[keys.ACTION_VALUE], out_keys=[keys.ACTION, "chosen_action_value"]
        )
        return TensorDictSequential(self.as_value_network(), greedy)


def _greedy_one_hot(action_value: torch.Tensor):
    best = action_value.argmax(-1, keepdim=True)
    one_hot = torch.zeros_like(action_value, dtype=torch.long).scatter_(-1, best, 1)
    return one_hot, action_value.gather(-1, best)
