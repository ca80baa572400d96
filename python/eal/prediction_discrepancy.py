"""Spatial consistency: the Prediction Discrepancy of every frame of a collection buffer.

Paper §III-B, docs/design.md §3.

A frame's score is the mean pair discrepancy over its *visited neighbours*: frames at states
one lattice action away. Each unordered neighbour pair is scored once, by the Rust batch
kernel, with the overlap regions of the action that links the two states.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from eal._eal import Lattice, discrepancy_batch
from eal.camera import Camera
from eal.detections import Detections, flatten
from eal.overlap import action_regions

__all__ = ["PAPER_FRAME_WIDTH", "FrameDiscrepancy", "frame_discrepancy", "neighbour_pairs",
           "pairs_discrepancy", "paper_thresholds"]


def neighbour_pairs(lattice: Lattice, states: Sequence[int]) -> tuple[np.ndarray, np.ndarray]:
    """The unordered pairs of frames whose states are one legal action apart.

    Each frame is paired with the latest frame at each neighbouring state (frames at one
    state show the same view). Args: ``states``, the flat lattice state of each frame.

    Returns:
        ``pairs`` int64 ``(P, 2)`` frame indices (first < second in listing order) and
        ``actions`` int64 ``(P,)``, the action leading from the first frame's state to the
        second's.
    """
    latest: dict[int, int] = {}
    for frame, s in enumerate(states):
        latest[int(s)] = frame
    seen: set[tuple[int, int]] = set()
    pairs: list[tuple[int, int]] = []
    actions: list[int] = []
    for frame, s in enumerate(states):
        for action, nxt in lattice.transitions(int(s)):
            other = latest.get(nxt)
            if other is None or other == frame:
                continue
            key = (min(frame, other), max(frame, other))
            if key in seen:
                continue
            seen.add(key)
            pairs.append((frame, other))
            actions.append(action)
    return (np.asarray(pairs, np.int64).reshape(-1, 2), np.asarray(actions, np.int64))


@dataclass(frozen=True)
class FrameDiscrepancy:
    """Scores of a buffer: ``frames`` float64 ``(M,)``, and the ``pairs`` (P, 2) scored with
    their ``values`` int64 (P,)."""

    frames: np.ndarray
    pairs: np.ndarray
    values: np.ndarray


PAPER_FRAME_WIDTH = 640
"""The frame width (px) at which the paper states its thresholds (a 640 x 640 image)."""


def paper_thresholds(width: int, min_size: float = 24.0, border: float = 16.0) -> dict[str, float]:
    """Prediction Discrepancy's ``min_size`` and ``border`` (px, stated by the paper for
    640 px frames) scaled to frames ``width`` px wide, as keyword arguments."""
    scale = width / PAPER_FRAME_WIDTH
    return {"min_size": min_size * scale, "border": border * scale}


def frame_discrepancy(
    lattice: Lattice,
    states: Sequence[int],
    predictions: Sequence[Detections],
    camera: Camera,
    *,
    min_size: float = 24.0,
    border: float = 16.0,
    rotate_deg: float = 45.0,
    pitch_deg: float = 30.0,
    step_m: float = 0.25,
    depth_m: float = 1.5,
) -> FrameDiscrepancy:
    """Per-frame Prediction Discrepancy of a simulator buffer (regions from the actions)."""
    pairs, actions = neighbour_pairs(lattice, states)
    table = {
        a: action_regions(a, camera, rotate_deg=rotate_deg, pitch_deg=pitch_deg,
                          step_m=step_m, depth_m=depth_m)
        for a in range(8)
    }
    keep = np.array([table[int(a)] is not None for a in actions], bool)
    pairs, actions = pairs[keep], actions[keep]
    regions_a = np.array([table[int(a)][0] for a in actions], np.float64).reshape(-1, 4)
    regions_b = np.array([table[int(a)][1] for a in actions], np.float64).reshape(-1, 4)
    return pairs_discrepancy(pairs, regions_a, regions_b, predictions, camera,
                             min_size=min_size, border=border)


def pairs_discrepancy(pairs: np.ndarray, regions_a: np.ndarray, regions_b: np.ndarray,
                      predictions: Sequence[Detections], camera: Camera, *,
                      min_size: float = 24.0, border: float = 16.0) -> FrameDiscrepancy:
    """Per-frame Prediction Discrepancy over given overlapping pairs: int64 ``(P, 2)`` frame
    indices with their float64 ``(P, 4)`` overlap regions in each frame (the real-robot path
    pairs consecutive frames and finds the regions by homography)."""
    pairs = np.asarray(pairs, np.int64).reshape(-1, 2)
    boxes, classes, _, offsets = flatten(predictions)
    values, frames = discrepancy_batch(
        boxes, classes, offsets, pairs, np.asarray(regions_a, np.float64).reshape(-1, 4),
        np.asarray(regions_b, np.float64).reshape(-1, 4), min_size=min_size, border=border,
        frame_size=(float(camera.width), float(camera.height)),
    )
    return FrameDiscrepancy(frames=frames, pairs=pairs, values=values)
