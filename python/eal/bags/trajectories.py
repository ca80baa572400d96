"""Kept frames onto the replay lattice: a camera transform to a pose (x, y, heading, body
height), the one lattice action explaining a move, and trajectories cut as frames arrive."""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from eal.bags.options import BagImportOptions, BagImportSummary
from eal.envs.replay.dataset import MAX_STEP_CELLS
from eal.errors import InputError

__all__ = ["Trajectories", "infer_action", "pose_of", "write_image"]


def _motion(previous: Sequence[float], current: Sequence[float], cell_m: float,
            yaw_deg: float) -> tuple[float, float, tuple[bool, bool, bool]]:
    """The move between two poses ``(x, y, heading_deg, height id)``: its distance, its turn
    in ``(-180, 180]`` degrees, and whether it moved (at least half a cell), turned (at least
    half a heading bin) and changed height: none of the three is a robot standing still."""
    distance = math.hypot(current[0] - previous[0], current[1] - previous[1])
    turn = (current[2] - previous[2] + 180.0) % 360.0 - 180.0
    return distance, turn, (distance >= cell_m / 2, abs(turn) >= yaw_deg / 2,
                            int(current[3]) != int(previous[3]))


def infer_action(previous: Sequence[float], current: Sequence[float], cell_m: float,
                 yaw_deg: float, heights: Sequence[str]) -> str:
    """The lattice action that explains the move between two poses ``(x, y, heading_deg,
    height id)``, or ``"unknown"`` when none does (no move, or more than one kind of move).

    A translation of half a cell to one and a half along (within 27 degrees of) the heading or its
    perpendicular is forward/backward/right/left; a turn of half a yaw bin to one and a half
    with no translation is ``rotate_cw``/``rotate_ccw`` (headings grow clockwise); a height change
    alone is that height's name when the lattice's heights are the robot's (sit, crouch,
    stand).
    """
    dx, dy = current[0] - previous[0], current[1] - previous[1]
    distance, turn, (moved, turned, lifted) = _motion(previous, current, cell_m, yaw_deg)
    # One action: one kind of move, of about one step (a 2-cell stride is not one action).
    if moved + turned + lifted != 1 or distance > 1.5 * cell_m or abs(turn) > 1.5 * yaw_deg:
        return "unknown"
    if lifted:
        name = heights[int(current[3])]
        return name if name in ("sit", "crouch", "stand") else "unknown"
    if turned:
        return "rotate_cw" if turn > 0 else "rotate_ccw"
    h = math.radians(previous[2])
    ahead = dx * math.sin(h) + dy * math.cos(h)
    right = dx * math.cos(h) - dy * math.sin(h)
    if abs(ahead) >= 2 * abs(right):
        return "forward" if ahead > 0 else "backward"
    if abs(right) >= 2 * abs(ahead):
        return "right" if right > 0 else "left"
    return "unknown"


def pose_of(transform: np.ndarray, axis: str, thresholds: Sequence[float]) -> list[float]:
    """(x, y, heading_deg, height id) of a world <- camera transform."""
    forward = transform[:3, 2 if axis == "z" else 0]
    ros_yaw = math.degrees(math.atan2(forward[1], forward[0]))
    heading = (90.0 - ros_yaw) % 360.0
    height = int(np.searchsorted(np.asarray(thresholds, np.float64), transform[2, 3],
                                 side="right"))
    return [float(transform[0, 3]), float(transform[1, 3]), heading, float(height)]


def write_image(path: Path, image: np.ndarray) -> None:
    import cv2

    path.parent.mkdir(parents=True, exist_ok=True)
    pixels = cv2.cvtColor(image, cv2.COLOR_RGB2BGR) if image.ndim == 3 else image
    if not cv2.imwrite(str(path), pixels):
        raise InputError(f"import-bag: cannot write {str(path)!r}")


class Trajectories:
    """Kept frames cut into trajectories as they arrive."""

    def __init__(self, root: Path, options: BagImportOptions, markers: list[int],
                 summary: BagImportSummary) -> None:
        self.root, self.options, self.summary = root, options, summary
        self.markers = markers
        self.records: list[dict] = []
        self.stamps: list[list[int]] = []
        self.previous: tuple[int, list[float]] | None = None
        self.ext = "png" if options.image_format == "png" else "jpg"

    def _cut(self, t_ns: int, pose: list[float]) -> str | None:
        o = self.options
        if self.previous is None:
            return "start"
        t0, p0 = self.previous
        if (t_ns - t0) / 1e9 > o.split_gap_s:
            return "time gap"
        if any(t0 < m <= t_ns for m in self.markers):
            return "marker"
        if o.steps is not None and len(self.records[-1]["frames"]) >= o.steps:
            return "steps"
        if math.hypot(pose[0] - p0[0], pose[1] - p0[1]) > MAX_STEP_CELLS * o.cell_m:
            return "jump"
        return None

    def _still(self, pose: list[float]) -> bool:
        """Whether ``pose`` is where the last kept frame was taken (no lattice move)."""
        _, p0 = self.previous  # type: ignore[misc]
        return not any(_motion(p0, pose, self.options.cell_m, self.options.yaw_deg)[2])

    def add(self, t_ns: int, pose: list[float], image: np.ndarray) -> bool:
        """Keeps the frame (or, with ``skip_still``, drops one taken where the last was);
        returns whether it was kept."""
        o = self.options
        cut = self._cut(t_ns, pose)
        if cut is None and o.skip_still and self._still(pose):
            self.summary.dropped["robot did not move"] += 1
            return False
        if cut is not None:
            if cut != "start":
                self.summary.splits[cut] += 1
            self.records.append({"frames": [], "poses": [], "actions": [], "stamps_ns": []})
        record = self.records[-1]
        k, t = len(record["frames"]), len(self.records) - 1
        rel = f"images/t{t:03d}/{k:04d}.{self.ext}"
        write_image(self.root / rel, image)
        action = None if k == 0 else infer_action(self.previous[1], pose, o.cell_m,  # type: ignore[index]
                                                  o.yaw_deg, o.heights)
        record["frames"].append(rel)
        record["poses"].append({"x": round(pose[0], 6), "y": round(pose[1], 6),
                                "yaw_deg": round(pose[2], 4),
                                "height": o.heights[int(pose[3])]})
        record["actions"].append(action)
        record["stamps_ns"].append(int(t_ns))
        self.previous = (t_ns, pose)
        return True
