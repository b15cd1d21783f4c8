"""Lifelong EBNN: the domain theory refined online from the control episodes.

In the paper the action models are learned once and frozen. Every control episode is also new
training data for them: :class:`TheoryRefinement` refits the theory after each episode,
warm-started and under the same MAP prior, on its original training data plus every real
transition observed so far, and then re-explains what the replay buffer holds, so that the
stored explanations (E1) and LOB* weights (E2, E3) are those of the refined theory before the
next replay; stale explanations would be silent wrong numbers.
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from torchrl.data import TensorDictReplayBuffer
from torchrl.envs import Transform

from ebnn_rl import keys
from ebnn_rl.models import ActionModels

__all__ = ["TheoryRefinement"]

_TRANSITION_KEYS = (keys.OBSERVATION, keys.ACTION, ("next", keys.OBSERVATION), ("next", keys.REWARD))


class TheoryRefinement:
    """Refits ``theory`` in place on ``training_data`` plus the real transitions seen so far.

    Args:
        theory: the :class:`~ebnn_rl.models.ActionModels` being refined (the very object the
            explainer and any planner hold, so they see every refit).
        training_data: the transitions it was trained on (``observation``, one-hot ``action``,
            ``("next", "observation")``, ``("next", "reward")``).
        prior: its MAP weight prior (``ActionModels.fit``'s ``prior``): the same prior, so the
            penalty per example shrinks as the real transitions add up.
        steps, batch_size, lr: Adam steps (cosine schedule) of each refit, transitions per action
            per step, learning rate.
        seed: refit ``i`` draws its batches from ``seed + i``: a resumed run refits the same way.

    A refit continues from the current function: the normalisation is reset from the refit's
    data by ``ActionModels.renormalise``, which changes no prediction, then Adam takes ``steps``.
    """

    def __init__(
        self,
        theory: ActionModels,
        training_data: TensorDictBase,
        *,
        prior,
        steps: int = 100,
        batch_size: int = 256,
        lr: float = 3e-3,
        seed: int = 0,
    ):
        if not isinstance(theory, ActionModels):
            raise TypeError(f"theory must be an ActionModels, got {type(theory).__name__}")
        for name, value in (("steps", steps), ("batch_size", batch_size)):
            if not isinstance(value, int) or value < 1:
                raise ValueError(f"{name} must be a positive integer, got {value!r}")
        if not lr > 0:
            raise ValueError(f"lr must be positive, got {lr!r}")
        self.theory, self.training_data = theory, _transitions(training_data, "training_data")
        self.prior, self.steps, self.batch_size, self.lr, self.seed = prior, steps, batch_size, lr, seed
        self.refits = 0

    def refine(self, real: TensorDictBase) -> None:
        """One refit on the original data plus ``real`` (every real transition so far, ``[N]``)."""
        data = torch.cat([self.training_data, _transitions(real, "real")])
        self.theory.fit(
            data, steps=self.steps, batch_size=self.batch_size, lr=self.lr, prior=self.prior,
            seed=self.seed + self.refits, warm_start=True,
        )  # fmt: skip
        self.refits += 1

    @staticmethod
    @torch.no_grad()
    def reexplain(rb: TensorDictReplayBuffer, explain: Transform) -> None:
        """Recomputes every stored transition's explanation with ``explain`` (the transform the
        buffer applies on write, ``rb.append_transform(explain, invert=True)``: the explainer and
        ``AccuracyWeighting``) and writes it back into the storage in place: episodes stay where
        they are, ids and order untouched."""
        if not len(rb):
            return
        index = torch.arange(len(rb))
        stored = rb.storage.get(index)
        bookkeeping = stored.pop("index", None)  # TorchRL's own entry: not part of the episodes
        stored = explain(stored)
        if bookkeeping is not None:
            stored.set("index", bookkeeping)
        rb.storage.set(index, stored, set_cursor=False)  # overwrite in place: length and write cursor kept

    def state_dict(self) -> dict:
        return {"theory": self.theory.state_dict(), "refits": self.refits}

    def load_state_dict(self, state: dict) -> None:
        self.theory.load_state_dict(state["theory"])
        self.refits = int(state["refits"])


def _transitions(data: TensorDictBase, name: str) -> TensorDictBase:
    missing = [k for k in _TRANSITION_KEYS if k not in data.keys(True)]
    if missing:
        raise KeyError(f"{name} lacks {missing}: refits need observation, action, next observation and reward")
    if data.ndim != 1:
        raise ValueError(f"{name} must be a flat [N] TensorDict of transitions, got batch shape {tuple(data.shape)}")
    return data.select(*_TRANSITION_KEYS)
