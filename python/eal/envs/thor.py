"""The paper's own simulator: AI2-THOR on a ProcTHOR house (extra ``eal[thor]``).

It needs the AI2-THOR Unity build and a ProcTHOR house file on disk (docs/thor.md). The
mapping from AI2-THOR's answers to eal's lattice and labels is plain functions; the tests
drive :class:`ThorEnv` with a test double of ``ai2thor.controller.Controller`` (the calls and
event fields used here), and start a real controller where AI2-THOR is installed.

Running it where AI2-THOR is installed (``pip install 'eal[thor]'``, then a display or
``controller_kwargs={"platform": CloudRendering}``)::

    from eal.envs.thor import ThorEnv
    env = ThorEnv("procthor-10k/train.jsonl.gz", house_index=7,
                  class_names=["Apple", "Mug", "Book", ...])

Moves follow eal's lattice exactly (the next state is computed on the lattice, then the agent
is teleported there), so every backend shares one transition model: 25 cm cells, 8 yaws of
45 degrees, the horizons -30, 0, 30 and 60 degrees (AI2-THOR's sign: positive looks down).
"""

from __future__ import annotations

import gzip
import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from eal._eal import Lattice
from eal.camera import Camera
from eal.envs.lattice_env import LatticeEnvironment
from eal.envs.protocol import (
    HORIZONS_DEG,
    MIN_LABEL_PIXELS,
    N_YAW,
    GroundTruth,
    min_label_pixels,
)
from eal.errors import EalError, InputError

__all__ = ["ThorEnv", "controller_class", "event_ground_truth",
           "house_lines", "load_house", "load_houses", "parse_house", "pickupable_types",
           "reachable_grid", "start_controller"]

GRID = 0.25


def controller_class():
    """``ai2thor.controller.Controller``, or an :class:`eal.EalError` saying what to install."""
    try:
        from ai2thor.controller import Controller
    except ImportError as err:
        raise EalError("the AI2-THOR backend needs ai2thor and its Unity build: pip install "
                       "'eal[thor]' (the build downloads on first start; docs/thor.md)") from err
    return Controller


def start_controller(Controller, **kwargs: Any):
    """``Controller(**kwargs)``, or an :class:`eal.EalError` saying why AI2-THOR did not start
    and what to do (its Unity build downloads on the first start, which needs the internet; a
    machine without a display needs ``CloudRendering``)."""
    try:
        return Controller(**kwargs)
    except (ImportError, KeyboardInterrupt):
        raise
    except Exception as err:
        raise EalError(
            f"thor: AI2-THOR did not start ({type(err).__name__}: {err}). Its Unity build "
            f"downloads on the first start (that needs the internet); or point "
            f"EAL_THOR_EXECUTABLE at a local build. Without a display, set "
            f"EAL_THOR_PLATFORM=CloudRendering (Vulkan). See docs/thor.md.") from err


MAX_HOUSE_LINE = 64 << 20
"""The longest house line read (ProcTHOR's are about 100 kB): a longer one is refused rather
than read whole into memory."""


def house_lines(path: str | Path):
    """``(index, line)`` of a ``.jsonl.gz`` or ``.jsonl`` house file, streamed, each line at
    most :data:`MAX_HOUSE_LINE` characters (else an :class:`eal.InputError` naming it)."""
    opener = gzip.open if str(path).endswith(".gz") else open
    try:
        with opener(path, "rt") as fh:
            index = 0
            while True:
                line = fh.readline(MAX_HOUSE_LINE + 1)
                if not line:
                    return
                if len(line) > MAX_HOUSE_LINE:
                    raise InputError(f"thor: line {index} of {str(path)!r} is longer than "
                                     f"{MAX_HOUSE_LINE} characters (not a house)")
                yield index, line
                index += 1
    except (OSError, EOFError, UnicodeDecodeError) as err:
        raise InputError(f"thor: {str(path)!r} is not a readable house file: {err}") from err


def parse_house(text: str, index: int, path: str | Path) -> dict[str, Any]:
    """The house JSON on line ``index`` of ``path``, its ``rooms``, ``objects`` and their
    ``children`` checked to be lists, or an :class:`eal.InputError`."""
    where = f"thor: line {index} of {str(path)!r}"
    try:
        house = json.loads(text)
    except json.JSONDecodeError as err:
        raise InputError(f"{where} is not JSON") from err
    except RecursionError:
        raise InputError(f"{where} is nested too deeply to be a house") from None
    if not isinstance(house, dict):
        raise InputError(f"{where} is not a house")
    for key in ("rooms", "objects"):
        if not isinstance(house.get(key) or [], list):
            raise InputError(f"{where}: {key} is not a list")
    todo = list(house.get("objects") or [])
    while todo:
        obj = todo.pop()
        if isinstance(obj, dict):
            children = obj.get("children") or []
            if not isinstance(children, list):
                raise InputError(f"{where}: an object's children are not a list")
            todo += children
    return house


