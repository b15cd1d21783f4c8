"""The local quadratic fits of a few queries at once (acting on one observation), in numpy.

:class:`~ebnn_rl.instance_q.LocalQuadraticQ` solves its fits as batched torch operations, each of
which costs some microseconds whatever its size, and keeps them for reuse: about 300 such calls
made one observation's five values cost 1.5-2 ms. Here are the same equations (E7: the weighted
least squares of ``LocalQuadraticQ._solve``, solved for ``θ`` directly rather than as an operator,
and bounded as ``LocalQuadraticQ._bound``) in some 35 numpy calls on the constants' kept numpy
views (``LocalQuadraticQ._host``); for a memory of at most :data:`BRUTE_FORCE` instances per
action the neighbours come from one pass over every distance instead of five KD-tree look-ups
(and the KD-tree coordinates are not made). Values and gradients agree with the torch path to
rounding (tested); ``bench_learners.py`` times both.
"""

from __future__ import annotations

import numpy as np
import torch

BRUTE_FORCE = 1024  # instances per action up to which every distance at once beats the KD-trees
SMALL_BATCH = 16  # queries up to which these fits beat the batched torch ones (bench_learners.py)


def small_fits(q, query: torch.Tensor) -> tuple[np.ndarray, np.ndarray]:
    """``(Q [N, A], ∂Q/∂x [N, A, d])`` of ``q`` (a non-empty ``LocalQuadraticQ`` on the CPU) at
    ``query [N, d]`` (in the memory's dtype), in float64; refuses NaN or inf queries. The KD-tree
    coordinates are made only where the memory is too large for brute force."""
    x = query.double().numpy()
    if not np.isfinite(x).all():
        raise ValueError("observation has NaN or inf entries")
    host, groups = q._host(), q._groups()
    if groups is None:
        neighbours = q._neighbours(q._search_coordinates(query)).numpy()
        states = q._packed().numpy()[np.maximum(neighbours, 0), : q.obs_dim]
        delta = _delta(host, states, x)
        distance = np.einsum("...i,...i->...", delta, delta)
    else:
        neighbours, delta, distance = _nearest(host, q.inductive_neighbours, *groups, x)
    return _fit(q, host, neighbours, delta, distance)


def _delta(host: dict, states: np.ndarray, query: np.ndarray) -> np.ndarray:
    """``δ = wrap(x_i − x) / σ`` for ``states [N, A, m, d]`` around ``query [N, d]``."""
    delta = states - query[:, None, None, :]
    delta -= host["_period"] * np.round(delta * host["_inv_period"])
    delta *= host["_inv_scale"]
    return delta


def _nearest(host: dict, k: int, positions: np.ndarray, states: np.ndarray, query: np.ndarray):
    """The ``k`` nearest of each action's instances (``positions [A, m]``, -1 padding; their
    ``states [A, m, d]``) by every distance: memory positions ``[N, A, k]`` nearest first (-1 past
    an action's instances), their ``δ [N, A, k, d]`` and ``‖δ‖² [N, A, k]``."""
    (n, d), (A, m) = query.shape, positions.shape
    delta = _delta(host, states[None], query)  # [N, A, m, d]
    distance = np.einsum("...i,...i->...", delta, delta)
    distance[:, positions < 0] = np.inf
    kk = min(k, m)
    part = np.argpartition(distance, kk - 1, axis=-1)[..., :kk] if kk < m else np.broadcast_to(np.arange(m), (n, A, m))
    # the rows of every (query, action) pair, flat, so each gather is one fancy index
    rows = np.arange(n * A)[:, None] * m
    chosen = (rows + part.reshape(n * A, kk)).reshape(-1)
    near = distance.reshape(-1)[chosen].reshape(n * A, kk)
    order = rows + np.take_along_axis(part.reshape(n * A, kk), np.argsort(near, axis=-1, kind="stable"), -1)
    order = order.reshape(-1)
    found = positions.reshape(-1)[order % (A * m)].reshape(n, A, kk)
    delta, distance = delta.reshape(-1, d)[order].reshape(n, A, kk, d), distance.reshape(-1)[order].reshape(n, A, kk)
    if kk < k:  # fewer instances than k: the rest are missing
        found = np.concatenate([found, np.full((n, A, k - kk), -1)], axis=-1)
        delta = np.concatenate([delta, np.zeros((n, A, k - kk, d))], axis=-2)
        distance = np.concatenate([distance, np.full((n, A, k - kk), np.inf)], axis=-1)
    return found, delta, distance


def _fit(q, host: dict, neighbours, delta, distance):
    """``LocalQuadraticQ._solve`` and ``_combine`` for ``neighbours [N, A, k]`` at ``δ``, ``‖δ‖²``."""
    d, near, P = q.obs_dim, q.neighbours, q._value_map.shape[-1]
    n, A, k = neighbours.shape
    valid = neighbours >= 0
    rows = q._packed().numpy()[np.maximum(neighbours, 0)]  # [N, A, k, 2d + 2]
    y, slopes, weights = rows[..., d], rows[..., :near, d + 1 : 2 * d + 1], rows[..., :near, 2 * d + 1]
    kernel = valid / (distance + q.epsilon)  # κ_i, inf distances (missing) give 0
    kernel /= np.maximum(kernel.sum(-1, keepdims=True), 1e-30)
    w = np.clip(weights, 0, 1) * valid[..., :near]
    trust = np.clip(w.sum(-1, keepdims=True) / np.maximum(valid[..., :near].sum(-1, keepdims=True), 1), 0, 1)
    value_w = np.concatenate([kernel[..., :near], kernel[..., near:] * (1 - trust)], axis=-1)
    r = np.concatenate([value_w, np.repeat(w * kernel[..., :near], d, axis=-1)], axis=-1)  # [N, A, R]
    outer = (delta[..., :, None] * delta[..., None, :]).reshape(n, A, k, d * d)
    phi = np.concatenate([np.ones((n, A, k, 1)), delta, outer], axis=-1) @ host["_value_map"]
    D = (delta[..., :near, :] @ host["_slope_map"] + host["_slope_base"]).reshape(n, A, near * d, P)
    t = np.concatenate([y, (slopes * host["_scale64"]).reshape(n, A, near * d)], axis=-1)
    Xt = np.concatenate([np.concatenate([phi, D], axis=-2), t[..., None]], axis=-1)  # [X | t]: [N, A, R, P + 1]
    G = np.swapaxes(Xt[..., :P] * r[..., None], -1, -2) @ Xt  # [Xᵀ r X | Xᵀ r t]
    M = G[..., :P]
    M[..., np.arange(P), np.arange(P)] += host["_ridge"]
    theta = np.linalg.solve(M, G[..., P:])[..., : 1 + d, 0]
    value, grad = theta[..., 0], theta[..., 1:]
    if q.bounded:
        value, grad = _bound(value, grad, y, value_w > 0, trust[..., 0])
    return value, grad * host["_inv_scale"]


def _bound(value, grad, y, fitted, trust):
    """``LocalQuadraticQ._bound`` in numpy."""
    low, high = np.where(fitted, y, np.inf).min(-1), np.where(fitted, y, -np.inf).max(-1)
    any_fitted = fitted.any(-1)
    inside = (value >= low) & (value <= high)
    clamped = np.where(any_fitted, np.minimum(np.maximum(value, low), high), value)
    keep = trust + (1 - trust) * (inside | ~any_fitted)
    return trust * value + (1 - trust) * clamped, grad * keep[..., None]
