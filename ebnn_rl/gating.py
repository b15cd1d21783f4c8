"""LOB*-gated planning: one learner that uses the theory as far as it has been measured to hold.

The planners of :mod:`ebnn_rl.planning` trust every prediction of the theory; EBNN trusts its
slopes by LOB*. Here the same measurement, the theory's error on the agent's own real steps
(E2's ``e_t``), gates the planners too, per state:

* :class:`TheoryTrust`: ``c(s) = clamp((e_gate − ē(s)) / (e_gate − e_full), 0, 1)`` with ``ē(s)`` the mean E2
  error of the ``k`` stored real steps nearest ``s`` (state and reward errors both: a reward head
  that predicts 0 at the goal is wrong exactly where it matters, and ensemble variance would not
  see it); optionally times a global factor ``c_T`` from the reward head's error on every
  terminal step seen (:func:`terminal_trust`), since those rare steps are seldom among a state's
  neighbours but are what a lookahead's values rest on; before anything is measured the trust
  is a prior ``c₀`` (``prior_trust``); with ``measure="bias"`` ``ē(s)`` is the error of the
  neighbours' mean residual instead, so that noise in the outcomes is not counted as the
  theory's error;
* :class:`GatedPolicy`: acts on ``c(s) Q_n(s, ·) + (1 − c(s)) Q(s, ·)``, the depth-``n``
  lookahead where the theory is trusted and the learned Q where it is not;
* :class:`~ebnn_rl.planning.DynaImagination` with ``trust=``: each imagined rollout is kept with
  probability ``c`` of its start state, so a theory trusted nowhere imagines nothing.

LOB* stays on the slopes. With ``c = 0`` everywhere the learner is EBNN exactly; with a perfect
theory (``c = 1``) it acts as the lookahead planner.
"""

from __future__ import annotations

import torch
from scipy.spatial import cKDTree
from tensordict import TensorDictBase

from ebnn_rl import keys
from ebnn_rl.functional import _check_finite, prediction_error, prediction_residual, residual_error
from ebnn_rl.instance_q import periodic_coordinates
from ebnn_rl.planning import LookaheadPolicy, lookahead_action_values

__all__ = ["GatedPolicy", "TheoryTrust", "gated_action_values", "terminal_trust", "trust_from_errors"]

MEASURES = ("error", "bias")  # TheoryTrust's ē(s): the neighbours' mean error, or the error of their mean residual


def trust_from_errors(errors: torch.Tensor, max_error: float, full_trust_error: float = 0.0) -> torch.Tensor:
    """The gate's trust of a state from the E2 errors of its ``k`` nearest real steps:

        ē = mean_i e_i,   c = clamp((e_gate − ē) / (e_gate − e_full), 0, 1)

    (``c = 1 − ē / e_gate`` for ``e_full = 0``, LOB*'s E2 form). ``errors [*B, k]``
    (non-negative), ``e_gate = max_error`` (trusted no more), ``e_full = full_trust_error``
    (trusted fully, ``0 <= e_full < e_gate``); returns ``c [*B, 1]``. The mean comes before the
    clamp, so one badly predicted step among good ones still lowers the trust.
    """
    if not 0 <= full_trust_error < max_error < float("inf"):
        raise ValueError(f"need 0 <= full_trust_error < max_error < inf, got {full_trust_error!r}, {max_error!r}")
    if errors.ndim < 1 or errors.shape[-1] < 1:
        raise ValueError(f"errors must be [*B, k] with k >= 1, got shape {tuple(errors.shape)}")
    _check_finite(errors=errors)
    if (errors < 0).any():
        raise ValueError("errors must be non-negative")
    mean = errors.mean(-1, keepdim=True)
    return ((max_error - mean) / (max_error - full_trust_error)).clamp(0.0, 1.0)


