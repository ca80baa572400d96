"""Progress bars for batched work over frames (the buffer's refresh, the selection's
encoding): one rule for when a bar is worth showing."""

from __future__ import annotations

from collections.abc import Iterable

__all__ = ["batch_starts"]

FEW_BATCHES = 4
"""Up to this many batches finish too soon for a bar to tell anything."""


def batch_starts(count: int, batch: int, verb: str) -> Iterable[int]:
    """The first index of each ``batch``-sized slice of ``count`` frames, in order; with more
    than :data:`FEW_BATCHES` slices, behind a transient bar "``verb`` ``count`` frames" on
    stderr (cleared when done, refreshed at most once a second)."""
    starts = range(0, count, batch)
    if len(starts) <= FEW_BATCHES:
        return starts
    from tqdm.auto import tqdm

    return tqdm(starts, desc=f"{verb} {count} frames", leave=False, mininterval=1.0,
                unit="batch")
