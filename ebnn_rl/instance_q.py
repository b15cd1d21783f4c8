"""The paper's Q approximator: instance-based local quadratic fits to values and slopes (E7).

Mitchell & Thrun (1993), section 3: "this technique memorizes all training instances and their
slopes explicitly, and fits a local quadratic model over the l = 3 nearest neighbors to the
query point, fitting both target values and target slopes."
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import torch
from scipy.spatial import cKDTree
from tensordict.nn import TensorDictModule, TensorDictSequential
from torch import nn

from ebnn_rl import keys
from ebnn_rl.estimators import TDLambdaSlopeEstimator
from ebnn_rl.functional import _check_finite, checks_value, wrap_angle
from ebnn_rl.models import action_index

_FIELDS = ("states", "actions", "values", "slopes", "weights")
_FIT_CHUNK = 256  # queries per batched solve: their normal equations stay in cache


class LocalQuadraticQ(nn.Module):
    """E7: per action, a memory of instances ``(x_i, y_i, g_i, w_i)`` (state, value target,
    slope target, slope weight); ``Q(x, a)`` is the local quadratic fit around ``x``.

    To evaluate at ``x`` for action ``a``: take the nearest instances of ``a`` in the scaled
    metric (angles on the circle), write ``δ_i = (x_i − x) / σ`` (angle differences wrapped, ``σ``
    the ``feature_scale``) and fit ``q(δ) = c + bᵀδ + ½ δᵀHδ`` (``H`` symmetric) minimising

        ``Σ_{i ≤ l} κ_i [(q(δ_i) − y_i)² + w_i ‖∇q(δ_i) − σ ⊙ g_i‖²]
        + (1 − w̄) Σ_{l < i ≤ k} κ_i (q(δ_i) − y_i)² + ρ_H ‖H‖² + ρ_b ‖b‖²``

    and return ``Q = c`` and ``∂Q/∂x = b / σ`` (the slopes are scaled by the chain rule), with
    untrusted fits bounded by their neighbours' values (``bounded``, :meth:`_bound`). The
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
        bounded: keep untrusted fits within their neighbours' values (:meth:`_bound`); ``False``
            gives the unbounded local regression, which under TD bootstrapping can diverge.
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
        bounded: bool = True,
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
        self.bounded = bool(bounded)
        self.angle_dims = angle_dims
        self.register_buffer("feature_scale", scale)
        is_angle = torch.zeros(obs_dim, dtype=torch.bool)
        is_angle[list(angle_dims)] = True
        self.register_buffer("is_angle", is_angle, persistent=False)
        pairs = list(itertools.combinations_with_replacement(range(obs_dim), 2))
        self.register_buffer("_pair_j", torch.tensor([j for j, _ in pairs]), persistent=False)
        self.register_buffer("_pair_k", torch.tensor([k for _, k in pairs]), persistent=False)
        self.register_buffer("_pair_coef", torch.tensor([0.5 if j == k else 1.0 for j, k in pairs]), persistent=False)
        P = 1 + obs_dim + len(pairs)
        penalty = [torch.full((1,), 1e-9), torch.full((obs_dim,), linear_ridge), torch.full((P - 1 - obs_dim,), ridge)]
        self.register_buffer("_ridge", torch.cat(penalty).double(), persistent=False)  # on (c, b, H)
        for name in _FIELDS:  # the memory: buffers, so .to() moves it and state_dict() saves it
            self.register_buffer(name, None)
        self.clear()

    # -------------------------------------------------------------------------------- memory

    def clear(self) -> None:
        """Forgets every instance (the memory stays on the module's device)."""
        device, d = self.feature_scale.device, self.obs_dim
        self.states, self.slopes = torch.zeros(0, d, device=device), torch.zeros(0, d, device=device)
        self.actions = torch.zeros(0, dtype=torch.long, device=device)
        self.values, self.weights = torch.zeros(0, device=device), torch.zeros(0, device=device)
        self._trees = self._table = None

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
        obs = observation.detach().to(self.states).reshape(-1, self.obs_dim)
        _check_finite(observation=obs)
        self.states = torch.cat([self.states, obs])
        self.actions = torch.cat([self.actions, index.to(self.actions.device)])
        self.values = torch.cat([self.values, values])
        self.slopes = torch.cat([self.slopes, slopes])
        self.weights = torch.cat([self.weights, weights])
        self._trees = self._table = None

    def set_targets(self, value_target, slope_target, slope_weight) -> None:
        """Overwrites the targets of all stored instances at once, in the order they were added
        (experience replay re-targets them after every episode). The states do not change, so
        the neighbour index is kept."""
        self.values, self.slopes, self.weights = self._check_targets(
            value_target, slope_target, slope_weight, torch.Size([len(self)])
        )
        self._table = None

    def _check_targets(self, value_target, slope_target, slope_weight, lead):
        want = {"value_target": (*lead, 1), "slope_target": (*lead, self.obs_dim), "slope_weight": (*lead, 1)}
        got = {"value_target": value_target, "slope_target": slope_target, "slope_weight": slope_weight}
        for name, tensor in got.items():
            if tuple(tensor.shape) != want[name]:
                raise ValueError(f"{name} must have shape {want[name]}, got {tuple(tensor.shape)}")
        _check_finite(**got)
        if checks_value(slope_weight) and (slope_weight < 0).any():
            raise ValueError("slope_weight must be non-negative")
        like = self.states
        return (
            value_target.detach().to(like).reshape(-1),
            slope_target.detach().to(like).reshape(-1, self.obs_dim),
            slope_weight.detach().to(like).reshape(-1),
        )

    def _load_from_state_dict(self, state_dict, prefix, *args, **kwargs):
        # the memory's size is data, not architecture: take the saved instances whatever their number
        for name in _FIELDS:
            if prefix + name in state_dict:
                setattr(self, name, torch.empty_like(state_dict[prefix + name], device=self.feature_scale.device))
        self._trees = self._table = None
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)

    # ---------------------------------------------------------------------------- evaluation

    def forward(self, observation: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(action_value [*B, A], action_value_grad [*B, A, d])``; see :meth:`evaluate`."""
        return self.evaluate(observation)

    @torch.no_grad()
    def evaluate(self, observation: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Action values ``Q(x, ·)`` ``[*B, A]`` and their state gradients ``[*B, A, d]`` (the fits'
        own ``b``), for every action; the local fits are solved as batched linear solves. An
        empty batch ``[0, d]`` gives ``[0, A]`` and ``[0, A, d]``."""
        if observation.shape[-1:] != (self.obs_dim,):
            raise ValueError(f"observation must have last dim {self.obs_dim}, got {tuple(observation.shape)}")
        if observation.device != self.states.device:
            raise ValueError(f"observation is on {observation.device}, the memory on {self.states.device}")
        lead, dtype = observation.shape[:-1], observation.dtype
        query = observation.detach().to(self.states).reshape(-1, self.obs_dim)
        coords = self._search_coordinates(query)  # on the host for the KD-tree; refuses NaN queries
        if len(self) and len(query):
            value, grad = self._fit_all(query, self._neighbours(coords))  # neighbours [N, A, k], -1 where none
        else:  # an empty memory: every value and gradient is 0
            value = query.new_zeros(len(query), self.num_actions)
            grad = query.new_zeros(len(query), self.num_actions, self.obs_dim)
        value, grad = value.reshape(*lead, self.num_actions), grad.reshape(*lead, self.num_actions, self.obs_dim)
        return value.to(dtype), grad.to(dtype)

    def action_values(self, observation: torch.Tensor) -> torch.Tensor:
        """``Q(x, ·)`` ``[*B, A]`` alone: the planners' ``action_values`` interface."""
        return self.evaluate(observation)[0]

    # ----------------------------------------------------------------------------- neighbours

    def _search_coordinates(self, x: torch.Tensor) -> np.ndarray:
        """The metric's coordinates ``x / σ``, angles shifted into ``[0, 2π/σ)``: with the KD-tree's
        periodic ``boxsize`` the distance is ``‖wrap(x_i − x) / σ‖``, the fit's own ``‖δ_i‖``."""
        coords = (x.detach().cpu().double() / self.feature_scale.cpu().double()).numpy()
        if not np.isfinite(coords).all():
            raise ValueError("observation has NaN or inf entries")
        box = self._boxsize()
        if self.angle_dims:
            dims = list(self.angle_dims)
            period = box[dims]
            shifted = np.mod(coords[:, dims] + period / 2, period)
            coords[:, dims] = np.where(shifted >= period, 0.0, shifted)  # mod may round up to the period
        return coords

    def _boxsize(self) -> np.ndarray:
        """KD-tree periods: ``2π / σ_j`` for angles, 0 (not periodic) for the rest."""
        box = np.zeros(self.obs_dim)
        dims = list(self.angle_dims)
        box[dims] = 2 * math.pi / self.feature_scale.cpu().double().numpy()[dims]
        return box

    def _packed(self) -> torch.Tensor:
        """The memory as one table ``[n, 2d + 2]`` (state, value, slope, weight), so that a fit
        gathers its neighbours once; rebuilt when the memory or its targets are replaced (also by
        assignment or ``.to()``: the cache is keyed by the tensors it was built from)."""
        fields = (self.states, self.values, self.slopes, self.weights)
        key = tuple((t.data_ptr(), t.shape, t.device) for t in fields)
        if self._table is None or self._table[0] != key:
            packed = torch.cat([self.states, self.values[:, None], self.slopes, self.weights[:, None]], dim=-1)
            self._table = (key, packed)
        return self._table[1]

    def _index(self) -> list:
        """Per action, a :class:`_ActionIndex` over its instances (``None`` for an action with
        none), built when first needed after the memory changed."""
        if self._trees is None:
            coords, actions, box = self._search_coordinates(self.states), self.actions.cpu().numpy(), self._boxsize()
            self._trees = []
            for a in range(self.num_actions):
                idx = np.flatnonzero(actions == a)
                self._trees.append(_ActionIndex(idx, coords[idx], box) if len(idx) else None)
        return self._trees

    def _neighbours(self, coords: np.ndarray, periodic: bool = False) -> torch.Tensor:
        """The ``k = inductive_neighbours`` nearest instances of every action to the queries at
        :meth:`_search_coordinates` ``coords [N, d]``, nearest first, as memory positions
        ``[N, A, k]`` (-1 where an action has fewer than ``k``); exact. ``periodic`` asks
        ``cKDTree``'s periodic search for every query (the reference the benchmark times)."""
        k = self.inductive_neighbours
        out = np.full((len(coords), self.num_actions, k), -1, dtype=np.int64)
        workers = max(1, torch.get_num_threads()) if len(coords) >= 512 else 1  # threads only pay off for many queries
        for a, index in enumerate(self._index()):  # a loop over the A actions only
            if index is not None:
                kk = min(k, len(index.positions))
                out[:, a, :kk] = index.query(coords, kk, workers, periodic)
        return torch.from_numpy(out).to(self.states.device)

    def _brute_force_neighbours(self, query: torch.Tensor) -> torch.Tensor:
        """:meth:`_neighbours` by computing every distance (the reference for tests and benchmarks)."""
        k = self.inductive_neighbours
        out = torch.full((len(query), self.num_actions, k), -1, dtype=torch.long, device=query.device)
        for a in range(self.num_actions):
            idx = torch.nonzero(self.actions == a).squeeze(-1)
            if not len(idx):
                continue
            points = self.states[idx]
            rows = max(1, 2**20 // len(idx))  # chunks bound the [rows, n, d] differences
            for start in range(0, len(query), rows):
                delta = points[None] - query[start : start + rows, None]
                delta = torch.where(self.is_angle, wrap_angle(delta), delta) / self.feature_scale
                nearest = delta.square().sum(-1).topk(min(k, len(idx)), dim=-1, largest=False).indices
                out[start : start + rows, a, : nearest.shape[-1]] = idx[nearest]
        return out

    # ------------------------------------------------------------------------------ local fits

    def _fit_all(self, query: torch.Tensor, neighbours: torch.Tensor):
        """:meth:`_fit` in chunks of queries, which keep each batch of normal equations in cache."""
        value = query.new_empty(len(query), self.num_actions)
        grad = query.new_empty(len(query), self.num_actions, self.obs_dim)
        for start in range(0, len(query), _FIT_CHUNK):
            rows = slice(start, start + _FIT_CHUNK)
            value[rows], grad[rows] = self._fit(query[rows], neighbours[rows])
        return value, grad

    def _fit(self, query: torch.Tensor, neighbours: torch.Tensor):
        """Solves the local fits of ``query [N, d]`` on ``neighbours [N, A, k]``: ``(c [N, A], b / σ [N, A, d])``.

        The normal equations ``(Φᵀ K_v Φ + Σ_i s_i D_iᵀ D_i + R) θ = Φᵀ K_v y + Σ_i s_i D_iᵀ g_i``
        are formed directly: ``Φ`` the value rows ``φ(δ_i)``, ``D_i = ∂φ/∂δ (δ_i) = [0 | I | Q_i]``
        the slope rows of each of the ``l`` nearest (``Q_i`` the quadratic features' derivatives),
        ``K_v`` and ``s_i`` the value and slope row weights. In float64: the quadratic features
        of spread-out neighbours are ill-conditioned.
        """
        d, near = self.obs_dim, self.neighbours
        valid = neighbours >= 0  # [N, A, k]
        table = self._packed()
        rows = table.index_select(0, neighbours.clamp_min(0).reshape(-1))  # one gather, ~3x faster than []
        instances = rows.view(*neighbours.shape, table.shape[-1])  # [N, A, k, 2d + 2]
        states, y, slopes, weights = instances.split([d, 1, d, 1], dim=-1)
        delta = states - query[:, None, None, :]
        delta = (torch.where(self.is_angle, wrap_angle(delta), delta) / self.feature_scale).double()  # [N,A,k,d]
        y = y.squeeze(-1).double()  # [N, A, k]
        g = (slopes[..., :near, :] * self.feature_scale).double()  # slopes in scaled coordinates
        w = (weights.squeeze(-1).clamp(0, 1) * valid).double()
        valid = valid.double()
        kernel = (delta.square().sum(-1) + self.epsilon).reciprocal() * valid  # κ_i: the nearest count most
        kernel = kernel / kernel.sum(-1, keepdim=True).clamp_min(1e-30)
        # values of the l nearest with weight 1, of the others with 1 − w̄; slopes of the l nearest with w_i
        trust = (w[..., :near].sum(-1, keepdim=True) / valid[..., :near].sum(-1, keepdim=True).clamp_min(1)).clamp(0, 1)
        value_w = torch.cat([kernel[..., :near], kernel[..., near:] * (1 - trust)], dim=-1)
        slope_w = w[..., :near] * kernel[..., :near]  # [N, A, l]
        phi = self._features(delta)  # [N, A, k, P]
        weighted = phi * value_w.unsqueeze(-1)
        M = weighted.mT @ phi  # [N, A, P, P]
        rhs = (weighted.mT @ y.unsqueeze(-1)).squeeze(-1)  # [N, A, P]
        Q = self._feature_slopes(delta[..., :near, :])  # [N, A, l, d, P - 1 - d]
        sQ = Q * slope_w[..., None, None]
        lin, quad = slice(1, 1 + d), slice(1 + d, None)
        M[..., lin, lin] += slope_w.sum(-1)[..., None, None] * torch.eye(d, dtype=M.dtype, device=M.device)
        cross = sQ.sum(-3)  # Σ_i s_i Q_i [N, A, d, P - 1 - d]
        M[..., lin, quad] += cross
        M[..., quad, lin] += cross.mT
        M[..., quad, quad] += torch.einsum("...lmp,...lmq->...pq", sQ, Q)
        rhs[..., lin] += (g * slope_w.unsqueeze(-1)).sum(-2)
        rhs[..., quad] += torch.einsum("...lmp,...lm->...p", sQ, g)
        M.diagonal(dim1=-2, dim2=-1).add_(self._ridge)
        theta = torch.linalg.solve_ex(M, rhs.unsqueeze(-1))[0].squeeze(-1)  # [N, A, P]
        value, grad = theta[..., 0], theta[..., lin]
        if self.bounded:
            value, grad = self._bound(value, grad, y, value_w > 0, trust.squeeze(-1))
        return value.to(self.states.dtype), grad.to(self.states.dtype) / self.feature_scale

    @staticmethod
    def _bound(value, grad, y, fitted, trust):
        """``c' = w̄ c + (1 − w̄) clamp(c, min_i y_i, max_i y_i)`` over the values the fit used, and
        ``b' = b (w̄ + (1 − w̄) [c inside])``, the derivative of what is returned (a clamped value is
        flat). Untrusted (values-only) fits become averagers, whose value never leaves the range
        of the values fitted (Gordon 1995), so re-targeting under ``max_a`` cannot run away;
        trusted slopes keep the fit free to leave that range where they say so (exact recovery of
        a quadratic needs it)."""
        inf = torch.full_like(y, math.inf)
        low, high = torch.where(fitted, y, inf).amin(-1), torch.where(fitted, y, -inf).amax(-1)
        any_fitted = fitted.any(-1)
        inside = (value >= low) & (value <= high)
        clamped = torch.where(any_fitted, torch.minimum(torch.maximum(value, low), high), value)
        keep = trust + (1 - trust) * (inside | ~any_fitted).to(value.dtype)
        return trust * value + (1 - trust) * clamped, grad * keep.unsqueeze(-1)

    def _features(self, delta: torch.Tensor) -> torch.Tensor:
        """``φ(δ) = [1, δ, ½δ_j², δ_jδ_k (j<k)]`` ``[..., P]``: ``q(δ) = θ·φ(δ)``."""
        quad = self._pair_coef * delta.index_select(-1, self._pair_j) * delta.index_select(-1, self._pair_k)
        return torch.cat([torch.ones_like(delta[..., :1]), delta, quad], dim=-1)

    def _feature_slopes(self, delta: torch.Tensor) -> torch.Tensor:
        """``Q = ∂φ_quad/∂δ_m`` ``[..., d, P - 1 - d]``, the quadratic block of ``∂φ/∂δ = [0 | I | Q]``."""
        J, K, coef = self._pair_j, self._pair_k, self._pair_coef.to(delta.dtype)
        m = torch.arange(self.obs_dim, device=delta.device).unsqueeze(-1)
        at_k = delta.index_select(-1, K).unsqueeze(-2)  # delta[..., None, K], gathered ~3x faster
        at_j = delta.index_select(-1, J).unsqueeze(-2)
        return coef * ((J == m) * at_k + (K == m) * at_j)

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


class LocalQuadraticReplay:
    """The paper's training step for :class:`LocalQuadraticQ`: experience replay (Lin 1991) over
    every stored transition, each sweep E4 and E5 under the current Q, then the memory
    re-targeted (section 3: "memorizes all training instances and their slopes").

        replay = LocalQuadraticReplay(q, gamma=0.8, lmbda=0.7)
        for episode in episodes:
            rb.extend(episode)                    # explained and weighted as it is written
            replay(rb[: len(rb)], sweeps=1)       # every stored transition, oldest first

    ``episodes`` are the stored transitions in the order they were collected (whole episodes
    back to back, flat, explained and weighted: ``slope_weight`` is read). The memory holds them
    in that order: the first ``len(q)`` must be the ones it holds already (their states are
    checked; anything else is refused) and the rest are added, so the neighbour index is rebuilt
    only when new transitions arrive. Returns ``episodes`` with the targets of the last sweep.
    """

    def __init__(self, q: LocalQuadraticQ, *, gamma: float = 0.8, lmbda: float = 0.7):
        if not isinstance(q, LocalQuadraticQ):
            raise TypeError(f"q must be a LocalQuadraticQ, got {type(q).__name__}")
        self.q = q
        self.estimator = TDLambdaSlopeEstimator(gamma=gamma, lmbda=lmbda, value_network=q.as_value_network())

    def __call__(self, episodes, sweeps: int = 1):
        if episodes.ndim != 1:
            raise ValueError(f"episodes must be flat [N] transitions in collection order, got shape {episodes.shape}")
        if sweeps < 1:
            raise ValueError(f"sweeps must be at least 1, got {sweeps}")
        old = len(self.q)
        if old > len(episodes) or not torch.equal(episodes[keys.OBSERVATION][:old].to(self.q.states), self.q.states):
            raise ValueError(
                f"the memory's {old} instances are not the first {old} of the {len(episodes)} transitions given: "
                "replay needs every stored transition, oldest first, new ones appended"
            )
        for _ in range(sweeps):
            self.estimator(episodes)  # targets under the current Q
            targets = (episodes[keys.VALUE_TARGET], episodes[keys.SLOPE_TARGET], episodes[keys.SLOPE_WEIGHT])
            old = len(self.q)
            if old:
                self.q.set_targets(*(t[:old] for t in targets))
            if old < len(episodes):
                self.q.add(episodes[keys.OBSERVATION][old:], episodes[keys.ACTION][old:], *(t[old:] for t in targets))
        return episodes


class _ActionIndex:
    """One action's exact neighbour search in the periodic metric of :meth:`LocalQuadraticQ._search_coordinates`.

    A plain ``cKDTree`` over the instances and their periodic images (the minimum-image trick:
    each angle coordinate ``c`` in ``[0, P)`` also appears at ``c + P`` if ``c < P/2``, else at
    ``c − P``; ``2^{n_angles}`` copies), because ``cKDTree``'s own periodic search (``boxsize``)
    costs 2.2-2.9x as much per query (``bench_learners.py`` times the Q on either). Every
    instance's nearest image is among the copies, and any other copy of it is at least ``P/2``
    farther along some angle; so wherever the ``k``-th neighbour found is nearer than the
    smallest ``P/2``, the ``k`` found are the ``k`` nearest instances, each once. The search
    stops at that distance, and the queries it leaves short (a sparse memory) go to the periodic
    tree, built when first needed; once most queries so far were left short, the copies cost
    more than they save and the periodic tree answers alone (until the memory changes). Either
    way the neighbours are the same (bar distances that tie to within rounding, which may come
    in either order)."""

    def __init__(self, positions: np.ndarray, coords: np.ndarray, box: np.ndarray):
        self.positions, self.coords, self.box = positions, coords, box
        angles = np.flatnonzero(box > 0)
        image = coords + np.where(coords < box / 2, box, -box)  # the other copy of every angle coordinate
        copies = []
        for shifted in itertools.product((False, True), repeat=len(angles)):
            copy = coords.copy()
            for j, shift in zip(angles, shifted):
                if shift:
                    copy[:, j] = image[:, j]
            copies.append(copy)
        self.tree = cKDTree(np.concatenate(copies))
        self.reach = box[angles].min() / 2 if len(angles) else math.inf
        self._periodic, self._asked, self._short = None, 0, 0  # queries so far, and those left short

    def query(self, coords: np.ndarray, k: int, workers: int, periodic: bool = False) -> np.ndarray:
        """Memory positions ``[N, k]`` of the ``k`` nearest instances to ``coords [N, d]``, nearest first."""
        n = len(coords)
        if periodic or 2 * self._short > self._asked:
            return self.positions[self.periodic_tree().query(coords, k=k, workers=workers)[1].reshape(n, k)]
        # beyond `reach` the copies cannot be trusted: the search stops there (inf where it found too few)
        dist, nearest = self.tree.query(coords, k=k, workers=workers, distance_upper_bound=self.reach)
        far = np.flatnonzero(dist.reshape(n, k)[:, -1] >= self.reach)
        nearest = nearest.reshape(n, k) % len(self.positions)  # a copy -> its instance
        if len(far):
            nearest[far] = self.periodic_tree().query(coords[far], k=k, workers=workers)[1].reshape(len(far), k)
        self._asked, self._short = self._asked + n, self._short + len(far)
        return self.positions[nearest]

    def periodic_tree(self) -> cKDTree:
        """``cKDTree``'s own periodic search over the instances (``boxsize``), built once."""
        if self._periodic is None:
            self._periodic = cKDTree(self.coords, boxsize=self.box)
        return self._periodic


def _greedy_one_hot(action_value: torch.Tensor):
    best = action_value.argmax(-1, keepdim=True)
    one_hot = torch.zeros_like(action_value, dtype=torch.long).scatter_(-1, best, 1)
    return one_hot, action_value.gather(-1, best)
