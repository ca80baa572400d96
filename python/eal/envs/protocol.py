"""The environment protocol every backend implements (MuJoCo houses, AI2-THOR, replay).

Gymnasium-style: ``reset(seed)`` and ``step(action)`` return an :class:`Observation` (the RGB
frame and the lattice state). ``ground_truth()`` serves the oracle and the evaluation only:
agents never see it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np

from eal._eal import Lattice
from eal.camera import Camera

__all__ = ["HORIZONS_DEG", "MIN_LABEL_PIXELS", "N_YAW", "Environment", "GroundTruth",
           "Observation", "StepResult", "as_rgb", "min_label_pixels", "random_reachable_state"]

N_YAW = 8
"""Yaw headings of the state lattice every simulator walks: 45 degrees apart (paper §III)."""

HORIZONS_DEG = (-30.0, 0.0, 30.0, 60.0)
"""Camera pitch of each lattice pitch index, degrees below the horizon (AI2-THOR's sign): the
paper's 30-degree pitch steps, the same in every simulator backend."""

MIN_LABEL_PIXELS = 24 * 24
"""At 640 x 640, objects covering fewer pixels than a 24 x 24 square are not labelled (paper
§IV-A)."""


def min_label_pixels(image_size: int) -> int:
    """The smallest labelled object, in pixels, of ``image_size`` px frames: the paper's
    24 x 24 at 640 px, scaled with the frame's area (every simulator backend's filter)."""
    return round(MIN_LABEL_PIXELS * (image_size / 640) ** 2)


@dataclass(frozen=True)
class Observation:
    """One frame: ``rgb`` uint8 ``(H, W, 3)`` and the flat lattice ``state`` it was seen from."""

    rgb: np.ndarray
    state: int


def as_rgb(frame: object, where: str) -> np.ndarray:
    """``frame`` as a uint8 ``(H, W, 3)`` RGB array, or an :class:`eal.InputError` naming
    ``where`` and what arrived."""
    from eal.errors import InputError

    rgb = np.asarray(frame)
    if rgb.dtype != np.uint8 or rgb.ndim != 3 or rgb.shape[2] != 3:
        raise InputError(f"{where}: expected uint8 (H, W, 3) frames, got {rgb.dtype} "
                         f"{rgb.shape}")
    return rgb


@dataclass(frozen=True)
class StepResult:
    """The outcome of one action; ``info["legal"]`` is False when the action was refused."""

    observation: Observation
    info: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class GroundTruth:
    """The labelled objects of a frame: ``boxes`` float32 ``(N, 4)`` pixels ``x0, y0, x1, y1``
    and ``classes`` int64 ``(N,)`` indices into the environment's ``class_names``."""

    boxes: np.ndarray
    classes: np.ndarray

    def __len__(self) -> int:
        return len(self.classes)


@runtime_checkable
class Environment(Protocol):
    """What the round loop needs of a backend."""

    @property
    def lattice(self) -> Lattice: ...

    @property
    def camera(self) -> Camera: ...

    @property
    def class_names(self) -> list[str]: ...

    @property
    def state(self) -> int: ...

    def reset(self, seed: int | None = None) -> Observation: ...

    def step(self, action: int) -> StepResult: ...

    def teleport(self, state: int | tuple[int, int, int, int]) -> Observation: ...

    def ground_truth(self) -> GroundTruth: ...

    def close(self) -> None: ...


def random_reachable_state(lattice: Lattice, rng: np.random.Generator) -> int:
    """A flat state drawn uniformly from the reachable ones (the backends' ``reset``)."""
    states = lattice.reachable_states()
    return int(states[int(rng.integers(len(states)))])
