"""What the recipes write as results, written one way: figures (PNG, saved whole) and the guard
that keeps a results folder's files from being replaced without ``overwrite=true``."""

from __future__ import annotations

import os
from pathlib import Path

from ebnn_rl.io import atomic_write


def pyplot():
    """``matplotlib.pyplot`` on the Agg backend: the recipes only ever write PNGs, on machines
    without a display."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save_figure(fig, path: str | os.PathLike) -> Path:
    """``fig`` as a PNG at ``path`` (120 dpi), written whole or not at all, then closed."""
    with atomic_write(path, "wb") as f:
        fig.savefig(f, format="png", dpi=120)
    pyplot().close(fig)
    return Path(path)


def refuse_overwrite(path: str | os.PathLike, overwrite: bool, what: str) -> None:
    """Raises ``FileExistsError`` where ``path`` exists and ``overwrite`` is false: results
    committed or written by a long run are replaced only when asked."""
    path = Path(path)
    if path.exists() and not overwrite:
        raise FileExistsError(
            f"{path.parent} holds {what} already ({path.name}): "
            "pass overwrite=true to replace it, or another results_dir"
        )
