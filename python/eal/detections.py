"""Predicted objects of one frame, and their flat layout for the Rust kernels."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from eal.errors import InputError

__all__ = ["Detections", "flatten"]


@dataclass(frozen=True)
class Detections:
    """The detector's output for one frame.

    Attributes:
        boxes: float32 ``(N, 4)`` pixel boxes ``x0, y0, x1, y1``.
        classes: int64 ``(N,)`` class ids.
        scores: float32 ``(N,)`` confidences.
        probs: float32 ``(N, C)`` per-box class-probability vectors, or ``None``.
    """

    boxes: np.ndarray
    classes: np.ndarray
    scores: np.ndarray
    probs: np.ndarray | None = field(default=None)

    def __post_init__(self) -> None:
        boxes = np.asarray(self.boxes, dtype=np.float32).reshape(-1, 4)
        classes = np.asarray(self.classes, dtype=np.int64).reshape(-1)
        scores = np.asarray(self.scores, dtype=np.float32).reshape(-1)
        if not (len(boxes) == len(classes) == len(scores)):
            raise InputError(
                f"detections: {len(boxes)} boxes, {len(classes)} classes, {len(scores)} scores"
            )
        object.__setattr__(self, "boxes", boxes)
        object.__setattr__(self, "classes", classes)
        object.__setattr__(self, "scores", scores)
        if self.probs is not None:
            probs = np.asarray(self.probs, dtype=np.float32)
            if probs.ndim != 2 or len(probs) != len(boxes):
                raise InputError(f"detections: probs of shape {probs.shape} for {len(boxes)} boxes")
            object.__setattr__(self, "probs", probs)

    def __len__(self) -> int:
        return len(self.boxes)

    @classmethod
    def empty(cls, n_classes: int | None = None) -> Detections:
        probs = None if n_classes is None else np.zeros((0, n_classes), np.float32)
        return cls(np.zeros((0, 4)), np.zeros(0), np.zeros(0), probs)


def flatten(frames: Sequence[Detections]) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Concatenates frames for the kernels.

    Returns:
        ``boxes`` float64 ``(N, 4)``, ``classes`` int64 ``(N,)``, ``scores`` float32 ``(N,)``
        and ``offsets`` int64 ``(M + 1,)``: frame ``m`` owns rows ``offsets[m]:offsets[m + 1]``.
    """
    counts = np.array([len(f) for f in frames], dtype=np.int64)
    offsets = np.zeros(len(frames) + 1, dtype=np.int64)
    np.cumsum(counts, out=offsets[1:])
    if len(frames) == 0:
        return np.zeros((0, 4)), np.zeros(0, np.int64), np.zeros(0, np.float32), offsets
    boxes = np.concatenate([f.boxes for f in frames]).astype(np.float64)
    classes = np.concatenate([f.classes for f in frames])
    scores = np.concatenate([f.scores for f in frames])
    return boxes, classes, scores, offsets
