"""Writing files whole, and configs as flat dotted keys: what the library's savers and loggers
use, public for recipes and users (checkpoints, metrics, results)."""

from __future__ import annotations

import os
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import IO

__all__ = ["atomic_write", "flatten", "matches"]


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