def load_houses(path: str | Path, indices: Sequence[int]) -> dict[int, dict[str, Any]]:
    """Houses ``indices`` of a local ProcTHOR ``.jsonl.gz`` (or ``.jsonl``) file, read in one
    pass, keyed by index."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"thor: house file {str(path)!r} does not exist")
    wanted = set(int(k) for k in indices)
    if any(k < 0 for k in wanted):
        raise InputError(f"thor: house indices must be >= 0, got {min(wanted)}")
    found: dict[int, dict[str, Any]] = {}
    for k, line in house_lines(path):
        if k in wanted:
            found[k] = parse_house(line, k, path)
            if len(found) == len(wanted):
                break
    if len(found) < len(wanted):
        raise InputError(f"thor: {str(path)!r} has fewer than {max(wanted) + 1} houses")
    return found


def pickupable_types(objects: Sequence[Mapping[str, Any]]) -> set[str]:
    """The ``objectType`` of every pickupable object in an event's ``metadata["objects"]``."""
    return {str(o["objectType"]) for o in objects if o.get("pickupable", False)}


def load_house(path: str | Path, index: int) -> dict[str, Any]:
    """House ``index`` of a local ProcTHOR ``.jsonl.gz`` (or ``.jsonl``) file."""
    if index < 0:
        raise InputError(f"thor: house_index must be >= 0, got {index}")
    return load_houses(path, [index])[index]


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
    min_pixels: int = MIN_LABEL_PIXELS,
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


class ThorEnv(LatticeEnvironment):
    """An AI2-THOR ProcTHOR house as an :class:`eal.envs.Environment`.

    Args:
        house_file, house_index: the house (a line of a local ProcTHOR file).
        class_names: the labelled classes (pickupable ``objectType`` names), in label-id order.
        image_size: the frames' side in pixels (paper: 640).
        min_pixels: smallest labelled object (default: 24 x 24 at 640 px, scaled by area).
        controller_kwargs: more arguments for ``Controller`` (``platform``, ``gpu_device``,
            ``local_executable_path``, ...).
        house: the house's JSON when already read (``house_file`` then only names it).
    """

    def __init__(self, house_file: str | Path, house_index: int, *, class_names: Sequence[str],
                 image_size: int = 640, min_pixels: int | None = None,
                 controller_kwargs: Mapping[str, Any] | None = None,
                 house: Mapping[str, Any] | None = None) -> None:
        Controller = controller_class()
        house = dict(house) if house is not None else load_house(house_file, house_index)
        self._class_names = list(class_names)
        self._camera = Camera(image_size, image_size, 90.0, 90.0)
        self.min_pixels = min_label_pixels(int(image_size)) if min_pixels is None \
            else int(min_pixels)
        self._controller = start_controller(
            Controller, scene=house, gridSize=GRID, rotateStepDegrees=360 // N_YAW,
            width=image_size, height=image_size, fieldOfView=90, renderInstanceSegmentation=True,
            snapToGrid=True,
            **dict(controller_kwargs or {}))
        try:
            event = self._controller.step(action="GetReachablePositions")
            mask, self._origin = reachable_grid(event.metadata["actionReturn"] or [])
        except Exception:
            self._controller.stop()
            raise
        self._lattice = Lattice(mask, N_YAW, len(HORIZONS_DEG))
        self._y = float(event.metadata["agent"]["position"]["y"])
        self._state = int(self._lattice.reachable_states()[0])
        self._event = event
        self._frame = np.asarray(event.frame, np.uint8) if event.frame is not None else None
        self._present = pickupable_types(event.metadata.get("objects", []))
        self._rng = np.random.default_rng(0)
        self._closed = False

    @property
    def class_names(self) -> list[str]:
        return list(self._class_names)

    def object_classes(self) -> np.ndarray:
        """int64: the label ids of the listed classes present in the house (pickupable)."""
        return np.asarray([k for k, name in enumerate(self._class_names)
                           if name in self._present], np.int64)

    def pose(self, state: int) -> dict[str, Any]:
        """The ``Teleport`` arguments of a lattice state."""
        i, j, yaw, pitch = self._lattice.state(state)
        return {"position": {"x": self._origin[0] + j * GRID, "y": self._y,
                             "z": self._origin[1] + i * GRID},
                "rotation": {"x": 0.0, "y": 360.0 * yaw / N_YAW, "z": 0.0},
                "horizon": HORIZONS_DEG[pitch], "standing": True}

    def _show(self, state: int) -> np.ndarray:
        event = self._controller.step(action="Teleport", **self.pose(state))
        if not event.metadata.get("lastActionSuccess", True):
            raise EalError(f"thor: Teleport to {self._lattice.state(state)} failed: "
                           f"{event.metadata.get('errorMessage')}")
        self._event = event
        return np.asarray(event.frame, np.uint8)

    def ground_truth(self) -> GroundTruth:
        e = self._event
        return event_ground_truth(e.instance_detections2D, e.metadata["objects"],
                                  self._class_names, masks=e.instance_masks,
                                  min_pixels=self.min_pixels)

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            self._controller.stop()
