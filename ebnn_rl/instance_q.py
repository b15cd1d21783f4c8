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

from ebnn_rl import _small_fit, keys
from ebnn_rl._fit_cache import FitCache
from ebnn_rl.estimators import TDLambdaSlopeEstimator
from ebnn_rl.functional import _check_finite, check_angle_dims, checks_value, wrap_angle
from ebnn_rl.models import action_index

_FIELDS = ("states", "actions", "values", "slopes", "weights")
_CURVATURE_FIELDS = ("curvatures", "curvature_weights")  # with curvature=True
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
        ridge: ``ρ_H``. The defaults of ``inductive_neighbours`` and ``ridge`` are generic
            starting points; the navigation task's tuned values (20 and 0.1) are in
            ``recipes/config/learner/local_quadratic.yaml``.
        linear_ridge: ``ρ_b``.
        feature_scale: ``σ``, a scalar or one per state entry.
        angle_dims: state entries that are angles.
        epsilon: ``ε`` of the distance weights, in squared scaled units.
        bounded: keep untrusted fits within their neighbours' values (:meth:`_bound`); ``False``
            gives the unbounded local regression, which under TD bootstrapping can diverge.
        curvature: fit the quadratic term to curvature targets as well: each of the ``l``
            nearest instances also carries a Hessian target ``Ĥ_i`` and weight ``u_i`` (``add`` and
            ``set_targets`` take them), adding ``Σ_{i ≤ l} κ_i u_i ‖H − σσᵀ ⊙ Ĥ_i‖²_F`` to the fit
            (``H`` is the quadratic's constant Hessian in scaled units). :meth:`evaluate_with_curvature`
            then gives ``∂²Q/∂x² = H / σσᵀ`` beside values and gradients, and the value network
            (:meth:`as_value_network`) writes it as ``action_value_hessian``. Every fit then goes
            through the batched torch solve (the few-query numpy path is slopes only).
        cache_size: queries whose solved fits are kept for reuse while their neighbourhood is
            unchanged (:meth:`_fits`; 8,192 take about 60 MB at ``d = 4``, ``A = 5``, ``k = 20``,
            the least recently asked making room); 0 keeps none. The values are bitwise the same
            either way.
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
        curvature: bool = False,
        cache_size: int = 8192,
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
        angle_dims = check_angle_dims(angle_dims, obs_dim)
        self.obs_dim, self.num_actions = obs_dim, num_actions
        self.neighbours, self.inductive_neighbours = int(neighbours), int(inductive_neighbours)
        self.ridge, self.linear_ridge, self.epsilon = float(ridge), float(linear_ridge), float(epsilon)
        self.bounded, self.curvature = bool(bounded), bool(curvature)
        self.angle_dims = angle_dims
        self.register_buffer("feature_scale", scale)
        is_angle = torch.zeros(obs_dim, dtype=torch.bool)
        is_angle[list(angle_dims)] = True
        self.register_buffer("is_angle", is_angle, persistent=False)
        period = torch.where(is_angle, 2 * math.pi, 0.0).double()
        self.register_buffer("_period", period, persistent=False)  # the fit's wrap: δ − p round(δ / p)
        self.register_buffer("_inv_period", torch.where(is_angle, 1 / period, 0.0), persistent=False)
        self.register_buffer("_scale64", scale.double(), persistent=False)
        self.register_buffer("_inv_scale", 1 / scale.double(), persistent=False)
        self._design_maps()
        P = self._value_map.shape[-1]
        penalty = [torch.full((1,), 1e-9), torch.full((obs_dim,), linear_ridge), torch.full((P - 1 - obs_dim,), ridge)]
        self.register_buffer("_ridge", torch.cat(penalty).double(), persistent=False)  # on (c, b, H)
        # the rows of θ = (c, b, H) a fit returns: (c, b), and H too with curvature
        self.register_buffer("_leading", torch.eye(P, P if curvature else 1 + obs_dim, dtype=torch.float64),
                             persistent=False)  # fmt: skip
        pairs = list(itertools.combinations_with_replacement(range(obs_dim), 2))
        self.register_buffer("_pairs", torch.tensor(pairs).T.contiguous(), persistent=False)  # [2, P − 1 − d]: (j, k)
        # ‖H − Ĥ‖²_F counts an off-diagonal pair twice
        self.register_buffer("_pair_mult", torch.tensor([1.0 if j == k else 2.0 for j, k in pairs]).double(),
                             persistent=False)  # fmt: skip
        self._cache = FitCache(cache_size)
        self._host_arrays = None  # _host()'s numpy views of the constants
        for name in self._fields():  # the memory: buffers, so .to() moves it and state_dict() saves it
            self.register_buffer(name, None)
        self.clear()

    # The fit's constants stay float64 whatever ``.to(dtype)`` / ``.float()`` asks: the fit is
    # solved in float64 (its quadratic features are ill-conditioned), and a cast would break it.
    _FLOAT64 = ("_period", "_inv_period", "_scale64", "_inv_scale", "_ridge", "_leading", "_value_map", "_slope_map",
                "_slope_base", "_pair_mult")  # fmt: skip

    def _fields(self) -> tuple[str, ...]:
        return _FIELDS + _CURVATURE_FIELDS if self.curvature else _FIELDS

    def _apply(self, fn, recurse=True):
        super()._apply(fn, recurse)
        for name in self._FLOAT64:
            self._buffers[name] = self._buffers[name].double()
        return self

    def _host(self) -> dict[str, np.ndarray]:
        """The fit's float64 constants as numpy arrays (views of the CPU buffers) for the small
        batches' fits (:mod:`~ebnn_rl._small_fit`), made again when a buffer is replaced (``.to()``)."""
        buffers = tuple(self._buffers[name] for name in self._FLOAT64)
        kept = getattr(self, "_host_arrays", None)  # absent from a module pickled before it existed
        if kept is None or any(a is not b for a, b in zip(kept[0], buffers)):
            kept = self._host_arrays = (buffers, {n: t.numpy() for n, t in zip(self._FLOAT64, buffers)})
        return kept[1]

    # -------------------------------------------------------------------------------- memory

    def clear(self) -> None:
        """Forgets every instance (the memory stays on the module's device)."""
        device, d = self.feature_scale.device, self.obs_dim
        self.states, self.slopes = torch.zeros(0, d, device=device), torch.zeros(0, d, device=device)
        self.actions = torch.zeros(0, dtype=torch.long, device=device)
        self.values, self.weights = torch.zeros(0, device=device), torch.zeros(0, device=device)
        if self.curvature:
            self.curvatures, self.curvature_weights = torch.zeros(0, d, d, device=device), torch.zeros(0, device=device)
        self._trees = self._table = self._grouped = None
        self._cache.clear()

    def __len__(self) -> int:
        return len(self.states)

    def counts(self) -> torch.Tensor:
        """Instances per action ``[A]``."""
        return torch.bincount(self.actions, minlength=self.num_actions)

    def add(
        self, observation, action, value_target, slope_target, slope_weight, curvature_target=None,
        curvature_weight=None,
    ) -> None:  # fmt: skip
        """Stores instances: ``observation [*B, d]``, ``action`` one-hot ``[*B, A]`` or index
        ``[*B]``, ``value_target [*B, 1]``, ``slope_target [*B, d]``, ``slope_weight [*B, 1]``;
        with ``curvature``, ``curvature_target [*B, d, d]`` and ``curvature_weight [*B, 1]`` too."""
        lead = observation.shape[:-1]
        if observation.shape[-1:] != (self.obs_dim,):
            raise ValueError(f"observation must have last dim {self.obs_dim}, got {tuple(observation.shape)}")
        index = action_index(action, self.num_actions, lead).reshape(-1)
        values, slopes, weights = self._check_targets(value_target, slope_target, slope_weight, lead)
        curvature = self._check_curvature(curvature_target, curvature_weight, lead)
        obs = observation.detach().to(self.states).reshape(-1, self.obs_dim)
        _check_finite(observation=obs)
        index = index.to(self.actions.device)
        kept = self._memory_kept()
        self.states = torch.cat([self.states, obs])
        self.actions = torch.cat([self.actions, index])
        self.values = torch.cat([self.values, values])
        self.slopes = torch.cat([self.slopes, slopes])
        self.weights = torch.cat([self.weights, weights])
        if curvature:
            self.curvatures = torch.cat([self.curvatures, curvature[0]])
            self.curvature_weights = torch.cat([self.curvature_weights, curvature[1]])
        self._trees = self._table = self._grouped = None
        if kept:  # the fits the new instances enter are dropped, the rest stay valid
            self._cache.added(obs, index, self._delta)
            self._checked()

    def set_targets(
        self, value_target, slope_target, slope_weight, curvature_target=None, curvature_weight=None
    ) -> None:
        """Overwrites the targets of all stored instances at once, in the order they were added
        (experience replay re-targets them after every episode). The states do not change, so
        the neighbour index is kept."""
        kept, old = self._memory_kept(), self.weights
        lead = torch.Size([len(self)])
        self.values, self.slopes, self.weights = self._check_targets(value_target, slope_target, slope_weight, lead)
        changed = self.weights != old
        curvature = self._check_curvature(curvature_target, curvature_weight, lead)
        if curvature:
            changed = changed | (curvature[1] != self.curvature_weights)
            self.curvatures, self.curvature_weights = curvature
        self._table = None
        if kept:  # new targets leave the fits' operators as they are; new slope (curvature) weights do not
            self._cache.reweighted(changed, self.neighbours)
            self._checked()

    def _check_curvature(self, curvature_target, curvature_weight, lead):
        """``(Ĥ [n, d, d], u [n])`` with ``curvature``, ``None`` without (which refuses them)."""
        given = curvature_target is not None or curvature_weight is not None
        if not self.curvature:
            if given:
                raise ValueError("curvature targets given to a LocalQuadraticQ built without curvature=True")
            return None
        d = self.obs_dim
        got = {"curvature_target": curvature_target, "curvature_weight": curvature_weight}
        want = {"curvature_target": (*lead, d, d), "curvature_weight": (*lead, 1)}
        for name, tensor in got.items():
            if tensor is None:
                raise ValueError(f"a LocalQuadraticQ with curvature=True needs {name} {want[name]}")
            if tuple(tensor.shape) != want[name]:
                raise ValueError(f"{name} must have shape {want[name]}, got {tuple(tensor.shape)}")
        _check_finite(**got)
        if checks_value(curvature_weight) and (curvature_weight < 0).any():
            raise ValueError("curvature_weight must be non-negative")
        like = self.states
        return curvature_target.detach().to(like).reshape(-1, d, d), curvature_weight.detach().to(like).reshape(-1)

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
        for name in self._fields():
            if prefix + name in state_dict:
                setattr(self, name, torch.empty_like(state_dict[prefix + name], device=self.feature_scale.device))
        self._trees = self._table = self._grouped = None
        self._cache.clear()
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)

    def _memory_kept(self) -> bool:
        """Whether the kept fits are of this memory: the instances' states, actions and slope weights
        are the tensors they were checked against, unmodified (assignment, ``.to()``, loading or an
        in-place change drops them)."""
        then = self._cache.memory
        return then is not None and _unchanged(then, self.states, self.actions, self.weights)

    def _checked(self) -> None:
        self._cache.memory = _snapshot(self.states, self.actions, self.weights)

    # ---------------------------------------------------------------------------- evaluation

    def forward(self, observation: torch.Tensor) -> tuple[torch.Tensor, ...]:
        """``(action_value [*B, A], action_value_grad [*B, A, d])``, and ``action_value_hessian
        [*B, A, d, d]`` with ``curvature``; see :meth:`evaluate`."""
        return self._evaluate(observation)

    def evaluate(self, observation: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Action values ``Q(x, ·)`` ``[*B, A]`` and their state gradients ``[*B, A, d]`` (the fits'
        own ``b``), for every action; the local fits are solved as batched linear solves. An
        empty batch ``[0, d]`` gives ``[0, A]`` and ``[0, A, d]``."""
        return self._evaluate(observation)[:2]

    def evaluate_with_curvature(self, observation: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """:meth:`evaluate` and the fits' Hessians ``∂²Q/∂x² = H / σσᵀ`` ``[*B, A, d, d]`` (``curvature`` only)."""
        if not self.curvature:
            raise RuntimeError("evaluate_with_curvature needs a LocalQuadraticQ built with curvature=True")
        return self._evaluate(observation)

    @torch.no_grad()
    def _evaluate(self, observation: torch.Tensor) -> tuple[torch.Tensor, ...]:
        if observation.shape[-1:] != (self.obs_dim,):
            raise ValueError(f"observation must have last dim {self.obs_dim}, got {tuple(observation.shape)}")
        if observation.device != self.states.device:
            raise ValueError(f"observation is on {observation.device}, the memory on {self.states.device}")
        lead, dtype = observation.shape[:-1], observation.dtype
        query = observation.detach().to(self.states).reshape(-1, self.obs_dim)
        d, A = self.obs_dim, self.num_actions
        if not self.curvature and len(self) and len(query) <= _small_fit.SMALL_BATCH and query.device.type == "cpu":
            fits = _small_fit.small_fits(self, query)  # a few queries: numpy is faster (refuses NaN queries too)
            out = tuple(torch.from_numpy(t).to(query) for t in fits)
        else:
            coords = self._search_coordinates(query)  # on the host for the KD-tree; refuses NaN queries
            if len(self) and len(query):
                out = self._fits(query, coords)
            else:  # an empty memory: every value, gradient (and Hessian) is 0
                shapes = ((A,), (A, d), (A, d, d))[: 3 if self.curvature else 2]
                out = tuple(query.new_zeros(len(query), *shape) for shape in shapes)
        shapes = ((A,), (A, d), (A, d, d))
        return tuple(t.reshape(*lead, *shape).to(dtype) for t, shape in zip(out, shapes))

    def action_values(self, observation: torch.Tensor) -> torch.Tensor:
        """``Q(x, ·)`` ``[*B, A]`` alone: the planners' ``action_values`` interface."""
        return self.evaluate(observation)[0]

    # ----------------------------------------------------------------------------- neighbours

    def _search_coordinates(self, x: torch.Tensor) -> np.ndarray:
        """The metric's coordinates (:func:`periodic_coordinates`): with the KD-tree's periodic
        ``boxsize`` the distance is ``‖wrap(x_i − x) / σ‖``, the fit's own ``‖δ_i‖``."""
        return periodic_coordinates(x, self.feature_scale, self.angle_dims)[0]

    def _boxsize(self) -> np.ndarray:
        """KD-tree periods: ``2π / σ_j`` for angles, 0 (not periodic) for the rest."""
        return periodic_box(self.feature_scale, self.angle_dims)

    def _packed(self) -> torch.Tensor:
        """The memory as one float64 table ``[n, 2d + 2]`` (state, value, slope, weight), so that a
        fit gathers its neighbours once; rebuilt when the memory or its targets are replaced (also
        by assignment, ``.to()`` or in place: the table is kept with the tensors it was built from)."""
        fields = (self.states, self.values, self.slopes, self.weights)
        if self.curvature:  # then the curvature targets (d·d) and weight
            fields += (self.curvatures, self.curvature_weights)
        if self._table is None or not _unchanged(self._table[0], *fields):
            columns = [self.states, self.values[:, None], self.slopes, self.weights[:, None]]
            if self.curvature:
                columns += [self.curvatures.flatten(1), self.curvature_weights[:, None]]
            packed = torch.cat(columns, dim=-1).double()
            self._table = (_snapshot(*fields), packed)
        return self._table[1]

    def _index(self) -> list:
        """Per action, a :class:`_ActionIndex` over its instances (``None`` for an action with
        none), built when first needed after the memory's states or actions changed (also by
        assignment or in place: the index is kept with the tensors it was built from)."""
        if self._trees is None or not _unchanged(self._trees[0], self.states, self.actions):
            coords, actions, box = self._search_coordinates(self.states), self.actions.cpu().numpy(), self._boxsize()
            trees = []
            for a in range(self.num_actions):
                idx = np.flatnonzero(actions == a)
                trees.append(_ActionIndex(idx, coords[idx], box) if len(idx) else None)
            self._trees = (_snapshot(self.states, self.actions), trees)
        return self._trees[1]

    def _groups(self) -> tuple[np.ndarray, np.ndarray] | None:
        """Each action's memory positions ``[A, m]`` (-1 padding, ``m`` the most instances of an
        action) and their states ``[A, m, d]`` (float64, 0 padding), for the small batches' brute
        force (:mod:`~ebnn_rl._small_fit`); ``None`` for a memory too large for it. Built when
        first needed after the memory's states or actions changed, as :meth:`_index`."""
        if self._grouped is None or not _unchanged(self._grouped[0], self.states, self.actions):
            actions = self.actions.cpu().numpy()
            counts = np.bincount(actions, minlength=self.num_actions)
            groups = None
            if counts.max() <= _small_fit.BRUTE_FORCE:
                order = np.argsort(actions, kind="stable")
                column = np.arange(len(actions)) - np.repeat(np.cumsum(counts) - counts, counts)
                positions = np.full((self.num_actions, counts.max()), -1, dtype=np.int64)
                positions[actions[order], column] = order
                states = np.where(positions[..., None] >= 0, self._packed().numpy()[positions, : self.obs_dim], 0.0)
                groups = positions, states
            self._grouped = (_snapshot(self.states, self.actions), groups)
        return self._grouped[1]

    def _neighbours(self, coords: np.ndarray, periodic: bool = False) -> torch.Tensor:
        """The ``k = inductive_neighbours`` nearest instances of every action to the queries at
        :meth:`_search_coordinates` ``coords [N, d]``, nearest first, as memory positions
        ``[N, A, k]`` (-1 where an action has fewer than ``k``); exact. ``periodic`` asks
        ``cKDTree``'s periodic search for every query (the reference the benchmark times)."""
        out = np.stack([self._action_neighbours(coords, a, periodic) for a in range(self.num_actions)], axis=1)
        return torch.from_numpy(out).to(self.states.device)

    def _action_neighbours(self, coords: np.ndarray, a: int, periodic: bool = False) -> np.ndarray:
        """:meth:`_neighbours` of action ``a`` alone: ``[N, k]`` on the host."""
        k, index = self.inductive_neighbours, self._index()[a]
        out = np.full((len(coords), k), -1, dtype=np.int64)
        if index is not None:
            workers = max(1, torch.get_num_threads()) if len(coords) >= 512 else 1  # threads pay for many queries only
            kk = min(k, len(index.positions))
            out[:, :kk] = index.query(coords, kk, workers, periodic)
        return out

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

    def _fits(self, query: torch.Tensor, coords: np.ndarray):
        """Values and gradients at ``query [N, d]`` (search coordinates ``coords``): the fits of
        queries seen before taken from :class:`~ebnn_rl._fit_cache.FitCache`, per action, where
        the memory around them has not changed since; the rest solved and kept."""
        cache = self._cache
        if not self._memory_kept():  # the memory was replaced, moved or loaded: nothing kept is valid
            cache.clear()
            self._checked()
        if not cache.capacity:
            return self._fit_all(query, self._neighbours(coords))
        keys = [row.tobytes() for row in query.cpu().numpy()]
        slots = cache.lookup(keys)
        new = {}  # the distinct queries not kept, at their first row
        for i in np.flatnonzero(slots < 0).tolist():
            new.setdefault(keys[i], i)
        if len(set(keys)) > cache.capacity:  # more distinct queries than it holds: solved and used once
            return self._fit_all(query, self._neighbours(coords))
        device = query.device
        fresh = np.zeros(0, dtype=np.int64)
        if new:  # solved for every action at once, the way acting (one fresh observation) needs it
            rows = np.fromiter(new.values(), dtype=np.int64, count=len(new))
            solved = dict(zip(cache.FIELDS, self._solve_all(query[rows], self._neighbours(coords[rows]))))
            fresh = cache.allocate(list(new), solved)  # free slots, or those least recently asked for
            contiguous = bool((np.diff(fresh) == 1).all())  # a slice copies, an index scatters
            at = slice(fresh[0], fresh[-1] + 1) if contiguous else torch.from_numpy(fresh).to(device)
            cache.store(at, None, solved)
            if len(new) == len(query):  # nothing kept was asked for: no gather
                return self._combine(*(solved[name] for name in cache.GATHERED))
            slots = cache.lookup(keys)
        kept, rows = np.unique(slots, return_index=True)  # each slot once, at a row that asks for it
        older = ~np.isin(kept, fresh)  # kept from before: some of their fits may be stale
        kept, rows = kept[older], rows[older]
        stale, action = np.nonzero(~cache.valid[torch.from_numpy(kept).to(device)].cpu().numpy())
        if len(stale):  # the (query, action) fits to solve again, in one batch
            rows = rows[stale]
            neighbours = np.empty((len(stale), 1, self.inductive_neighbours), dtype=np.int64)
            for a in np.unique(action).tolist():
                neighbours[action == a, 0] = self._action_neighbours(coords[rows[action == a]], a)
            solved = self._solve_all(query[rows], torch.from_numpy(neighbours).to(device))
            to = torch.from_numpy(kept[stale]).to(device), torch.from_numpy(action).to(device)
            cache.store(*to, dict(zip(cache.FIELDS, solved)))
        return self._combine(*cache.gather(torch.from_numpy(slots).to(device)))

    def _fit_all(self, query: torch.Tensor, neighbours: torch.Tensor):
        """Values and gradients at ``query [N, d]`` from the fits on ``neighbours [N, A, k]``, not kept."""
        return self._combine(*self._solve_all(query, neighbours)[1:5])

    def _solve_all(self, query: torch.Tensor, neighbours: torch.Tensor) -> tuple[torch.Tensor, ...]:
        """:meth:`_solve` in chunks of queries, which keep each batch of normal equations in cache:
        ``(query, neighbours, operator, fitted, trust, reach)``, each with the queries first."""
        parts = [
            self._solve(query[start : start + _FIT_CHUNK], neighbours[start : start + _FIT_CHUNK])
            for start in range(0, len(query), _FIT_CHUNK)
        ]
        return tuple(torch.cat(field) for field in zip(*parts)) if len(parts) > 1 else parts[0]

    def _solve(self, query: torch.Tensor, neighbours: torch.Tensor) -> tuple[torch.Tensor, ...]:
        """The local fits of ``query [N, d]`` on ``neighbours [N, A, k]``, as operators on their targets.

        Each fit is one weighted least-squares problem over ``R = k + l·d`` rows: the value rows
        ``φ(δ_i)`` with targets ``y_i`` and weights ``K_v``, and the slope rows
        ``D_i = ∂φ/∂δ (δ_i) = [0 | I | Q_i]`` of the ``l`` nearest with targets ``σ ⊙ g_i`` and
        weights ``s_i``. Stacked as ``X`` (targets ``t``, row weights ``r``), the normal equations
        ``(Xᵀ diag(r) X + R) θ = Xᵀ diag(r) t`` give ``(c, b) = S t`` with
        ``S = (M⁻¹ Xᵀ diag(r))[: 1 + d]`` (``M`` the left-hand side; the ridge makes it positive
        definite). ``S`` depends on the neighbours' states and slope weights, not on their targets,
        so replay, which re-targets the same instances, reuses it (:meth:`_fits`). ``φ`` and ``D``
        are linear in ``δ ⊗ δ`` and ``δ``: each is one product with a constant map
        (:meth:`_design_maps`). In float64: the quadratic features of spread-out neighbours are
        ill-conditioned.

        Returns ``query`` (float64), ``neighbours``, ``S [N, A, 1 + d, R]``, which values the fit
        used (``K_v > 0``, ``[N, A, k]``), the trust ``w̄ [N, A]`` and ``‖δ_k‖² [N, A]`` (the
        ``k``-th neighbour's squared distance; inf where an action has fewer than ``k``).
        """
        d, near = self.obs_dim, self.neighbours
        (n, A, k), P = neighbours.shape, self._value_map.shape[-1]
        valid = neighbours >= 0  # [N, A, k]
        query = query.double()
        rows = self._packed().index_select(0, neighbours.clamp_min(0).view(-1))  # one gather, ~3x faster than []
        states, _, _, weights = rows.view(n, A, k, -1)[..., : 2 * d + 2].split([d, 1, d, 1], dim=-1)
        delta = self._delta(states, query[:, None, None, :])  # δ_i [N, A, k, d]
        distance = delta.square().sum(-1)
        kernel = valid / (distance + self.epsilon)  # κ_i: the nearest count most
        kernel = kernel / kernel.sum(-1, keepdim=True).clamp_min(1e-30)
        # values of the l nearest with weight 1, of the others with 1 − w̄; slopes of the l nearest with w_i
        w = weights[..., :near, 0].clamp(0, 1) * valid[..., :near]
        trust = (w.sum(-1, keepdim=True) / valid[..., :near].sum(-1, keepdim=True).clamp_min(1)).clamp(0, 1)
        value_w = torch.cat([kernel[..., :near], kernel[..., near:] * (1 - trust)], dim=-1)
        slope_w = (w * kernel[..., :near]).repeat_interleave(d, dim=-1)  # one weight per slope row
        outer = (delta.unsqueeze(-1) * delta.unsqueeze(-2)).view(n * A * k, d * d)  # δ ⊗ δ
        phi = torch.cat([torch.ones_like(outer[:, :1]), delta.view(-1, d), outer], dim=-1) @ self._value_map
        D = delta[..., :near, :].reshape(-1, d) @ self._slope_map + self._slope_base  # [N·A·l, d·P]
        X = torch.cat([phi.view(n, A, k, P), D.view(n, A, near * d, P)], dim=-2)  # [N, A, R, P]
        row_w = torch.cat([value_w, slope_w], dim=-1)
        if self.curvature:  # rows e_p (∂²q/∂δ_j∂δ_k = θ_p) of the l nearest, weights κ_i u_i (×2 off the diagonal)
            u = rows.view(n, A, k, -1)[..., :near, -1].clamp_min(0) * valid[..., :near] * kernel[..., :near]
            pq = P - 1 - d
            e = torch.eye(P, dtype=X.dtype, device=X.device)[1 + d :]  # [pq, P]
            X = torch.cat([X, e.expand(n, A, near, pq, P).reshape(n, A, near * pq, P)], dim=-2)
            row_w = torch.cat([row_w, (u.unsqueeze(-1) * self._pair_mult).flatten(-2)], dim=-1)
        Xr = X * row_w.unsqueeze(-1)
        M = Xr.mT @ X
        M.diagonal(dim1=-2, dim2=-1).add_(self._ridge)
        # (M⁻¹)[:, : 1 + d] by LU (measured faster than Cholesky for these 15 x 15 systems)
        Z = torch.linalg.solve_ex(M, self._leading.expand(n, A, *self._leading.shape))[0]
        operator = (Xr @ Z).mT  # (M⁻¹ Xᵀ r)[: 1 + d] (all of it with curvature), M symmetric
        reach = torch.where(valid.all(-1), distance[..., -1], torch.inf)
        return query, neighbours, operator, value_w > 0, trust.squeeze(-1), reach

    def _delta(self, points: torch.Tensor, query: torch.Tensor) -> torch.Tensor:
        """``δ = wrap(x_i − x) / σ`` in float64 (angle differences wrapped, period 0 elsewhere),
        broadcast over ``points`` and ``query``: the fit's metric."""
        delta = points.double() - query.double()
        return (delta - self._period * torch.round(delta * self._inv_period)) * self._inv_scale

    def _combine(self, neighbours, operator, fitted, trust):
        """``(c, b) = S t`` with the neighbours' current targets ``t`` (:meth:`_solve`), bounded
        (:meth:`_bound`): ``(c [N, A], b / σ [N, A, d])``, and ``H / σσᵀ [N, A, d, d]`` with
        ``curvature`` (bounded as ``b``: a clamped value is flat)."""
        d, near = self.obs_dim, self.neighbours
        n, A, k = neighbours.shape
        rows = self._packed().index_select(0, neighbours.clamp_min(0).view(-1)).view(n, A, k, -1)
        y, slopes = rows[..., d], rows[..., :near, d + 1 : 2 * d + 1]
        t = [y, (slopes * self._scale64).flatten(-2)]
        j, kk = self._pairs
        if self.curvature:  # σ_j σ_k Ĥ_jk of each pair, for the l nearest
            curv = rows[..., :near, 2 * d + 2 : 2 * d + 2 + d * d].view(n, A, near, d, d)
            t.append((curv[..., j, kk] * self._scale64[j] * self._scale64[kk]).flatten(-2))
        theta = (operator @ torch.cat(t, dim=-1).unsqueeze(-1)).squeeze(-1)  # [N, A, 1 + d] (P with curvature)
        value, grad = theta[..., 0], theta[..., 1 : 1 + d]
        keep = torch.ones_like(value)
        if self.bounded:
            value, keep = self._bound(value, y, fitted, trust)
        out = value.to(self.states.dtype), (grad * keep.unsqueeze(-1) * self._inv_scale).to(self.states.dtype)
        if not self.curvature:
            return out
        hessian = theta.new_zeros(n, A, d, d)
        hessian[..., j, kk] = theta[..., 1 + d :]
        hessian[..., kk, j] = theta[..., 1 + d :]
        hessian = hessian * keep[..., None, None] * self._inv_scale[:, None] * self._inv_scale
        return (*out, hessian.to(self.states.dtype))

    @staticmethod
    def _bound(value, y, fitted, trust):
        """``c' = w̄ c + (1 − w̄) clamp(c, min_i y_i, max_i y_i)`` over the values the fit used, and
        the factor ``w̄ + (1 − w̄) [c inside]`` of its derivatives (``b' = b ·`` it, the derivative of
        what is returned: a clamped value is flat). Untrusted (values-only) fits become averagers,
        whose value never leaves the range of the values fitted (Gordon 1995), so re-targeting
        under ``max_a`` cannot run away;
        trusted slopes keep the fit free to leave that range where they say so (exact recovery of
        a quadratic needs it)."""
        inf = torch.full_like(y, math.inf)
        low, high = torch.where(fitted, y, inf).amin(-1), torch.where(fitted, y, -inf).amax(-1)
        any_fitted = fitted.any(-1)
        inside = (value >= low) & (value <= high)
        clamped = torch.where(any_fitted, torch.minimum(torch.maximum(value, low), high), value)
        keep = trust + (1 - trust) * (inside | ~any_fitted).to(value.dtype)
        return trust * value + (1 - trust) * clamped, keep

    def _design_maps(self) -> None:
        """The constant maps of :meth:`_solve`, as buffers: ``φ(δ) = [1, δ, δ ⊗ δ] Φ`` with
        ``φ = [1, δ, ½δ_j², δ_jδ_k (j<k)]`` (``q(δ) = θ·φ(δ)``), and its Jacobian rows
        ``∂φ/∂δ_m = D₀[m] + Σ_n δ_n T[n, m]`` (``D₀ = [0 | I | 0]``; ``T`` the derivatives of the
        quadratic features)."""
        d = self.obs_dim
        pairs = list(itertools.combinations_with_replacement(range(d), 2))
        P = 1 + d + len(pairs)
        value_map = torch.zeros(1 + d + d * d, P, dtype=torch.float64)
        value_map[: 1 + d, : 1 + d] = torch.eye(1 + d)
        slope_map = torch.zeros(d, d, P, dtype=torch.float64)  # [n, m, P]
        for p, (j, k) in enumerate(pairs):
            coef = 0.5 if j == k else 1.0
            value_map[1 + d + j * d + k, 1 + d + p] = coef
            slope_map[k, j, 1 + d + p] += coef  # ∂(c δ_j δ_k)/∂δ_m = c (δ_k [m = j] + δ_j [m = k])
            slope_map[j, k, 1 + d + p] += coef
        slope_base = torch.zeros(d, P, dtype=torch.float64)
        slope_base[:, 1 : 1 + d] = torch.eye(d)
        self.register_buffer("_value_map", value_map, persistent=False)
        self.register_buffer("_slope_map", slope_map.reshape(d, d * P), persistent=False)
        self.register_buffer("_slope_base", slope_base.reshape(d * P), persistent=False)

    # ------------------------------------------------------------------------------ adapters

    def as_value_network(self) -> TensorDictModule:
        """A TensorDict module writing ``action_value`` and ``action_value_grad`` from
        ``observation``: the value network of :class:`~ebnn_rl.estimators.TDLambdaSlopeEstimator`
        (which then uses these gradients instead of autograd); with ``curvature``, ``action_value_hessian`` too."""
        out_keys = [keys.ACTION_VALUE, keys.ACTION_VALUE_GRAD] + ([keys.ACTION_VALUE_HESSIAN] if self.curvature else [])
        return TensorDictModule(self, in_keys=[keys.OBSERVATION], out_keys=out_keys)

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

    A ``LocalQuadraticQ(curvature=True)`` is given curvature targets as well (the episodes must
    then hold the explainer's ``model_hessian`` and ``reward_hessian`` and the weighting's
    ``curvature_weight``), each weighted by ``curvature_coef`` times its ``curvature_weight``.
    """

    def __init__(self, q: LocalQuadraticQ, *, gamma: float = 0.8, lmbda: float = 0.7, curvature_coef: float = 1.0):
        if not isinstance(q, LocalQuadraticQ):
            raise TypeError(f"q must be a LocalQuadraticQ, got {type(q).__name__}")
        if not (isinstance(curvature_coef, int | float) and 0 <= curvature_coef < math.inf):
            raise ValueError(f"curvature_coef must be a non-negative number, got {curvature_coef!r}")
        self.q, self.curvature_coef = q, float(curvature_coef)
        self.estimator = TDLambdaSlopeEstimator(
            gamma=gamma, lmbda=lmbda, value_network=q.as_value_network(), curvature=q.curvature
        )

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
            if self.q.curvature:
                targets += (episodes[keys.CURVATURE_TARGET], self.curvature_coef * episodes[keys.CURVATURE_WEIGHT])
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


def periodic_box(scale: torch.Tensor, angle_dims) -> np.ndarray:
    """``cKDTree``'s ``boxsize`` for the metric ``‖wrap(x_i − x) / σ‖``: ``2π / σ_j`` for the
    angles, 0 (not periodic) for the rest. ``scale`` ``[d]``."""
    scale = scale.detach().cpu().double().numpy()
    box = np.zeros(len(scale))
    dims = list(angle_dims)
    box[dims] = 2 * math.pi / scale[dims]
    return box


def periodic_coordinates(x: torch.Tensor, scale: torch.Tensor, angle_dims) -> tuple[np.ndarray, np.ndarray]:
    """``x [N, d]`` as KD-tree coordinates ``x / σ`` (float64, on the host), angles shifted into
    ``[0, 2π/σ)``, and their :func:`periodic_box`; refuses NaN or inf entries."""
    coords = (x.detach().cpu().double() / scale.detach().cpu().double()).numpy()
    if not np.isfinite(coords).all():
        raise ValueError("observation has NaN or inf entries")
    box = periodic_box(scale, angle_dims)
    if angle_dims:
        dims = list(angle_dims)
        period = box[dims]
        shifted = np.mod(coords[:, dims] + period / 2, period)
        coords[:, dims] = np.where(shifted >= period, 0.0, shifted)  # mod may round up to the period
    return coords, box


def _snapshot(*tensors: torch.Tensor) -> tuple:
    """The tensors and their in-place versions: :func:`_unchanged` tells whether they are still the same."""
    return tuple((t, t._version) for t in tensors)


def _unchanged(snapshot: tuple, *tensors: torch.Tensor) -> bool:
    """Whether ``tensors`` are the very tensors of ``snapshot``, not modified in place since
    (held, so no other tensor can take their place in memory)."""
    return all(t is u and t._version == v for t, (u, v) in zip(tensors, snapshot))


def _greedy_one_hot(action_value: torch.Tensor):
    best = action_value.argmax(-1, keepdim=True)
    one_hot = torch.zeros_like(action_value, dtype=torch.long).scatter_(-1, best, 1)
    return one_hot, action_value.gather(-1, best)
