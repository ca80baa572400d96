"""The replay dataset format (docs/replay-format.md): the loaded dataset, its trajectories
and labelled sets, the robot lattice that bins a recorded pose to a state, and the format's
limits. :mod:`eal.envs.replay.validation` reads and checks a folder into these."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from eal.camera import Camera
from eal.envs.protocol import GroundTruth
from eal.errors import InputError

__all__ = ["CAMERA_HEIGHTS", "REPLAY_FORMAT", "ROBOT_ACTIONS", "LabelledFrames", "ReplayDataError",
           "ReplayDataset", "RobotLattice", "Trajectory", "image_size"]

REPLAY_FORMAT = "eal-replay/1"
ROBOT_ACTIONS = ("forward", "backward", "left", "right", "rotate_cw", "rotate_ccw", "sit",
                 "stand", "crouch", "unknown")
# "unknown": a recorded move that no single lattice action explains (a bag import's standing
# still, or a step that both turns and translates); it is not checked against the poses.
_HEIGHT_ACTIONS = {"sit": "sit", "stand": "stand", "crouch": "crouch"}
# The recorder's camera height per body height, metres (Spot's body cameras sit about here).
CAMERA_HEIGHTS = {"sit": 0.45, "crouch": 0.65, "stand": 0.9}
# A recorded step moves the robot by at most this many cells (3 Hz downsampling of a walk).
MAX_STEP_CELLS = 4
# Bounds a recording cannot plausibly pass: poses within 10 km of the origin, a lattice of at
# most 10^7 floor cells, a camera of at most 16384 px a side (decoding a frame that large is
# refused before it is tried).
MAX_POSE_M = 10_000.0
MAX_CELLS = 10_000_000
MAX_CAMERA_PX = 16_384


class ReplayDataError(InputError):
    """A replay dataset that cannot be used; ``problems`` lists what is wrong."""

    def __init__(self, root: Path, problems: list[str]) -> None:
        self.problems = problems
        shown = "\n  - ".join(problems[:20])
        more = f"\n  ... and {len(problems) - 20} more" if len(problems) > 20 else ""
        super().__init__(f"replay dataset {str(root)!r} has {len(problems)} problem(s):\n"
                         f"  - {shown}{more}")


@dataclass(frozen=True)
class RobotLattice:
    """The robot's state lattice: a pose ``(x, y, yaw_deg, height)`` binned to
    ``(row, column, yaw, height)`` cells of ``cell_m`` metres and ``yaw_deg`` degrees.

    Attributes:
        cell_m, yaw_deg: bin sizes (paper: 0.15 m, 10 degrees).
        heights: the body heights' names, lowest first (paper: sit, crouch, stand).
        origin: ``(x, y)`` of the grid's corner, metres.
        shape: ``(H, W, n_yaw, n_heights)``.
    """

    cell_m: float
    yaw_deg: float
    heights: tuple[str, ...]
    origin: tuple[float, float]
    shape: tuple[int, int, int, int]

    @property
    def n_states(self) -> int:
        return int(np.prod(self.shape))

    def states(self, poses: np.ndarray) -> np.ndarray:
        """int64 ``(K,)`` flat states of float ``(K, 4)`` poses (x, y, yaw_deg, height id)."""
        poses = np.asarray(poses, np.float64).reshape(-1, 4)
        h, w, n_yaw, n_h = self.shape
        row = np.clip(np.floor((poses[:, 1] - self.origin[1]) / self.cell_m), 0, h - 1)
        col = np.clip(np.floor((poses[:, 0] - self.origin[0]) / self.cell_m), 0, w - 1)
        yaw = np.round(poses[:, 2] / self.yaw_deg).astype(np.int64) % n_yaw
        height = np.clip(poses[:, 3], 0, n_h - 1)
        return np.ravel_multi_index((row.astype(np.int64), col.astype(np.int64), yaw,
                                     height.astype(np.int64)), self.shape).astype(np.int64)

    def coords(self, states: np.ndarray) -> np.ndarray:
        """int64 ``(K, 4)`` (row, column, yaw, height) of flat states."""
        return np.stack(np.unravel_index(np.asarray(states, np.int64), self.shape),
                        axis=1).astype(np.int64)

    def features(self, states: np.ndarray) -> np.ndarray:
        """float64 ``(K, 5)`` surrogate features of flat states: row and column scaled to
        [0, 1], the heading as (sin, cos), the height scaled to [0, 1] (the simulator
        lattice's features, with the body height in place of the pitch)."""
        c = self.coords(states).astype(np.float64)
        h, w, n_yaw, n_h = self.shape
        angle = 2 * np.pi * c[:, 2] / n_yaw
        return np.column_stack([c[:, 0] / max(h - 1, 1), c[:, 1] / max(w - 1, 1),
                                np.sin(angle), np.cos(angle), c[:, 3] / max(n_h - 1, 1)])


@dataclass(frozen=True)
class Trajectory:
    """One recorded trajectory: ``frames`` (absolute paths), ``poses`` float64 ``(T, 4)``
    (x, y, yaw_deg, height id), ``actions`` (the action that led to each step; ``None`` for
    the first), ``labels`` per step (``None`` where a step has none)."""

    name: str
    frames: tuple[Path, ...]
    poses: np.ndarray
    actions: tuple[str | None, ...]
    labels: tuple[GroundTruth | None, ...]

    def __len__(self) -> int:
        return len(self.frames)


def _relative(root: Path, path: Path) -> str:
    try:
        return Path(path).relative_to(root).as_posix()
    except ValueError:
        return str(path)


def image_size(path: Path) -> tuple[int, int] | None:
    """``(width, height)`` of a PNG or JPEG from its header alone; None for anything else
    (or a header too damaged to read)."""
    try:
        with open(path, "rb") as fh:
            head = fh.read(26)
            if head[:8] == b"\x89PNG\r\n\x1a\n" and head[12:16] == b"IHDR":
                return int.from_bytes(head[16:20], "big"), int.from_bytes(head[20:24], "big")
            if head[:2] != b"\xff\xd8":
                return None
            fh.seek(2)
            while True:  # JPEG: walk the segments to the first start-of-frame marker
                marker = fh.read(2)
                if len(marker) < 2 or marker[0] != 0xFF:
                    return None
                if marker[1] in (0xD8, 0x01) or 0xD0 <= marker[1] <= 0xD7:
                    continue
                length = int.from_bytes(fh.read(2), "big")
                if 0xC0 <= marker[1] <= 0xCF and marker[1] not in (0xC4, 0xC8, 0xCC):
                    body = fh.read(5)
                    if len(body) < 5:
                        return None
                    return int.from_bytes(body[3:5], "big"), int.from_bytes(body[1:3], "big")
                if length < 2:
                    return None
                fh.seek(length - 2, 1)
    except OSError:
        return None


@dataclass(frozen=True)
class LabelledFrames:
    """Labelled frames (the held-out and pretraining sets): paths and their labels."""

    frames: tuple[Path, ...]
    labels: tuple[GroundTruth, ...]

    def __len__(self) -> int:
        return len(self.frames)


@dataclass(frozen=True)
class ReplayDataset:
    """A validated replay dataset (see :func:`load_replay`)."""

    root: Path
    class_names: list[str]
    lattice: RobotLattice
    camera: Camera
    trajectories: tuple[Trajectory, ...]
    heldout: LabelledFrames
    pretrain: LabelledFrames | None

    def read_frame(self, path: Path) -> np.ndarray:
        """The uint8 ``(H, W, 3)`` RGB frame at ``path``, checked against the camera size."""
        import cv2

        size = image_size(path)
        if size != (self.camera.width, self.camera.height):
            raise InputError(f"replay: frame {str(path)!r} is not a {self.camera.width}x"
                             f"{self.camera.height} PNG or JPEG (its header says {size})")
        try:
            bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
        except cv2.error as err:
            raise InputError(f"replay: cannot decode the frame {str(path)!r}: {err}") from err
        if bgr is None:
            raise InputError(f"replay: cannot read the frame {str(path)!r}")
        if bgr.shape[:2] != (self.camera.height, self.camera.width):
            raise InputError(f"replay: frame {str(path)!r} is {bgr.shape[1]}x{bgr.shape[0]}, "
                             f"the camera is {self.camera.width}x{self.camera.height}")
        return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)

    def read_frames(self, paths: Sequence[Path]) -> np.ndarray:
        """uint8 ``(N, H, W, 3)``."""
        if not paths:
            return np.zeros((0, self.camera.height, self.camera.width, 3), np.uint8)
        return np.stack([self.read_frame(p) for p in paths])

    def fingerprint(self) -> str:
        """A short hash naming the cached detector pretrained on this dataset: of
        ``dataset.json``, the trajectories' file lists, and the pretraining set's labels and
        frames (their bytes), so that an edited ``pretrain.json`` or a replaced pretraining
        image is a new detector, never a stale one."""
        import hashlib

        digest = hashlib.sha256((self.root / "dataset.json").read_bytes())
        # Paths within the dataset (frames are stored resolved): a moved copy is the same.
        root = self.root.resolve()
        for t in self.trajectories:
            digest.update("".join(_relative(root, p) for p in t.frames).encode())
        if self.pretrain is not None:
            for path, label in zip(self.pretrain.frames, self.pretrain.labels, strict=True):
                digest.update(Path(path).read_bytes())
                digest.update(np.ascontiguousarray(label.boxes, np.float32).tobytes())
                digest.update(np.ascontiguousarray(label.classes, np.int64).tobytes())
        return digest.hexdigest()[:12]


