"""Small helpers shared by the TorchRL wrappers (private: what else uses is in ``ebnn_rl.io``)."""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:  # annotations only: the reports import this module without torch
    import torch
    from tensordict import TensorDictBase
    from tensordict.utils import NestedKey


def network_keys(network, observation_key: NestedKey, action_value_key: NestedKey) -> tuple[NestedKey, NestedKey]:
    """Where a value network reads observations and writes action values: its own single input
    key (a plain module wrapped by a loss reads ``"observation"`` whatever the data calls it),
    and the data's action-value key if it writes one, else its own single output key."""
    in_keys, out_keys = list(network.in_keys), list(network.out_keys)
    in_key = in_keys[0] if len(in_keys) == 1 else observation_key
    out_key = action_value_key if action_value_key in out_keys or len(out_keys) != 1 else out_keys[0]
    return in_key, out_key


def require(tensordict: TensorDictBase, key: NestedKey, owner: object) -> torch.Tensor:
    """``tensordict[key]``, or a ``KeyError`` that names the key and who needed it."""
    value = tensordict.get(key, None)
    if value is None:
        raise KeyError(f"{type(owner).__name__} needs {key!r} in the input tensordict")
    return value


def renamed_keys(owner: object, tensor_keys, **kwargs: NestedKey):
    """``tensor_keys`` (an ``_AcceptedKeys`` dataclass) with the keys ``kwargs`` names renamed, as
    ``set_keys`` does on every keyed module; a name it does not accept is a ``KeyError``."""
    import dataclasses

    from tensordict import unravel_key

    fields = {f.name for f in dataclasses.fields(tensor_keys)}
    unknown = set(kwargs) - fields
    if unknown:
        raise KeyError(f"{type(owner).__name__} has no keys {sorted(unknown)}; accepted: {sorted(fields)}")
    return dataclasses.replace(tensor_keys, **{k: unravel_key(v) for k, v in kwargs.items()})
