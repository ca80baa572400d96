"""Overlap regions between consecutive frames (docs/design.md §3).

In the simulator the region comes from the action alone, through a pinhole camera and an
assumed scene depth; on a real robot it comes from a homography between the two images
(feature matches + RANSAC). A region is a rectangle ``x0, y0, x1, y1`` in each frame's own
pixel coordinates.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from eal.actions import Action
from eal.camera import Camera, Region
from eal.errors import InputError

__all__ = ["HomographyOverlap", "action_regions", "homography_overlap", "homography_regions"]


def _rotation_keep(size: float, focal: float, fov_deg: float, turn_deg: float) -> float | None:
    """Pixels kept on the side the camera turns to: ``size/2 + f tan(fov/2 - turn)``."""
    half = math.radians(fov_deg) / 2.0
    turn = math.radians(turn_deg)
    if turn >= 2 * half:
        return None
    return min(size, max(0.0, size / 2.0 + focal * math.tan(half - turn)))


def action_regions(
    action: int,
    camera: Camera,
    *,
    rotate_deg: float = 45.0,
    pitch_deg: float = 30.0,
    step_m: float = 0.25,
    depth_m: float = 1.5,
) -> tuple[Region, Region] | None:
    """The overlap of the frames before (A) and after (B) ``action``, from the action alone.

    Args:
        action: an action id 0..7 (see :class:`eal.Action`).
        camera: the pinhole camera of both frames.
        rotate_deg, pitch_deg, step_m: the lattice's yaw step, pitch step and grid step.
        depth_m: the assumed scene depth ``D`` for moves.

    Returns:
        ``(region_a, region_b)``, or ``None`` when the frames do not overlap.
    """
    if depth_m <= 0 or step_m < 0 or not math.isfinite(depth_m):
        raise InputError(f"overlap: depth_m must be > 0 and step_m >= 0, got {depth_m}, {step_m}")
    try:
        act = Action(int(action))
    except ValueError:
        raise InputError(f"overlap: {action!r} is not an action id 0..7") from None
    w, h = float(camera.width), float(camera.height)
    full = camera.full
    if act in (Action.ROTATE_LEFT, Action.ROTATE_RIGHT):
        keep = _rotation_keep(w, camera.fx, camera.hfov_deg, rotate_deg)
        if keep is None:
            return None
        left, right = (0.0, 0.0, keep, h), (w - keep, 0.0, w, h)
        # Turning left, A's left part reappears on B's right.
        return (left, right) if act is Action.ROTATE_LEFT else (right, left)
    if act in (Action.LOOK_UP, Action.LOOK_DOWN):
        keep = _rotation_keep(h, camera.fy, camera.vfov_deg, pitch_deg)
        if keep is None:
            return None
        top, bottom = (0.0, 0.0, w, keep), (0.0, h - keep, w, h)
        return (top, bottom) if act is Action.LOOK_UP else (bottom, top)
    if act in (Action.MOVE_AHEAD, Action.MOVE_BACK):
        scale = (depth_m - step_m) / depth_m
        if scale <= 0:
            return None
        mx, my = w * (1 - scale) / 2, h * (1 - scale) / 2
        centre = (mx, my, w - mx, h - my)
        return (centre, full) if act is Action.MOVE_AHEAD else (full, centre)
    shift = camera.fx * step_m / depth_m
    if shift >= w:
        return None
    # Strafing left, the scene slides right in B.
    low, high = (0.0, 0.0, w - shift, h), (shift, 0.0, w, h)
    return (low, high) if act is Action.MOVE_LEFT else (high, low)


@dataclass(frozen=True)
class HomographyOverlap:
    """The overlap of two real frames found by a homography ``H`` mapping A's pixels to B's."""

    region_a: Region
    region_b: Region
    homography: np.ndarray
    inliers: int


def _gray(image: np.ndarray, name: str) -> np.ndarray:
    import cv2

    arr = np.asarray(image)
    if arr.dtype != np.uint8 or arr.ndim not in (2, 3) or (arr.ndim == 3 and arr.shape[2] != 3):
        raise InputError(f"{name}: expected a uint8 (H, W) or (H, W, 3) image, got "
                         f"{arr.dtype} {arr.shape}")
    return arr if arr.ndim == 2 else cv2.cvtColor(arr, cv2.COLOR_RGB2GRAY)


def _region_in(quad: np.ndarray, width: int, height: int) -> Region | None:
    """The bounding rectangle of ``quad`` (4 x 2) intersected with the frame, or None."""
    import cv2

    frame = np.array([[0, 0], [width, 0], [width, height], [0, height]], np.float32)
    quad = quad.astype(np.float32)
    if not cv2.isContourConvex(quad.reshape(-1, 1, 2)):
        return None
    area, inter = cv2.intersectConvexConvex(quad, frame)
    if inter is None or area <= 1e-3 * width * height:
        return None
    pts = inter.reshape(-1, 2)
    x0, y0 = np.clip(pts.min(axis=0), 0, [width, height])
    x1, y1 = np.clip(pts.max(axis=0), 0, [width, height])
    return (float(x0), float(y0), float(x1), float(y1))


def homography_overlap(
    image_a: np.ndarray,
    image_b: np.ndarray,
    *,
    n_features: int = 2000,
    min_inliers: int = 15,
    ransac_px: float = 4.0,
) -> HomographyOverlap | None:
    """Overlap of two frames by ORB matches and a RANSAC homography.

    Args:
        image_a, image_b: uint8 ``(H, W, 3)`` RGB or ``(H, W)`` gray frames.

    Returns:
        The overlap, or ``None`` when matching fails (too few inliers, a degenerate or
        orientation-reversing homography, no overlap): callers skip such a pair and count it.
    """
    import cv2

    gray_a, gray_b = _gray(image_a, "image_a"), _gray(image_b, "image_b")
    orb = cv2.ORB_create(nfeatures=n_features)
    kp_a, des_a = orb.detectAndCompute(gray_a, None)
    kp_b, des_b = orb.detectAndCompute(gray_b, None)
    if des_a is None or des_b is None or len(kp_a) < min_inliers or len(kp_b) < min_inliers:
        return None
    matcher = cv2.BFMatcher(cv2.NORM_HAMMING, crossCheck=True)
    matches = matcher.match(des_a, des_b)
    if len(matches) < min_inliers:
        return None
    src = np.float32([kp_a[m.queryIdx].pt for m in matches])
    dst = np.float32([kp_b[m.trainIdx].pt for m in matches])
    hom, mask = cv2.findHomography(src, dst, cv2.RANSAC, ransac_px)
    if hom is None or mask is None or int(mask.sum()) < min_inliers:
        return None
    det = float(np.linalg.det(hom[:2, :2]))
    if not np.all(np.isfinite(hom)) or det <= 1e-3 or det >= 1e3:
        return None
    ha, wa = gray_a.shape
    hb, wb = gray_b.shape
    corners_a = np.float32([[0, 0], [wa, 0], [wa, ha], [0, ha]]).reshape(-1, 1, 2)
    corners_b = np.float32([[0, 0], [wb, 0], [wb, hb], [0, hb]]).reshape(-1, 1, 2)
    try:
        inverse = np.linalg.inv(hom)
    except np.linalg.LinAlgError:
        return None
    region_b = _region_in(cv2.perspectiveTransform(corners_a, hom).reshape(4, 2), wb, hb)
    region_a = _region_in(cv2.perspectiveTransform(corners_b, inverse).reshape(4, 2), wa, ha)
    if region_a is None or region_b is None:
        return None
    return HomographyOverlap(region_a, region_b, hom, int(mask.sum()))


def homography_regions(
    frames: Sequence[np.ndarray], pairs: np.ndarray, **kwargs: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, int]:
    """Homography overlaps of frame pairs, for :func:`eal.discrepancy_batch`.

    Args:
        frames: uint8 images; pairs: int ``(P, 2)`` frame indices; kwargs: passed to
            :func:`homography_overlap`.

    Returns:
        ``(pairs_kept, regions_a, regions_b, kept, skipped)``: the int64 ``(K, 2)`` pairs whose
        matching succeeded, their float64 ``(K, 4)`` regions, the bool ``(P,)`` mask of kept
        pairs, and how many were skipped (never an exception for a failed match).
    """
    pairs = np.asarray(pairs, np.int64).reshape(-1, 2)
    kept = np.zeros(len(pairs), bool)
    ra, rb = [], []
    for k, (i, j) in enumerate(pairs):
        overlap = homography_overlap(frames[int(i)], frames[int(j)], **kwargs)
        if overlap is not None:
            kept[k] = True
            ra.append(overlap.region_a)
            rb.append(overlap.region_b)
    return (pairs[kept], regions_array(ra), regions_array(rb), kept,
            int(len(pairs) - kept.sum()))


def regions_array(regions: Sequence[Region]) -> np.ndarray:
    """``(P, 4)`` float64 array of regions."""
    return np.asarray(regions, dtype=np.float64).reshape(-1, 4)
