"""The recipes' CPU threads: torch's intra-op threads set from the config's ``threads``."""

from __future__ import annotations

import torch


def use_threads(threads: int | None) -> int:
    """Sets torch's intra-op threads to ``threads`` (``null``: torch's own choice, one per core)
    and returns the number in force. The recipes default to 1: their networks are small (64 x 64,
    batches of a few hundred), where a second thread costs more in handing work over than it
    saves, and much more on a busy machine (``tests/benchmarks/bench_threads.py`` measures 1
    against 2 threads side by side, quiet and beside a busy process; docs/benchmarks.md). One
    thread is also the studies' setting: torch's reductions split over more threads round
    apart, so a run's numbers can depend on its threads (a resume refuses another number)."""
    if threads is not None:
        torch.set_num_threads(threads)
    return torch.get_num_threads()
