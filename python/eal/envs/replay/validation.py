"""How a replay dataset is read and checked: :func:`load_replay` validates every file of a
dataset folder (paths inside it, frames by their headers, poses, actions against the poses,
labels inside the frame) and lists every problem it finds, not only the first."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from eal.camera import Camera
from eal.envs.protocol import GroundTruth
from eal.envs.replay.dataset import (
    _HEIGHT_ACTIONS,
    MAX_CAMERA_PX,
    MAX_CELLS,
    MAX_POSE_M,
    MAX_STEP_CELLS,
    REPLAY_FORMAT,
    ROBOT_ACTIONS,
    LabelledFrames,
    ReplayDataError,
    ReplayDataset,
    RobotLattice,
    Trajectory,
    image_size,
)
from eal.errors import InputError

__all__ = ["load_replay"]


class _Checker:
    """Collects problems instead of stopping at the first, so one load names them all."""

    def __init__(self, root: Path) -> None:
        self.root = root
        self.resolved_root = root.resolve()
        self.problems: list[str] = []

    def fail(self, message: str) -> None:
        self.problems.append(message)

    def path(self, value: object, where: str, must_exist: bool = True) -> Path | None:
        if not isinstance(value, str) or not value:
            self.fail(f"{where}: expected a relative path, got {value!r}")
            return None
        rel = Path(value)
        if rel.is_absolute():
            self.fail(f"{where}: {value!r} is absolute (paths are relative to the root)")
            return None
        full = (self.root / rel).resolve()
        if not full.is_relative_to(self.resolved_root):
            self.fail(f"{where}: {value!r} leaves the dataset root")
            return None
        if must_exist and not full.is_file():
            self.fail(f"{where}: {value!r} does not exist")
            return None
        return full

    def frame(self, value: object, where: str, camera: Camera) -> Path | None:
        """A frame's path, checked to be a PNG or JPEG of the camera's size (from its
        header: a dataset of 10,000 frames loads in a moment, and a wrong frame is said at
        load, not after pretraining)."""
        full = self.path(value, where)
        if full is None:
            return None
        size = image_size(full)
        if size is None:
            self.fail(f"{where}: {value!r} is not a PNG or JPEG image")
            return None
        if size != (camera.width, camera.height):
            self.fail(f"{where}: {value!r} is {size[0]}x{size[1]}, the camera is "
                      f"{camera.width}x{camera.height}")
            return None
        return full

    def json(self, path: Path, where: str) -> object | None:
        from eal.files import read_json

        try:
            return read_json(path)
        except (OSError, ValueError) as err:
            self.fail(f"{where}: cannot read {path.name} ({err})")
            return None

    def listed_json(self, rel: object, what: str) -> object | None:
        """The parsed file that ``dataset.json`` lists as ``rel`` (None: a problem noted)."""
        path = self.path(rel, f"dataset.json: {what} {rel!r}")
        return None if path is None else self.json(path, str(rel))

    def labels(self, value: object, where: str, classes: dict[str, int],
               camera: Camera) -> GroundTruth | None:
        """``[{"class": name, "box": [x0, y0, x1, y1]}, ...]`` in pixels."""
        if not isinstance(value, list):
            self.fail(f"{where}: labels must be a list, got {type(value).__name__}")
            return None
        boxes, ids = [], []
        for k, item in enumerate(value):
            if not isinstance(item, dict) or set(item) != {"class", "box"}:
                self.fail(f"{where}[{k}]: expected {{'class': name, 'box': [x0, y0, x1, y1]}}")
                continue
            if not isinstance(item["class"], str) or item["class"] not in classes:
                self.fail(f"{where}[{k}]: unknown class {item['class']!r}")
                continue
            box = item["box"]
            if (not isinstance(box, list) or len(box) != 4
                    or not all(isinstance(v, int | float) and math.isfinite(v) for v in box)):
                self.fail(f"{where}[{k}]: box must be 4 finite numbers, got {box!r}")
                continue
            x0, y0, x1, y1 = box
            if not (0 <= x0 < x1 <= camera.width and 0 <= y0 < y1 <= camera.height):
                self.fail(f"{where}[{k}]: box {box} is empty or outside the "
                          f"{camera.width}x{camera.height} frame")
                continue
            boxes.append(box)
            ids.append(classes[item["class"]])
        return GroundTruth(np.asarray(boxes, np.float32).reshape(-1, 4),
                           np.asarray(ids, np.int64))


def _labelled_set(check: _Checker, name: str, classes: dict[str, int],
                  camera: Camera) -> LabelledFrames | None:
    data = check.listed_json(name, "labelled set")
    if data is None:
        return None
    if not isinstance(data, dict) or not isinstance(data.get("frames"), list) \
            or not isinstance(data.get("labels"), list):
        check.fail(f"{name}: expected {{'frames': [...], 'labels': [...]}}")
        return None
    if len(data["frames"]) != len(data["labels"]):
        check.fail(f"{name}: {len(data['frames'])} frames but {len(data['labels'])} label "
                   f"lists")
        return None
    frames, labels = [], []
    for k, (f, lab) in enumerate(zip(data["frames"], data["labels"], strict=True)):
        p = check.frame(f, f"{name}: frame {k}", camera)
        gt = check.labels(lab, f"{name}: labels of frame {k}", classes, camera)
        if p is not None and gt is not None:
            frames.append(p)
            labels.append(gt)
    return LabelledFrames(tuple(frames), tuple(labels))


def _trajectory(check: _Checker, rel: str, classes: dict[str, int], heights: list[str],
                camera: Camera, cell_m: float, yaw_step: float) -> Trajectory | None:
    data = check.listed_json(rel, "trajectory")
    if data is None:
        return None
    if not isinstance(data, dict):
        check.fail(f"{rel}: expected a table with 'frames', 'poses' and 'actions'")
        return None
    missing = [k for k in ("frames", "poses", "actions") if not isinstance(data.get(k), list)]
    if missing:
        check.fail(f"{rel}: missing list(s) {missing}")
        return None
    frames, poses, actions = data["frames"], data["poses"], data["actions"]
    labels = data.get("labels")
    lengths = {"frames": len(frames), "poses": len(poses), "actions": len(actions)}
    if labels is not None:
        lengths["labels"] = len(labels) if isinstance(labels, list) else -1
    depth = data.get("depth")
    if depth is not None:
        lengths["depth"] = len(depth) if isinstance(depth, list) else -1
    if len(set(lengths.values())) != 1:
        check.fail(f"{rel}: mismatched lengths {lengths}")
        return None
    if not frames:
        check.fail(f"{rel}: no steps")
        return None
    paths = [check.frame(f, f"{rel}: frame {k}", camera) for k, f in enumerate(frames)]
    pose_rows = []
    for k, pose in enumerate(poses):
        where = f"{rel}: pose {k}"
        if not isinstance(pose, dict) or set(pose) != {"x", "y", "yaw_deg", "height"}:
            check.fail(f"{where}: expected {{'x', 'y', 'yaw_deg', 'height'}}, got {pose!r}")
            continue
        xyz = [pose["x"], pose["y"], pose["yaw_deg"]]
        if not all(isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)
                   for v in xyz):
            check.fail(f"{where}: x, y, yaw_deg must be finite numbers, got {xyz}")
            continue
        if max(abs(xyz[0]), abs(xyz[1])) > MAX_POSE_M:
            check.fail(f"{where}: x, y must be within {MAX_POSE_M:g} m of the origin, got "
                       f"{xyz[:2]}")
            continue
        if not isinstance(pose["height"], str) or pose["height"] not in heights:
            check.fail(f"{where}: height {pose['height']!r} is not one of {heights}")
            continue
        pose_rows.append([*map(float, xyz), float(heights.index(pose["height"]))])
    for k, a in enumerate(actions):
        if k == 0 and a is None:
            continue
        if a not in ROBOT_ACTIONS:
            check.fail(f"{rel}: action {k} is {a!r}, not one of {list(ROBOT_ACTIONS)}")
        elif a in _HEIGHT_ACTIONS and k < len(poses) and isinstance(poses[k], dict) \
                and poses[k].get("height") != _HEIGHT_ACTIONS[a]:
            check.fail(f"{rel}: action {k} is {a!r} but the pose's height is "
                       f"{poses[k].get('height')!r}")
    if len(pose_rows) == len(poses):
        arr = np.asarray(pose_rows, np.float64)
        jumps = np.hypot(*np.diff(arr[:, :2], axis=0).T) if len(arr) > 1 else np.zeros(0)
        for k in np.nonzero(jumps > MAX_STEP_CELLS * cell_m)[0]:
            check.fail(f"{rel}: the robot jumps {jumps[k]:.2f} m between steps {k} and {k + 1}"
                       f" (more than {MAX_STEP_CELLS} cells: a bad pose or a missing step)")
        turns = np.abs((np.diff(arr[:, 2]) + 180.0) % 360.0 - 180.0)
        for k in range(1, len(arr)):
            a = actions[k]
            if a in ("rotate_cw", "rotate_ccw") and jumps[k - 1] > cell_m / 2:
                check.fail(f"{rel}: action {k} is {a!r} but the robot moved "
                           f"{jumps[k - 1]:.2f} m (a bad pose?)")
            elif a in ("forward", "backward", "left", "right") and turns[k - 1] > 2 * yaw_step:
                check.fail(f"{rel}: action {k} is {a!r} but the heading turned "
                           f"{turns[k - 1]:.0f} degrees (a bad pose?)")
    if isinstance(depth, list):  # optional 16-bit depth images (kept for the user, not read)
        for k, d in enumerate(depth):
            if d is not None:
                check.path(d, f"{rel}: depth {k}")
    gts: list[GroundTruth | None] = [None] * len(frames)
    if isinstance(labels, list):
        for k, lab in enumerate(labels):
            if lab is not None:
                gts[k] = check.labels(lab, f"{rel}: labels of step {k}", classes, camera)
    if any(p is None for p in paths) or len(pose_rows) != len(poses):
        return None
    return Trajectory(Path(rel).stem, tuple(paths), np.asarray(pose_rows, np.float64),
                      tuple(actions), tuple(gts))


def load_replay(root: str | Path, *, require_heldout: bool = True) -> ReplayDataset:
    """Loads and validates a replay dataset (docs/replay-format.md).

    Args:
        require_heldout: False accepts a dataset without its held-out set (``"heldout":
            null``, as ``eal import-bag`` writes one before ``eal label``); its ``heldout``
            is then empty. A run needs the set.

    Raises:
        ReplayDataError: (an :class:`eal.InputError`) listing every problem found.
    """
    root = Path(root)
    check = _Checker(root)
    if not (root / "dataset.json").is_file():
        raise ReplayDataError(root, ["dataset.json is missing (is this a replay dataset?)"])
    meta = check.json(root / "dataset.json", "dataset.json")
    if not isinstance(meta, dict):
        raise ReplayDataError(root, check.problems or ["dataset.json must hold a table"])
    if meta.get("format") != REPLAY_FORMAT:
        check.fail(f"dataset.json: format must be {REPLAY_FORMAT!r}, got {meta.get('format')!r}")
    names = meta.get("class_names")
    if not isinstance(names, list) or not names or not all(isinstance(n, str) for n in names) \
            or len(set(names)) != len(names):
        check.fail(f"dataset.json: class_names must be distinct strings, got {names!r}")
        names = []
    lat = meta.get("lattice", {})
    if not isinstance(lat, dict):
        check.fail(f"dataset.json: lattice must be a table, got {lat!r}")
        lat = {}
    cell_m, yaw_deg = lat.get("cell_m", 0.15), lat.get("yaw_deg", 10.0)
    heights = lat.get("heights", ["sit", "crouch", "stand"])
    if isinstance(cell_m, bool) or not isinstance(cell_m, int | float) \
            or not 0.01 <= cell_m <= 100:
        check.fail(f"dataset.json: lattice.cell_m must be in [0.01, 100] metres, got "
                   f"{cell_m!r}")
        cell_m = 0.15
    if isinstance(yaw_deg, bool) or not isinstance(yaw_deg, int | float) \
            or not 0 < yaw_deg <= 180 \
            or abs(360 / yaw_deg - round(360 / yaw_deg)) > 1e-9:
        check.fail(f"dataset.json: lattice.yaw_deg must divide 360, got {yaw_deg!r}")
        yaw_deg = 10.0
    if not isinstance(heights, list) or not heights \
            or not all(isinstance(h, str) for h in heights) or len(set(heights)) != len(heights):
        check.fail(f"dataset.json: lattice.heights must be distinct names, got {heights!r}")
        heights = ["sit", "crouch", "stand"]
    cam = meta.get("camera", {})
    try:
        camera = Camera(int(cam["width"]), int(cam["height"]), float(cam.get("hfov_deg", 90.0)),
                        float(cam.get("vfov_deg", cam.get("hfov_deg", 90.0))))
        if not (16 <= camera.width <= MAX_CAMERA_PX and 16 <= camera.height <= MAX_CAMERA_PX):
            raise ValueError(f"{camera.width}x{camera.height} px is outside 16 to "
                             f"{MAX_CAMERA_PX} a side")
    except (KeyError, TypeError, ValueError, AttributeError, InputError) as err:
        check.fail(f"dataset.json: camera needs width, height (and hfov_deg): {err}")
        camera = Camera()
    classes = {n: k for k, n in enumerate(names)}
    rels = meta.get("trajectories")
    if not isinstance(rels, list) or not rels:
        check.fail("dataset.json: trajectories must list at least one file")
        rels = []
    trajectories = [_trajectory(check, r, classes, heights, camera, float(cell_m),
                                float(yaw_deg)) for r in rels]
    heldout_file = meta.get("heldout", "heldout.json")
    if heldout_file is None and not require_heldout:
        heldout: LabelledFrames | None = LabelledFrames((), ())
    elif heldout_file is None:
        check.fail("dataset.json: heldout is null: the dataset has no evaluation set yet "
                   "(label one with `eal label DIR --export FOLDER`)")
        heldout = None
    else:
        heldout = _labelled_set(check, heldout_file, classes, camera)
    pretrain = (_labelled_set(check, meta["pretrain"], classes, camera)
                if meta.get("pretrain") else None)
    if heldout is not None and len(heldout) == 0 and heldout_file is not None:
        check.fail("heldout: no frames (the evaluation needs some)")
    if check.problems:
        raise ReplayDataError(root, check.problems)
    poses = np.concatenate([t.poses for t in trajectories])
    origin = (float(poses[:, 0].min()), float(poses[:, 1].min()))
    extent = poses[:, :2].max(axis=0) - np.asarray(origin)
    shape = (int(extent[1] // cell_m) + 1, int(extent[0] // cell_m) + 1,
             round(360 / yaw_deg), len(heights))
    if shape[0] * shape[1] > MAX_CELLS:
        raise ReplayDataError(root, [f"dataset.json: the poses span {shape[0]} x {shape[1]} "
                                     f"cells of {cell_m} m, more than {MAX_CELLS}"])
    lattice = RobotLattice(float(cell_m), float(yaw_deg), tuple(heights), origin, shape)
    return ReplayDataset(root, list(names), lattice, camera, tuple(trajectories),
                         heldout, pretrain)
