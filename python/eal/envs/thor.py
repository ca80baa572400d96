"""The paper's own backend: AI2-THOR on a ProcTHOR house (extra ``eal[thor]``).

It needs the AI2-THOR Unity build and ProcTHOR house files on disk, which the development
machines cannot download; the mapping from AI2-THOR's answers to eal's lattice and labels is
plain functions tested with hand-made fixtures (``tests/test_envs.py``).

Running it where AI2-THOR is installed (``pip install 'eal[thor]'``, then a display or
``platform=CloudRendering``)::

    from eal.envs.thor import ThorEnv
    env = ThorEnv("procthor-10k/train.jsonl.gz", house_index=7,
                  class_names=["Apple", "Mug", "Book", ...])

Moves follow eal's lattice exactly (the next state is computed on the lattice, then the agent
is teleported there), so every backend shares one transition model.
"""

from __future__ import annotations

import gzip
import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from eal._eal import Lattice
from eal.envs.protocol import GroundTruth, Observation, StepResult, random_reachable_state
from eal.errors import EalError, InputError
from eal.overlap import Camera

__all__ = ["THOR_HORIZONS", "ThorEnv", "event_ground_truth", "load_house", "reachable_grid"]

THOR_HORIZONS = (-30.0, 0.0, 30.0, 60.0)
GRID = 0.25


def load_house(path: str | Path, index: int) -> dict[str, Any]:
    """House ``index`` of a local ProcTHOR ``.jsonl.gz`` (or ``.jsonl``) file."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"thor: house file {str(path)!r} does not exist")
    if index < 0:
        raise InputError(f"thor: house_index must be >= 0, got {index}")
    opener = gzip.open if path.suffix == ".gz" else open
    with opener(path, "rt") as fh:
        for k, line in enumerate(fh):
            if k == index:
                try:
                    return json.loads(line)
                except json.JSONDecodeError as err:
                    raise InputError(f"thor: line {index} of {str(path)!r} is not JSON") from err
    raise InputError(f"thor: {str(path)!r} has fewer than {index + 1} houses")


def reachable_grid(positions: Sequence[Mapping[str, float]], grid: float = GRID
                   ) -> tuple[np.ndarray, tuple[float, float]]:
    """``GetReachablePositions`` as a lattice mask.

    Returns:
        bool ``(H, W)`` with row ``i`` along +z and column ``j`` along +x, and the world
        ``(x, z)`` of cell ``(0, 0)``.
    """
    if not positions:
        raise InputError("thor: the scene has no reachable position")
    xs = np.array([p["x"] for p in positions], float)
    zs = np.array([p["z"] for p in positions], float)
    x0, z0 = xs.min(), zs.min()
    j = np.rint((xs - x0) / grid).astype(int)
    i = np.rint((zs - z0) / grid).astype(int)
    mask = np.zeros((i.max() + 1, j.max() + 1), bool)
    mask[i, j] = True
    return mask, (float(x0), float(z0))


def event_ground_truth(
    detections: Mapping[str, Sequence[float]] | None,
    objects: Sequence[Mapping[str, Any]],
    class_names: Sequence[str],
    *,
    masks: Mapping[str, np.ndarray] | None = None,
    min_pixels: int = 24 * 24,
) -> GroundTruth:
    """Labels of an AI2-THOR frame: ``instance_detections2D`` joined with the objects'
    ``objectType``, keeping pickupable objects of the listed classes that cover at least
    ``min_pixels`` (mask pixels when masks are given, else box area)."""
    index = {name: k for k, name in enumerate(class_names)}
    meta = {o["objectId"]: o for o in objects}
    boxes, classes = [], []
    for object_id, box in (detections or {}).items():
        info = meta.get(object_id)
        if info is None or not info.get("pickupable", False):
            continue
        cls = index.get(info.get("objectType"))
        if cls is None:
            continue
        x0, y0, x1, y1 = (float(v) for v in box)
        area = float(np.count_nonzero(masks[object_id])) if masks and object_id in masks \
            else (x1 - x0) * (y1 - y0)
        if area < min_pixels:
            continue
        boxes.append((x0, y0, x1, y1))
        classes.append(cls)
    return GroundTruth(np.asarray(boxes, np.float32).reshape(-1, 4),
                       np.asarray(classes, np.int64))


class ThorEnv:
    """An AI2-THOR ProcTHOR house as an :class:`eal.envs.Environment`."""

    def __init__(self, house_file: str | Path, house_index: int, *, class_names: Sequence[str],
                 image_size: int = 640, controller_kwargs: Mapping[str, Any] | None = None
                 ) -> None:
        try:
            from ai2thor.controller import Controller
        except ImportError as err:
            raise EalError("the AI2-THOR backend needs ai2thor: pip install 'eal[thor]'") from err
        house = load_house(house_file, house_index)
        self._class_names = list(class_names)
        self._camera = Camera(image_size, image_size, 90.0, 90.0)
        self._controller = Controller(
            scene=house, gridSize=GRID, rotateStepDegrees=45, width=image_size,
            height=image_size, fieldOfView=90, renderInstanceSegmentation=True, snapToGrid=True,
            **dict(controller_kwargs or {}))
        event = self._controller.step(action="GetReachablePositions")
        mask, self._origin = reachable_grid(event.metadata["actionReturn"])
        self._lattice = Lattice(mask, 8, len(THOR_HORIZONS))
        self._y = float(event.metadata["agent"]["position"]["y"])
        self._state = int(self._lattice.reachable_states()[0])
        self._event = event
        self._rng = np.random.default_rng(0)

    @property
    def lattice(self) -> Lattice:
        return self._lattice

    @property
    def camera(self) -> Camera:
        return self._camera

    @property
    def class_names(self) -> list[str]:
        return list(self._class_names)

    @property
    def state(self) -> int:
        return self._state

    def pose(self, state: int) -> dict[str, Any]:
        """The ``Teleport`` arguments of a lattice state."""
        i, j, yaw, pitch = self._lattice.state(state)
        return {"position": {"x": self._origin[0] + j * GRID, "y": self._y,
                             "z": self._origin[1] + i * GRID},
                "rotation": {"x": 0.0, "y": 45.0 * yaw, "z": 0.0},
                "horizon": THOR_HORIZONS[pitch], "standing": True}

    def teleport(self, state: int | tuple[int, int, int, int]) -> Observation:
        index = self._lattice.index(state)
        if not self._lattice.is_reachable(index):
            raise InputError(f"teleport: state {self._lattice.state(index)} is not reachable")
        event = self._controller.step(action="Teleport", **self.pose(index))
        if not event.metadata.get("lastActionSuccess", True):
            raise EalError(f"thor: Teleport to {self._lattice.state(index)} failed: "
                           f"{event.metadata.get('errorMessage')}")
        self._event, self._state = event, index
        return Observation(np.asarray(event.frame, np.uint8), index)

    def reset(self, seed: int | None = None) -> Observation:
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        return self.teleport(random_reachable_state(self._lattice, self._rng))

    def step(self, action: int) -> StepResult:
        nxt = self._lattice.step(self._state, int(action))
        legal = nxt != self._state
        obs = self.teleport(nxt) if legal else Observation(np.asarray(self._event.frame),
                                                            self._state)
        return StepResult(obs, {"legal": legal, "action": int(action)})

    def ground_truth(self) -> GroundTruth:
        e = self._event
        return event_ground_truth(e.instance_detections2D, e.metadata["objects"],
                                  self._class_names, masks=e.instance_masks)

    def close(self) -> None:
        self._controller.stop()
