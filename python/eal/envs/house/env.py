"""The embedded house simulator: a procedural house rendered offscreen by MuJoCo.

The agent stands on the 25 cm lattice of :mod:`eal.envs.house.generator`, turns in 45° steps
and looks from 30° up to 60° down in 30° steps (AI2-THOR horizons -30, 0, 30, 60) with a 90°
field of view. Rendering uses ``MUJOCO_GL`` (``egl`` by default, ``osmesa`` as the fallback).
Ground truth comes from MuJoCo's segmentation pass, so it is occlusion-aware; it only runs
when :meth:`HouseEnv.ground_truth` is called.
"""

from __future__ import annotations

import math
import os

import numpy as np

from eal._compat import hide_triton_without_gpu
from eal._eal import Lattice
from eal.camera import Camera
from eal.envs.house.generator import CLASS_NAMES, GRID, House, generate_house
from eal.envs.house.mjcf import house_xml
from eal.envs.lattice_env import LatticeEnvironment
from eal.envs.protocol import (
    HORIZONS_DEG,
    N_YAW,
    GroundTruth,
    min_label_pixels,
)
from eal.errors import EalError, InputError

__all__ = ["HORIZONS_DEG", "HouseEnv", "house_lattice"]



def house_lattice(house: House) -> Lattice:
    """The state lattice of a generated house (its reachable cells, 8 yaws, the pitches of
    :data:`HORIZONS_DEG`), as :class:`HouseEnv` walks it; no renderer needed."""
    return Lattice(house.reachable, N_YAW, len(HORIZONS_DEG))


def _default_gl() -> str:
    """``egl`` when an EGL library is installed, else ``osmesa`` when OSMesa is."""
    from ctypes.util import find_library

    if find_library("EGL") is None and find_library("OSMesa") is not None:
        return "osmesa"
    return "egl"


def _import_mujoco():
    if "MUJOCO_GL" not in os.environ:
        os.environ["MUJOCO_GL"] = _default_gl()
    hide_triton_without_gpu()  # before any GL library loads: see eal._compat
    try:
        import mujoco
    except ImportError as err:  # pragma: no cover - depends on the install
        raise EalError("the house simulator needs MuJoCo: pip install 'eal[sim]'") from err
    return mujoco


