"""Small helpers shared by the TorchRL wrappers."""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey


def require(tensordict: TensorDictBase, key: NestedKey, owner: object) -> torch.Tensor:
    """``tensordict[key]``, or a ``KeyError`` that names the key and who needed it."""
    value = tensordict.get(key, None)
    if value is None:
        raise KeyError(f"{type(owner).__name__} needs {key!r} in the input tensordict")
    return value