def terminal_trust(reward_errors: torch.Tensor, max_error: float | None, full_trust_error: float = 0.0,
                   prior: float = 0.0) -> float:  # fmt: skip
    """The reward head's trust on the steps that end episodes (the goal, a contact):

        ``ē_T = mean_i |r̂_i − r_i| / σ_r`` over the terminal steps ``i`` seen,
        ``c_T = clamp((e_T,gate − ē_T) / (e_T,gate − e_T,full), 0, 1)``,

    a scalar for every state, :class:`TheoryTrust`'s second factor. ``e_T,gate = 1`` is the
    error of a head that predicts nothing where the reward is ±1 (the 5-example theory's, trained
    on zeros): no use to planning. ``reward_errors [n]``; ``max_error=None``: the factor is off
    (``1``); no terminal step seen yet: ``prior`` (``c₀``, nothing measured; ``0`` by default).
    """
    if max_error is None:
        return 1.0
    if reward_errors.ndim != 1:
        raise ValueError(f"reward_errors must be [n], got shape {tuple(reward_errors.shape)}")
    if not len(reward_errors):
        trust_from_errors(torch.zeros(1, 1), max_error, full_trust_error)  # checks the settings
        return _check_prior(prior)
    return float(trust_from_errors(reward_errors.reshape(1, -1), max_error, full_trust_error))


def _check_prior(prior: float) -> float:
    if not 0 <= prior <= 1:
        raise ValueError(f"prior_trust must lie in [0, 1], got {prior!r}")
    return float(prior)


def gated_action_values(trust: torch.Tensor, planned: torch.Tensor, learned: torch.Tensor) -> torch.Tensor:
    """``Q_c(s, a) = c(s) Q_n(s, a) + (1 − c(s)) Q(s, a)``: ``trust [*B, 1]`` in ``[0, 1]``,
    ``planned`` (the lookahead's ``Q_n``) and ``learned`` ``[*B, A]``; returns ``[*B, A]``
    (``learned`` itself where ``c = 0``, ``planned`` where ``c = 1``)."""
    if planned.shape != learned.shape or trust.shape != (*learned.shape[:-1], 1):
        raise ValueError(
            f"need trust [*B, 1] and planned, learned [*B, A]; got {tuple(trust.shape)}, "
            f"{tuple(planned.shape)}, {tuple(learned.shape)}"
        )
    if (trust < 0).any() or (trust > 1).any():
        raise ValueError("trust must lie in [0, 1]")
    return torch.where(trust == 0, learned, torch.where(trust == 1, planned, trust * planned + (1 - trust) * learned))


