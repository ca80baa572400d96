"""Tiny YOLO datasets for the detector's tests: every frame a flat colour with one box."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from eal.detector import write_yolo_dataset
from eal.envs.protocol import GroundTruth


def one_box_dataset(root: Path, n: int, cls: int = 0) -> Path:
    """``n`` 32 x 32 frames of classes ``["a", "b"]``, each with one box of class ``cls``,
    their names prefixed by the folder's (so that two datasets listed together never share
    an image name). Returns the ``data.yaml``."""
    frames = [np.full((32, 32, 3), 10 * k % 255, np.uint8) for k in range(n)]
    truths = [GroundTruth(np.array([[2, 2, 20, 20]], np.float32), np.array([cls]))] * n
    return write_yolo_dataset(root, frames, truths, ["a", "b"],
                              names=[f"{root.name}{k:03d}" for k in range(n)])
