"""Frames with their boxes drawn (for figures and previews)."""

from __future__ import annotations

import numpy as np

from eal.envs.protocol import GroundTruth

__all__ = ["draw_boxes"]


def draw_boxes(rgb: np.ndarray, truth: GroundTruth, names: list[str],
               colour: tuple[int, int, int] = (40, 255, 40)) -> np.ndarray:
    """A copy of uint8 ``(H, W, 3)`` RGB ``rgb`` with the boxes and class names drawn."""
    import cv2

    out = np.ascontiguousarray(rgb).copy()
    for box, cls in zip(truth.boxes, truth.classes, strict=True):
        x0, y0, x1, y1 = (int(v) for v in np.rint(box))
        cv2.rectangle(out, (x0, y0), (x1 - 1, y1 - 1), colour, 2)
        cv2.putText(out, names[int(cls)], (x0 + 2, max(14, y0 - 4)), cv2.FONT_HERSHEY_SIMPLEX,
                    0.5, colour, 1, cv2.LINE_AA)
    return out