class TheoryTrust:
    """``c(s)`` (:func:`trust_from_errors`) from the theory's measured errors on real steps.

    :meth:`fit` reads explained real transitions (flat ``[N]``, as the replay buffer stores them
    after the explainer: ``observation``, the explainer's predicted observation and reward, and
    ``("next", observation / reward)``), computes each step's E2 error with the explainer's own
    scales and angles, and indexes the steps' states. ``trust(observation [*B, d])`` is then
    ``[*B, 1]``: the mean error of the ``neighbours`` nearest stored states in the metric
    ``‖wrap(x_i − x) / σ‖`` (``σ = feature_scale``, angles on the circle), against
    ``max_error`` and ``full_trust_error``. Before any step is fitted nothing has been measured,
    and the trust is the prior ``c₀`` at every state (``0``: a theory is trusted only once
    measured; ``1``: it is acted on until its first real steps say otherwise); the terminal factor
    is ``c₀`` too until a terminal step has been seen.

    The defaults of ``full_trust_error``, ``terminal_full_trust_error``, ``prior_trust`` and
    ``measure`` are the gated learner's tuned values (``recipes/config/planner/gated.yaml``, every
    setting tried in ``recipes/results/model_based.md``). ``max_error`` (tuned 0.2 there) and
    ``terminal_max_error`` (1.0 there: a reward head that predicts nothing where the reward is
    ±1) are in the task's units, so they have no default.

    Args:
        explainer: the :class:`~ebnn_rl.transforms.ModelJacobianExplainer` that explained the
            steps (its keys, ``state_scale``, ``reward_scale`` and ``angle_dims`` are used).
        max_error: ``e_gate``, the mean error at which a state's theory is trusted no more.
        full_trust_error: ``e_full``, the mean error at or below which it is trusted fully.
        neighbours: ``k``.
        feature_scale: ``σ``, a scalar or one per state entry.
        terminal_max_error: ``e_T,gate`` of :func:`terminal_trust` (``None``: no terminal factor).
        terminal_full_trust_error: ``e_T,full``.
        prior_trust: ``c₀`` in ``[0, 1]``, the trust of what has not been measured yet.
        measure: ``"error"``: ``ē(s)`` the neighbours' mean E2 error (noise in the outcomes counts
            as the theory's error); ``"bias"``: the E2 error of their mean signed residual
            (:func:`~ebnn_rl.functional.residual_error`), the error of the theory's mean
            prediction there: zero-mean noise averages out, a bias does not.
    """

    def __init__(self, explainer, *, max_error: float, full_trust_error: float = 0.05, neighbours: int = 10,
                 feature_scale=1.0, terminal_max_error: float | None = None,
                 terminal_full_trust_error: float = 0.5, prior_trust: float = 0.5,
                 measure: str = "bias"):  # fmt: skip
        trust_from_errors(torch.zeros(1, 1), max_error, full_trust_error)  # checks them
        if terminal_max_error is not None and not 0 <= terminal_full_trust_error < terminal_max_error < float("inf"):
            raise ValueError("need 0 <= terminal_full_trust_error < terminal_max_error < inf, got "
                             f"{terminal_full_trust_error!r}, {terminal_max_error!r}")  # fmt: skip
        self.prior_trust = _check_prior(prior_trust)
        if measure not in MEASURES:
            raise ValueError(f"measure must be one of {MEASURES}, got {measure!r}")
        self.measure = measure
        if not isinstance(neighbours, int) or neighbours < 1:
            raise ValueError(f"neighbours must be a positive integer, got {neighbours!r}")
        scale = torch.as_tensor(feature_scale, dtype=torch.float64)
        if not torch.isfinite(scale).all() or (scale <= 0).any():
            raise ValueError(f"feature_scale must be positive, got {feature_scale!r}")
        self.explainer, self.neighbours, self.feature_scale = explainer, neighbours, scale
        self.max_error, self.full_trust_error = float(max_error), float(full_trust_error)
        self.terminal_max_error, self.terminal_full_trust_error = terminal_max_error, float(terminal_full_trust_error)
        self.errors, self._tree, self.terminal = torch.zeros(0, dtype=torch.float64), None, 0.0
        self.obs_dim: int | None = None  # d of the fitted states
        self.residuals = torch.zeros(0, 0, dtype=torch.float64)  # measure="bias": each step's ρ [N, d + 1]

    def errors_of(self, data: TensorDictBase) -> torch.Tensor:
        """E2's error ``e [N, 1]`` of each explained transition of ``data``."""
        return self._explained(data, prediction_error)

    def residuals_of(self, data: TensorDictBase) -> torch.Tensor:
        """E2's signed, scaled residual ``ρ [N, d + 1]`` of each explained transition of ``data``."""
        return self._explained(data, prediction_residual)

    def _explained(self, data: TensorDictBase, measure):
        k = self.explainer.tensor_keys
        need = [k.observation, k.predicted_observation, k.predicted_reward, ("next", k.observation), ("next", k.reward)]
        missing = [key for key in need if key not in data.keys(True)]
        if missing:
            raise KeyError(f"TheoryTrust needs explained transitions; missing {missing} (explain them first)")
        return measure(
            data.get(k.predicted_observation), data.get(("next", k.observation)).to(data.get(k.predicted_observation)),
            data.get(k.predicted_reward), data.get(("next", k.reward)).to(data.get(k.predicted_reward)),
            state_scale=self.explainer.state_scale, reward_scale=self.explainer.reward_scale,
            angle_dims=self.explainer.angle_dims,
        )  # fmt: skip

    def fit(self, data: TensorDictBase) -> TheoryTrust:
        """Measures the theory on the real transitions ``data`` ``[N]`` (replacing what was fitted)."""
        if data.batch_dims != 1:
            raise ValueError(f"fit takes flat transitions [N], got batch size {tuple(data.batch_size)}")
        observation = data.get(self.explainer.tensor_keys.observation)
        _check_finite(observation=observation)
        errors = self.errors_of(data).reshape(-1).double()
        self.obs_dim = observation.shape[-1]
        self.errors, self._tree = errors, None
        if self.measure == "bias":
            self.residuals = self.residuals_of(data).double()
        if len(errors):
            coords, box = self._coordinates(observation)
            self._tree = cKDTree(coords, boxsize=box)
        self.terminal = terminal_trust(self._terminal_reward_errors(data), self.terminal_max_error,
                                       self.terminal_full_trust_error, self.prior_trust)  # fmt: skip
        return self

    def _terminal_reward_errors(self, data: TensorDictBase) -> torch.Tensor:
        """``|r̂ − r| / σ_r`` ``[n]`` on the steps of ``data`` that ended an episode."""
        k = self.explainer.tensor_keys
        if self.terminal_max_error is None:
            return torch.zeros(0, dtype=torch.float64)
        if ("next", keys.TERMINATED) not in data.keys(True):
            raise KeyError(
                f"TheoryTrust's terminal factor needs {('next', keys.TERMINATED)!r}, the steps that ended episodes"
            )
        ended = data.get(("next", keys.TERMINATED)).reshape(-1).bool()
        predicted = data.get(k.predicted_reward).reshape(-1)[ended].double()
        observed = data.get(("next", k.reward)).reshape(-1)[ended].double()
        return (predicted - observed).abs() / self.explainer.reward_scale

    def _coordinates(self, observation: torch.Tensor):
        scale = self.feature_scale.expand(observation.shape[-1])
        coords, box = periodic_coordinates(observation, scale, self.explainer.angle_dims)
        return coords, box if box.any() else None

    def trusts_nothing(self) -> bool:
        """Whether ``c = 0`` at every state: no step fitted and a prior of 0, every step's error at
        least ``e_gate`` (measure ``"error"``: then every neighbourhood's mean is too), or the
        terminal factor 0."""
        if not len(self.errors):
            return self.prior_trust == 0
        # a mean residual can be small where every residual is large: no such shortcut for "bias"
        return (self.measure == "error" and bool(self.errors.min() >= self.max_error)) or self.terminal == 0

    def __call__(self, observation: torch.Tensor) -> torch.Tensor:
        fitted = self.obs_dim if self._tree is not None else None  # the states measured have d entries
        d = observation.shape[-1] if observation.ndim else 0
        if d < 1 or d != (fitted or d):
            raise ValueError(f"observation must be [*B, {fitted or 'd'}], got shape {tuple(observation.shape)}")
        _check_finite(observation=observation)
        lead = observation.shape[:-1]
        if self._tree is None:
            return torch.full((*lead, 1), self.prior_trust, dtype=observation.dtype, device=observation.device)
        k = min(self.neighbours, len(self.errors))
        coords = self._coordinates(observation.reshape(-1, observation.shape[-1]))[0]
        nearest = torch.from_numpy(self._tree.query(coords, k=k)[1].reshape(len(coords), k))
        errors = self.errors[nearest] if self.measure == "error" else residual_error(self.residuals[nearest].mean(1))
        trust = trust_from_errors(errors, self.max_error, self.full_trust_error) * self.terminal
        return trust.reshape(*lead, 1).to(observation.dtype).to(observation.device)