class HouseEnv(LatticeEnvironment):
    """One procedural house as an :class:`eal.envs.Environment`.

    Args:
        house_seed: which house (see :func:`eal.envs.house.generate_house`).
        image_size: frame side in pixels (square frames; 640 in the paper).
        camera_height: camera height above the floor in metres.
        labelled_classes: the catalogue class ids that are labelled, in the order that defines
            the detector's class ids (default: the whole catalogue; the benchmark suite passes
            :func:`eal.envs.suite.suite_classes`). Objects of other classes stay in the scene,
            unlabelled, as ProcTHOR's filtered classes do.
        min_pixels: smallest labelled object, in pixels (default: 24 x 24 at 640 x 640,
            scaled with the image area).
    """

    def __init__(self, house_seed: int, *, image_size: int = 640, camera_height: float = 1.2,
                 labelled_classes: list[int] | tuple[int, ...] | None = None,
                 min_pixels: int | None = None) -> None:
        if isinstance(house_seed, bool) or not isinstance(house_seed, int | np.integer) \
                or house_seed < 0:
            raise InputError(f"house_seed: expected a non-negative int, got {house_seed!r}")
        if not isinstance(image_size, int | np.integer) or not 16 <= image_size <= 4096:
            raise InputError(f"image_size: expected an int in 16..4096, got {image_size!r}")
        if not 0.2 <= camera_height <= 2.4:
            raise InputError(f"camera_height: expected 0.2..2.4 m, got {camera_height}")
        self.house: House = generate_house(int(house_seed))
        labelled = list(range(len(CLASS_NAMES))) if labelled_classes is None \
            else [int(c) for c in labelled_classes]
        if not labelled or len(set(labelled)) != len(labelled) or \
                not all(0 <= c < len(CLASS_NAMES) for c in labelled):
            raise InputError(f"labelled_classes: expected distinct catalogue ids 0.."
                             f"{len(CLASS_NAMES) - 1}, got {labelled_classes!r}")
        self._labelled = labelled
        # catalogue id -> label id (-1: not labelled)
        self._label_of = -np.ones(len(CLASS_NAMES), np.int64)
        self._label_of[labelled] = np.arange(len(labelled))
        self.camera_height = float(camera_height)
        self.min_pixels = min_label_pixels(int(image_size)) if min_pixels is None \
            else int(min_pixels)
        self._camera = Camera(int(image_size), int(image_size), 90.0, 90.0)
        self._lattice = house_lattice(self.house)
        mujoco = _import_mujoco()
        self._mj = mujoco
        xml = house_xml(self.house, self._camera.width, self._camera.height, 90.0)
        try:
            self._model = mujoco.MjModel.from_xml_string(xml)
        except ValueError as err:  # a generator bug, never user input: say so plainly
            raise EalError(f"house {house_seed}: MuJoCo rejected the scene: {err}") from err
        self._data = mujoco.MjData(self._model)
        mujoco.mj_forward(self._model, self._data)
        self._cam_id = mujoco.mj_name2id(self._model, mujoco.mjtObj.mjOBJ_CAMERA, "agent")
        self._renderer = mujoco.Renderer(self._model, self._camera.height, self._camera.width)
        # geom id -> object index (or -1 for walls, floors, furniture).
        body_to_obj = -np.ones(self._model.nbody, np.int64)
        for k in range(len(self.house.objects)):
            body_to_obj[mujoco.mj_name2id(self._model, mujoco.mjtObj.mjOBJ_BODY, f"obj{k}")] = k
        self._geom_to_obj = body_to_obj[self._model.geom_bodyid]
        self._object_class = self._label_of[
            np.array([o.class_id for o in self.house.objects], np.int64)]
        self._state = int(self._lattice.reachable_states()[0])
        self._frame: np.ndarray | None = None
        self._rng = np.random.default_rng(house_seed)

    # ------------------------------------------------------------------ the protocol

    @property
    def class_names(self) -> list[str]:
        """The labelled classes; ground-truth class ids index this list."""
        return [CLASS_NAMES[c] for c in self._labelled]

    def _show(self, state: int) -> np.ndarray:
        return self._render_rgb(self.pose(state))

    def ground_truth(self) -> GroundTruth:
        """The labelled objects of the current frame (segmentation pass; occlusion-aware)."""
        self._place_camera()
        return self._boxes_from_segmentation(self._render_segmentation())

    def _render_segmentation(self) -> np.ndarray:
        """The segmentation pass from the placed camera: geom ids and object types."""
        self._renderer.enable_segmentation_rendering()
        try:
            self._renderer.update_scene(self._data, camera=self._cam_id)
            return self._renderer.render()
        finally:
            self._renderer.disable_segmentation_rendering()

    def close(self) -> None:
        renderer, self._renderer = getattr(self, "_renderer", None), None
        if renderer is not None:
            renderer.close()

    def __del__(self) -> None:
        try:
            self.close()
        except Exception:  # interpreter shutdown: nothing left to free
            pass

    # ------------------------------------------------------------------ geometry

    def pose(self, state: int | None = None) -> tuple[float, float, float, float]:
        """``(x, y, heading_deg, horizon_deg)`` of a state: metres, clockwise from +y (the +i
        direction), degrees below the horizon."""
        i, j, yaw, pitch = self._lattice.state(self._state if state is None else state)
        return ((j + 0.5) * GRID, (i + 0.5) * GRID, 360.0 * yaw / N_YAW, HORIZONS_DEG[pitch])

    def object_classes(self) -> np.ndarray:
        """int64 ``(n_objects,)``: the label id of every object in the house (-1: unlabelled)."""
        return self._object_class.copy()

    def _place_camera(self, pose: tuple[float, float, float, float] | None = None,
                      height: float | None = None) -> None:
        x, y, heading, horizon = self.pose() if pose is None else pose
        h, v = math.radians(heading), math.radians(horizon)
        # Heading 0 faces +y, 90 faces +x (clockwise from above).
        forward = np.array([math.sin(h) * math.cos(v), math.cos(h) * math.cos(v), -math.sin(v)])
        right = np.array([math.cos(h), -math.sin(h), 0.0])
        up = np.cross(right, forward)
        # MuJoCo cameras look along -z with +y up: columns are the camera axes in the world.
        mat = np.stack([right, up, -forward], axis=1)
        quat = np.zeros(4)
        self._mj.mju_mat2Quat(quat, mat.reshape(-1))
        z = self.camera_height if height is None else height
        self._model.cam_pos[self._cam_id] = (x, y, z)
        self._model.cam_quat[self._cam_id] = quat
        self._mj.mj_camlight(self._model, self._data)

    def view(self, x: float, y: float, heading_deg: float, horizon_deg: float = 0.0,
             camera_height: float | None = None) -> tuple[np.ndarray, GroundTruth]:
        """The RGB frame and labels seen from a free camera pose (metres, degrees as
        :meth:`pose` gives them), off the lattice: what the replay recorder films. The
        lattice state and its frame are not changed (every render places the camera first)."""
        pose = (float(x), float(y), float(heading_deg), float(horizon_deg))
        if not all(math.isfinite(v) for v in pose):
            raise InputError(f"view: the pose must be finite, got {pose}")
        height = self.camera_height if camera_height is None else float(camera_height)
        if not 0.1 <= height <= 2.4:
            raise InputError(f"view: camera_height must be in 0.1..2.4 m, got {height}")
        rgb = self._render_rgb(pose, height)
        return rgb, self._boxes_from_segmentation(self._render_segmentation())

    def _render_rgb(self, pose: tuple[float, float, float, float] | None = None,
                    height: float | None = None) -> np.ndarray:
        """The RGB frame of the lattice state, or of ``pose`` at ``height``."""
        self._place_camera(pose, height)
        self._renderer.update_scene(self._data, camera=self._cam_id)
        return self._renderer.render().copy()

    def _boxes_from_segmentation(self, seg: np.ndarray) -> GroundTruth:
        geom_ids = seg[..., 0]
        is_geom = seg[..., 1] == int(self._mj.mjtObj.mjOBJ_GEOM)
        obj = np.where(is_geom & (geom_ids >= 0), self._geom_to_obj[np.clip(geom_ids, 0, None)],
                       -1)
        counts = np.bincount(obj[obj >= 0].ravel(), minlength=len(self._object_class))
        boxes, classes = [], []
        for k in np.nonzero((counts >= self.min_pixels) & (self._object_class >= 0))[0]:
            mask = obj == k
            rows = np.nonzero(mask.any(axis=1))[0]
            cols = np.nonzero(mask.any(axis=0))[0]
            boxes.append((cols[0], rows[0], cols[-1] + 1, rows[-1] + 1))
            classes.append(self._object_class[k])
        return GroundTruth(np.asarray(boxes, np.float32).reshape(-1, 4),
                           np.asarray(classes, np.int64))
