"""Rigid transforms over time: the poses a bag records (odometry, stamped poses, ``/tf`` and
``/tf_static``) as tracks, interpolated at a frame's stamp and chained from a world frame to
the camera frame.

A transform is a 4x4 float64 matrix ``T`` taking points of the child frame into the parent
frame (ROS's ``header.frame_id`` -> ``child_frame_id`` convention). Times are int64
nanoseconds.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

import numpy as np

from eal.errors import InputError

__all__ = ["PoseTrack", "TransformTree", "matrix", "quaternion"]


def matrix(translation: np.ndarray, quat_xyzw: np.ndarray) -> np.ndarray:
    """float64 ``(4, 4)`` transform of a translation ``(3,)`` and a quaternion ``(4,)``
    ``(x, y, z, w)`` (normalised here; a zero quaternion is an :class:`InputError`)."""
    q = np.asarray(quat_xyzw, np.float64)
    norm = float(np.linalg.norm(q))
    if not np.isfinite(norm) or norm < 1e-9:
        raise InputError(f"quaternion {q.tolist()} is zero or not finite")
    x, y, z, w = q / norm
    t = np.eye(4)
    t[:3, :3] = [[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                 [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                 [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]]
    t[:3, 3] = np.asarray(translation, np.float64)
    return t


def quaternion(rotation: np.ndarray) -> np.ndarray:
    """The unit quaternion ``(x, y, z, w)`` (``w >= 0``) of a rotation matrix ``(3, 3)``."""
    r = np.asarray(rotation, np.float64)
    trace = float(np.trace(r))
    if trace > 0:
        s = 2.0 * np.sqrt(trace + 1.0)
        q = [(r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s, s / 4]
    else:
        k = int(np.argmax(np.diag(r)))
        i, j = (k + 1) % 3, (k + 2) % 3
        s = 2.0 * np.sqrt(max(1.0 + r[k, k] - r[i, i] - r[j, j], 1e-300))
        q = [0.0, 0.0, 0.0, (r[j, i] - r[i, j]) / s]
        q[k], q[i], q[j] = s / 4, (r[i, k] + r[k, i]) / s, (r[j, k] + r[k, j]) / s
    out = np.asarray(q, np.float64)
    out /= np.linalg.norm(out)
    return out if out[3] >= 0 else -out


def _slerp(q0: np.ndarray, q1: np.ndarray, u: float) -> np.ndarray:
    dot = float(np.dot(q0, q1))
    if dot < 0:  # the shorter way round
        q1, dot = -q1, -dot
    if dot > 0.9995:  # nearly equal: linear, then normalised
        q = q0 + u * (q1 - q0)
        return q / np.linalg.norm(q)
    theta = np.arccos(min(dot, 1.0))
    return (np.sin((1 - u) * theta) * q0 + np.sin(u * theta) * q1) / np.sin(theta)


@dataclass
class PoseTrack:
    """The transform parent <- child over time, as recorded (appended in stamp order).

    ``static`` tracks (``/tf_static``) hold one transform valid at every time.
    """

    parent: str
    child: str
    source: str
    static: bool = False
    stamps: list[int] = field(default_factory=list)
    translations: list[np.ndarray] = field(default_factory=list)
    quaternions: list[np.ndarray] = field(default_factory=list)

    def add(self, stamp_ns: int, translation: np.ndarray, quat_xyzw: np.ndarray) -> None:
        """Appends a sample. Stamps must not go backwards (a repeated stamp replaces the
        sample); a static track keeps the latest transform."""
        q = np.asarray(quat_xyzw, np.float64)
        norm = float(np.linalg.norm(q))
        if not np.isfinite(norm) or norm < 1e-9 or not np.all(np.isfinite(translation)):
            raise InputError(f"{self.source}: the transform {self.parent} -> {self.child} at "
                             f"t = {stamp_ns / 1e9:.3f} s is not finite or has a zero "
                             f"quaternion")
        sample = (np.asarray(translation, np.float64), q / norm)
        if self.static:
            self.stamps, self.translations, self.quaternions = [stamp_ns], [sample[0]], \
                [sample[1]]
            return
        if self.stamps and stamp_ns < self.stamps[-1]:
            raise InputError(f"{self.source}: stamps go backwards ({self.parent} -> "
                             f"{self.child} at t = {stamp_ns / 1e9:.3f} s after "
                             f"{self.stamps[-1] / 1e9:.3f} s)")
        if self.stamps and stamp_ns == self.stamps[-1]:
            self.translations[-1], self.quaternions[-1] = sample
            return
        self.stamps.append(int(stamp_ns))
        self.translations.append(sample[0])
        self.quaternions.append(sample[1])

    def __len__(self) -> int:
        return len(self.stamps)

    def at(self, stamp_ns: int, tolerance_ns: int) -> np.ndarray | None:
        """The transform at ``stamp_ns``: interpolated (linear translation, slerp rotation)
        between the samples around it, or the nearest one at either end; None when the
        nearest sample is farther than ``tolerance_ns``."""
        if not self.stamps:
            return None
        if self.static:
            return matrix(self.translations[0], self.quaternions[0])
        stamps = self.stamps
        k = int(np.searchsorted(stamps, stamp_ns))
        before = k - 1 if k > 0 else None
        after = k if k < len(stamps) else None
        nearest = min(abs(stamps[i] - stamp_ns) for i in (before, after) if i is not None)
        if nearest > tolerance_ns:
            return None
        if before is None or after is None or stamps[after] == stamps[before]:
            i = after if before is None else before
            return matrix(self.translations[i], self.quaternions[i])
        u = (stamp_ns - stamps[before]) / (stamps[after] - stamps[before])
        t = (1 - u) * self.translations[before] + u * self.translations[after]
        return matrix(t, _slerp(self.quaternions[before], self.quaternions[after], u))


class TransformTree:
    """Every recorded transform, keyed by (parent, child), with chains between frames."""

    def __init__(self) -> None:
        self.tracks: dict[tuple[str, str], PoseTrack] = {}

    def track(self, parent: str, child: str, source: str, static: bool = False) -> PoseTrack:
        """The track parent <- child, created on first use."""
        key = (parent, child)
        if key not in self.tracks:
            self.tracks[key] = PoseTrack(parent, child, source, static)
        return self.tracks[key]

    @property
    def frames(self) -> list[str]:
        """Every frame named by a transform, sorted."""
        return sorted({f for key in self.tracks for f in key})

    def roots(self) -> list[str]:
        """Frames that are never a child (the world frames of the recorded trees)."""
        children = {c for _, c in self.tracks}
        return sorted({p for p, _ in self.tracks} - children)

    def reachable(self, frame: str) -> list[str]:
        """Frames connected to ``frame`` through any chain of transforms."""
        return sorted(self._paths(frame))

    def _paths(self, start: str) -> dict[str, list[tuple[str, str, bool]]]:
        """Breadth-first: per reachable frame, the edges from ``start`` (key, forward)."""
        neighbours: dict[str, list[tuple[str, tuple[str, str], bool]]] = {}
        for parent, child in self.tracks:
            neighbours.setdefault(parent, []).append((child, (parent, child), True))
            neighbours.setdefault(child, []).append((parent, (parent, child), False))
        paths: dict[str, list] = {start: []}
        queue = deque([start])
        while queue:
            here = queue.popleft()
            for there, key, forward in neighbours.get(here, []):
                if there not in paths:
                    paths[there] = [*paths[here], (*key, forward)]
                    queue.append(there)
        return paths

    def chain(self, world: str, target: str) -> list[tuple[str, str, bool]]:
        """The edges from ``world`` to ``target`` ((parent, child, forward) each).

        Raises:
            InputError: the frames are not connected (naming what ``world`` reaches).
        """
        paths = self._paths(world)
        if target not in paths:
            raise InputError(f"the TF chain from {world!r} to {target!r} does not connect: "
                             f"{world!r} reaches {sorted(paths)}; the recorded frames are "
                             f"{self.frames}")
        return paths[target]

    def lookup(self, chain: list[tuple[str, str, bool]], stamp_ns: int,
               tolerance_ns: int) -> np.ndarray | None:
        """world <- target along ``chain`` at ``stamp_ns``; None when a dynamic link has no
        sample within ``tolerance_ns``."""
        out = np.eye(4)
        for parent, child, forward in chain:
            t = self.tracks[(parent, child)].at(stamp_ns, tolerance_ns)
            if t is None:
                return None
            out = out @ (t if forward else np.linalg.inv(t))
        return out