class GatedPolicy(LookaheadPolicy):
    """The greedy policy on :func:`gated_action_values`: the depth-``depth`` lookahead through
    the theory (:func:`~ebnn_rl.planning.lookahead_action_values`, the learned Q at its leaves)
    where ``trust`` says the theory holds, the learned Q where it does not. Writes
    ``action_value [*B, A]`` and a one-hot ``action`` (``QValueModule``'s keys), as
    :class:`~ebnn_rl.planning.LookaheadPolicy` does. The lookahead is computed only for the
    states with ``c > 0``.

    Args:
        model: the theory, ``(observation [N, d], action index [N]) -> (next [N, d], reward [N, 1])``.
        action_values: the learned Q, ``[N, d] -> [N, A]``.
        trust: ``observation [N, d] -> c [N, 1]`` (a :class:`TheoryTrust`).
        depth, gamma, num_actions, terminal_reward: the lookahead's.
    """

    def __init__(self, model, action_values, trust, depth: int, *, gamma: float, num_actions: int,
                 terminal_reward: float):  # fmt: skip
        super().__init__(model, action_values, depth, gamma=gamma, num_actions=num_actions,
                         terminal_reward=terminal_reward)  # fmt: skip
        self.trust = trust

    @torch.no_grad()
    def values(self, observation: torch.Tensor) -> torch.Tensor:
        """``Q_c(s, ·)`` ``[*B, A]`` for ``observation [*B, d]``."""
        lead, d = observation.shape[:-1], observation.shape[-1]
        flat = observation.reshape(-1, d)
        learned = self.action_values(flat)
        trust = self.trust(flat).to(learned.dtype)
        planned = learned.clone()
        gated = (trust > 0).reshape(-1)
        if gated.any():
            planned[gated] = lookahead_action_values(
                self.model, self.action_values, flat[gated], self.depth,
                gamma=self.gamma, num_actions=self.num_actions, terminal_reward=self.terminal_reward,
            ).to(learned.dtype)  # fmt: skip
        return gated_action_values(trust, planned, learned).reshape(*lead, self.num_actions)
