"""The local quadratic Q's memory of solved fits (:class:`~ebnn_rl.instance_q.LocalQuadraticQ`).

A fit at query ``x`` for action ``a`` is ``θ = S t``: ``S = (M⁻¹ Xᵀ diag(r))[: 1 + d]`` depends on
the states and slope weights of the neighbours of ``x`` among ``a``'s instances only, ``t`` on
their targets. Replay re-targets the same stored transitions after every episode and evaluation
revisits the same states from the same starts, while the memory grows by a few instances: so
``S`` is kept per query and action, and reused until one of ``a``'s new instances enters the
neighbourhood or a neighbour's slope weight changes.
"""

from __future__ import annotations

import numpy as np
import torch

_MANY_NEW = 4096  # more new instances than this at once: start afresh rather than test each
_CHUNK = 64  # new instances tested at once against every kept query


class FitCache:
    """Per query (keyed by its bytes) and action: the fit's neighbour positions ``[k]``, its
    operator ``S [1 + d, k + l·d]``, which of the ``k`` values it used, the trust ``w̄``, the
    squared distance of the ``k``-th neighbour (inf where the action had fewer), in the fit's
    metric, and whether it is still valid. At most ``capacity`` queries: when full, the queries
    asked for least recently make room."""

    FIELDS = ("query", "neighbours", "operator", "fitted", "trust", "reach")
    GATHERED = ("neighbours", "operator", "fitted", "trust")  # what a fit's values are made from

    def __init__(self, capacity: int):
        if int(capacity) != capacity or capacity < 0:
            raise ValueError(f"cache_size must be a non-negative integer, got {capacity!r}")
        self.capacity = int(capacity)
        self.clear()

    def clear(self) -> None:
        self.slots: dict[bytes, int] = {}
        self.keys: list[bytes] = []  # the key of each slot
        self.used = np.zeros(0, dtype=np.int64)  # when each slot was last asked for
        self.clock = 0
        self.fields: dict[str, torch.Tensor] = {}
        self.valid: torch.Tensor | None = None  # [slots, A]
        self.memory = None  # (tensor, version) of the memory's fields the slots were checked against

    def __len__(self) -> int:
        return len(self.slots)

    def lookup(self, keys: list[bytes]) -> np.ndarray:
        """Slot of each key, -1 where none; the slots found count as asked for now."""
        slots = np.fromiter((self.slots.get(k, -1) for k in keys), dtype=np.int64, count=len(keys))
        self.clock += 1
        self.used[slots[slots >= 0]] = self.clock
        return slots

    def allocate(self, keys: list[bytes], like: dict[str, torch.Tensor]) -> np.ndarray:
        """Slots for ``keys`` (distinct, none stored, at most ``capacity`` together with the keys
        asked for in this call's :meth:`lookup`), invalid for every action: free slots first, then
        the slots asked for least recently, taken over in place (the slots kept do not move, so a
        full cache costs a new fit one slot's writes, not a copy of every kept fit). ``like`` holds
        each field with the queries first, for its shape and dtype."""
        if not self.fields:  # every row at once, never copied: untouched rows take no memory
            self.fields = {name: f.new_empty(self.capacity, *f.shape[1:]) for name, f in like.items()}
            trust = like["trust"]
            self.valid = torch.zeros(self.capacity, trust.shape[1], dtype=torch.bool, device=trust.device)
            self.used = np.zeros(self.capacity, dtype=np.int64)
        first = len(self)
        free = np.arange(first, min(first + len(keys), self.capacity))
        evicted = len(keys) - len(free)
        if evicted:  # this call's slots were asked for now (lookup): the least recent are older
            taken = np.argpartition(self.used[:first], evicted - 1)[:evicted] if evicted < first else np.arange(first)
            for slot in taken.tolist():
                del self.slots[self.keys[slot]]
            free = np.concatenate([free, np.sort(taken)])
        self.keys.extend([None] * (len(free) - evicted))
        for slot, key in zip(free.tolist(), keys):
            self.keys[slot] = key
            self.slots[key] = slot
        index = torch.from_numpy(free).to(self.valid.device)
        self.valid[index] = False
        self.used[free] = self.clock
        return free

    def store(self, slots, actions: torch.Tensor | None, solved: dict[str, torch.Tensor]) -> None:
        """Writes fits at ``slots`` (``[m]`` or a slice) and marks them valid: of ``actions [m]``
        (``solved``: each field with the pairs first and an action dimension of size 1), or of
        every action (``None``)."""
        for name, value in solved.items():
            if name == "query" or actions is None:
                self.fields[name][slots] = value
            else:
                self.fields[name][slots, actions] = value[:, 0]
        self.valid[slots, slice(None) if actions is None else actions] = True

    def gather(self, slots: torch.Tensor) -> tuple[torch.Tensor, ...]:
        return tuple(self.fields[name].index_select(0, slots) for name in self.GATHERED)

    def added(self, states: torch.Tensor, actions: torch.Tensor, delta) -> None:
        """New instances ``states [m, d]`` of ``actions [m]``: a query's fit for action ``a`` is
        stale where one of ``a``'s new instances is no farther than its ``k``-th neighbour, in the
        fit's metric ``delta(points, queries)`` (a small tolerance covers rounding between the
        tree's distances and these)."""
        if not self.slots or not len(states):
            return
        if len(states) > _MANY_NEW:
            self.clear()
            return
        n = len(self)
        queries, reach = self.fields["query"][:n], self.fields["reach"][:n]
        for a in torch.unique(actions).tolist():
            new = states[actions == a]
            for start in range(0, len(new), _CHUNK):  # [slots, chunk, d] differences at a time
                nearest = delta(new[None, start : start + _CHUNK], queries[:, None]).square().sum(-1).amin(-1)
                self.valid[:n, a] &= nearest > reach[:, a] * (1 + 1e-9) + 1e-12

    def reweighted(self, changed: torch.Tensor, near: int) -> None:
        """``changed [n]`` marks instances whose slope weight changed: fits that have one among
        their ``l = near`` nearest are stale (``w`` enters those fits, the others' only through the
        targets)."""
        if not self.slots or not changed.any():
            return
        n = len(self)
        neighbours = self.fields["neighbours"][:n, :, :near]
        self.valid[:n] &= ~(changed[neighbours.clamp_min(0)] & (neighbours >= 0)).any(-1)
