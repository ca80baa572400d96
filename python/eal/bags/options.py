"""What ``eal import-bag`` is asked to do (:class:`BagImportOptions`), what it did
(:class:`BagImportSummary`), and its error (:class:`BagImportError`)."""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

from eal.errors import InputError

__all__ = ["BagImportError", "BagImportOptions", "BagImportSummary"]


class BagImportError(InputError):
    """A bag that cannot be imported as asked; the message names the topic and time."""


@dataclass(frozen=True)
class BagImportOptions:
    """What to read from a bag and how to cut it into a replay dataset.

    Attributes:
        image_topic: the colour camera (``sensor_msgs/Image`` rgb8/bgr8/rgba8/bgra8/mono8 or
            ``CompressedImage`` JPEG/PNG); None: the bag's only non-depth image topic.
        depth_topic: an optional depth camera (16UC1/mono16 millimetres, 32FC1 metres),
            written as 16-bit PNGs beside the frames (``depth`` in the trajectory files).
        camera_info_topic: ``sensor_msgs/CameraInfo``; None: the bag's only one. Without one,
            ``hfov_deg`` must be given.
        pose_topic: ``nav_msgs/Odometry`` or ``geometry_msgs/PoseStamped``, or ``"/tf"`` for
            the TF tree; None: the bag's only pose topic, else ``/tf``.
        world_frame: the fixed frame poses are taken in; None: the pose message's frame, or
            the root of the TF tree that holds the camera.
        camera_frame: the camera's frame; None: the images' ``header.frame_id``.
        camera_axis: the camera frame's viewing axis: ``"x"`` (ROS body frames), ``"z"``
            (optical frames) or ``"auto"`` (``z`` when the frame's name says ``optical``).
        tolerance_s: a frame farther than this from every pose sample is dropped (and
            counted).
        rate_hz: frames kept per second (the paper: 3).
        split_gap_s: a gap longer than this between kept frames starts a new trajectory.
        split_topic: any message on this topic starts a new trajectory.
        steps: cut trajectories every ``steps`` frames (None: no fixed length).
        min_steps: shorter trajectories are dropped (and counted).
        cell_m, yaw_deg, heights: the dataset's lattice (paper: 0.15 m, 10 degrees,
            sit/crouch/stand).
        height_thresholds: camera heights (metres) between consecutive ``heights``.
        hfov_deg: the horizontal field of view when the bag has no camera info.
        class_names: the detector's classes (else those of the label files).
        image_format: ``"png"`` or ``"jpeg"`` for the written frames.
        skip_still: drop a frame taken where the last kept frame was (less than half a cell
            away, less than half a heading bin turned, the same height), as a robot standing
            still records it (counted); off, such frames are kept with action ``unknown``.
    """

    image_topic: str | None = None
    depth_topic: str | None = None
    camera_info_topic: str | None = None
    pose_topic: str | None = None
    world_frame: str | None = None
    camera_frame: str | None = None
    camera_axis: str = "auto"
    tolerance_s: float = 0.05
    rate_hz: float = 3.0
    split_gap_s: float = 2.0
    split_topic: str | None = None
    steps: int | None = None
    min_steps: int = 2
    cell_m: float = 0.15
    yaw_deg: float = 10.0
    heights: tuple[str, ...] = ("sit", "crouch", "stand")
    height_thresholds: tuple[float, ...] = (0.55, 0.775)
    hfov_deg: float | None = None
    class_names: tuple[str, ...] = ()
    image_format: str = "png"
    skip_still: bool = False

    def check(self) -> None:
        """Raises :class:`InputError` naming the first unusable option."""
        def positive(name: str, value: object, integer: bool = False) -> None:
            kind = int if integer else (int, float)
            if isinstance(value, bool) or not isinstance(value, kind) \
                    or not math.isfinite(value) or value <= 0:
                raise InputError(f"import-bag: {name} must be a positive "
                                 f"{'integer' if integer else 'number'}, got {value!r}")
        for name in ("tolerance_s", "rate_hz", "split_gap_s", "cell_m", "yaw_deg"):
            positive(name, getattr(self, name))
        positive("min_steps", self.min_steps, integer=True)
        if self.steps is not None:
            positive("steps", self.steps, integer=True)
        if self.hfov_deg is not None and not 0 < self.hfov_deg < 180:
            raise InputError(f"import-bag: hfov_deg must be in (0, 180), got {self.hfov_deg}")
        if abs(360 / self.yaw_deg - round(360 / self.yaw_deg)) > 1e-9:
            raise InputError(f"import-bag: yaw_deg must divide 360, got {self.yaw_deg}")
        if len(set(self.heights)) != len(self.heights) or not self.heights:
            raise InputError(f"import-bag: heights must be distinct names, got {self.heights}")
        t = list(self.height_thresholds)
        if len(t) != len(self.heights) - 1 or t != sorted(t) \
                or not all(math.isfinite(v) for v in t):
            raise InputError(f"import-bag: {len(self.heights) - 1} increasing height "
                             f"thresholds are needed between {list(self.heights)}, got {t}")
        if self.camera_axis not in ("auto", "x", "z"):
            raise InputError(f"import-bag: camera_axis must be auto, x or z, got "
                             f"{self.camera_axis!r}")
        if self.image_format not in ("png", "jpeg"):
            raise InputError(f"import-bag: image_format must be png or jpeg, got "
                             f"{self.image_format!r}")
        if not isinstance(self.skip_still, bool):
            raise InputError(f"import-bag: skip_still must be true or false, got "
                             f"{self.skip_still!r}")


@dataclass
class BagImportSummary:
    """What an import kept and dropped: frames read and kept, drops by reason, trajectory
    cuts by reason, steps per trajectory, and the topics and frames used."""

    out: Path
    frames_read: int = 0
    frames_kept: int = 0
    downsampled: int = 0
    dropped: Counter = field(default_factory=Counter)
    splits: Counter = field(default_factory=Counter)
    trajectory_steps: list[int] = field(default_factory=list)
    source: dict = field(default_factory=dict)

    def text(self) -> str:
        """A few lines for the console."""
        lines = [f"import-bag: {self.frames_kept} of {self.frames_read} frames kept in "
                 f"{len(self.trajectory_steps)} trajectories -> {self.out}",
                 f"  downsampled away: {self.downsampled}"]
        lines += [f"  dropped ({reason}): {n}" for reason, n in sorted(self.dropped.items())]
        lines += [f"  trajectories cut ({reason}): {n}"
                  for reason, n in sorted(self.splits.items())]
        if self.trajectory_steps:
            shown = ", ".join(f"{k:03d}: {n}" for k, n in enumerate(self.trajectory_steps[:20]))
            more = " ..." if len(self.trajectory_steps) > 20 else ""
            lines.append(f"  steps per trajectory: {shown}{more}")
        for note in self.source.get("notes", []):
            lines.append(f"  note: {note}")
        return "\n".join(lines)
