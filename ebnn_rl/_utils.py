"""Small helpers shared by the TorchRL wrappers (and the recipes' one way of writing a file)."""

from __future__ import annotations

import os
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import IO, TYPE_CHECKING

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


def flatten(tree: dict, prefix: str = "") -> dict:
    """A nested dict as one level with dotted keys: ``{"a": {"b": 1}} -> {"a.b": 1}``."""
    out = {}
    for key, value in tree.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            out.update(flatten(value, f"{name}."))
        else:
            out[name] = value
    return out


def matches(key: str, patterns) -> bool:
    """Whether a dotted ``key`` is one of ``patterns``: a pattern ending in ``.`` matches every key under it."""
    return any(key == p or (p.endswith(".") and key.startswith(p)) for p in patterns)


def require(tensordict: TensorDictBase, key: NestedKey, owner: object) -> torch.Tensor:
    """``tensordict[key]``, or a ``KeyError`` that names the key and who needed it."""
    value = tensordict.get(key, None)
    if value is None:
        raise KeyError(f"{type(owner).__name__} needs {key!r} in the input tensordict")
    return value


@contextmanager
def atomic_write(path: str | os.PathLike, mode: str = "w", **open_kwargs) -> Iterator[IO]:
    """Writes ``path`` whole or not at all: yields a temporary file beside it, and when the block
    ends without error flushes it to disk and renames it to ``path`` (one atomic step). A kill
    or an exception leaves the previous ``path`` untouched and no temporary file behind.

        with atomic_write(run_dir / "metrics.csv", newline="") as f: csv.writer(f).writerows(rows)
        with atomic_write(path, "wb") as f: torch.save(state, f)
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, mode, **open_kwargs) as f:
            yield f
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
