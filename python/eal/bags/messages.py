"""The ROS messages a bag import reads, decoded to numpy: images (``sensor_msgs/Image``,
``sensor_msgs/CompressedImage``), camera intrinsics (``sensor_msgs/CameraInfo``) and poses
(``nav_msgs/Odometry``, ``geometry_msgs/PoseStamped``, ``tf2_msgs/TFMessage``).

Messages are the objects ``rosbags`` deserialises; ROS 1 and ROS 2 spell a few fields
differently (``K`` / ``k``), which :func:`field` hides.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from eal.errors import InputError

__all__ = ["CAMERA_INFO_TYPES", "COLOR_ENCODINGS", "DEPTH_ENCODINGS", "IMAGE_TYPES",
           "POSE_TYPES", "TF_TYPES", "CameraIntrinsics", "decode_depth", "decode_image",
           "field", "stamp_ns"]

IMAGE_TYPES = ("sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage")
CAMERA_INFO_TYPES = ("sensor_msgs/msg/CameraInfo",)
POSE_TYPES = ("nav_msgs/msg/Odometry", "geometry_msgs/msg/PoseStamped")
TF_TYPES = ("tf2_msgs/msg/TFMessage", "tf/msg/tfMessage")
COLOR_ENCODINGS = ("rgb8", "bgr8", "rgba8", "bgra8", "mono8")
DEPTH_ENCODINGS = ("16UC1", "mono16", "32FC1")


def field(msg: object, name: str) -> object:
    """``msg.name``, or its ROS 1 upper-case spelling (CameraInfo's ``K``, ``D``, ``P``)."""
    if hasattr(msg, name):
        return getattr(msg, name)
    return getattr(msg, name.upper())


def stamp_ns(header: object) -> int:
    """The header's stamp in int64 nanoseconds."""
    stamp = header.stamp  # type: ignore[attr-defined]
    sec = getattr(stamp, "sec", None)
    nsec = getattr(stamp, "nanosec", getattr(stamp, "nsec", 0))
    return int(sec) * 1_000_000_000 + int(nsec)


def _where(topic: str, t_ns: int) -> str:
    return f"topic {topic!r} at t = {t_ns / 1e9:.3f} s"


def _raw_pixels(msg: object, channels: int, dtype: np.dtype, topic: str,
                t_ns: int) -> np.ndarray:
    h, w = int(msg.height), int(msg.width)  # type: ignore[attr-defined]
    step = int(msg.step)  # type: ignore[attr-defined]
    data = np.asarray(msg.data, np.uint8)  # type: ignore[attr-defined]
    row = w * channels * dtype.itemsize
    if h <= 0 or w <= 0 or step < row or data.size < step * h:
        raise InputError(f"{_where(topic, t_ns)}: a {w}x{h} image with step {step} holds "
                         f"{data.size} bytes (expected {step * h})")
    rows = data[:step * h].reshape(h, step)[:, :row]
    big = bool(getattr(msg, "is_bigendian", 0))
    pixels = np.ascontiguousarray(rows).view(dtype.newbyteorder(">" if big else "<"))
    return pixels.reshape(h, w, channels).astype(dtype.newbyteorder("="))


def decode_image(msg: object, msgtype: str, topic: str, t_ns: int) -> np.ndarray:
    """uint8 RGB ``(H, W, 3)`` of an image message.

    Raises:
        InputError: an encoding other than rgb8, bgr8, rgba8, bgra8 and mono8 (raw) or JPEG
            and PNG (compressed), or data that does not decode; the message names the topic
            and time.
    """
    import cv2

    if msgtype == "sensor_msgs/msg/CompressedImage":
        fmt = str(msg.format).lower()  # type: ignore[attr-defined]
        if not any(k in fmt for k in ("jpeg", "jpg", "png")) and fmt:
            raise InputError(f"{_where(topic, t_ns)}: compressed format {fmt!r} is not JPEG "
                             f"or PNG")
        data = np.asarray(msg.data, np.uint8)  # type: ignore[attr-defined]
        bgr = cv2.imdecode(data, cv2.IMREAD_COLOR)
        if bgr is None:
            raise InputError(f"{_where(topic, t_ns)}: the compressed image does not decode")
        return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
    encoding = str(msg.encoding)  # type: ignore[attr-defined]
    if encoding not in COLOR_ENCODINGS:
        raise InputError(f"{_where(topic, t_ns)}: image encoding {encoding!r} is not supported "
                         f"(colour images: {list(COLOR_ENCODINGS)}; give 16-bit depth as "
                         f"--depth-topic)")
    channels = {"mono8": 1, "rgb8": 3, "bgr8": 3, "rgba8": 4, "bgra8": 4}[encoding]
    pixels = _raw_pixels(msg, channels, np.dtype(np.uint8), topic, t_ns)
    if encoding == "mono8":
        return np.repeat(pixels, 3, axis=2)
    rgb = pixels[:, :, :3]
    return np.ascontiguousarray(rgb[:, :, ::-1] if encoding.startswith("bgr") else rgb)


def decode_depth(msg: object, msgtype: str, topic: str, t_ns: int) -> np.ndarray:
    """uint16 ``(H, W)`` depth in millimetres (0: no reading) of a depth image: 16UC1 and
    mono16 as recorded (millimetres by ROS convention), 32FC1 metres converted, a
    compressed PNG read as 16-bit."""
    import cv2

    if msgtype == "sensor_msgs/msg/CompressedImage":
        data = np.asarray(msg.data, np.uint8)  # type: ignore[attr-defined]
        # compressedDepth prefixes a 12-byte header before the PNG.
        start = max(bytes(data[:64]).find(b"\x89PNG"), 0)
        depth = cv2.imdecode(data[start:], cv2.IMREAD_UNCHANGED)
        if depth is None or depth.dtype != np.uint16 or depth.ndim != 2:
            raise InputError(f"{_where(topic, t_ns)}: the compressed depth image is not a "
                             f"16-bit single-channel PNG")
        return depth
    encoding = str(msg.encoding)  # type: ignore[attr-defined]
    if encoding not in DEPTH_ENCODINGS:
        raise InputError(f"{_where(topic, t_ns)}: depth encoding {encoding!r} is not one of "
                         f"{list(DEPTH_ENCODINGS)}")
    if encoding == "32FC1":
        metres = _raw_pixels(msg, 1, np.dtype(np.float32), topic, t_ns)[:, :, 0]
        mm = np.where(np.isfinite(metres), metres * 1000.0, 0.0)
        return np.clip(np.round(mm), 0, 65535).astype(np.uint16)
    return _raw_pixels(msg, 1, np.dtype(np.uint16), topic, t_ns)[:, :, 0]


@dataclass(frozen=True)
class CameraIntrinsics:
    """A ``sensor_msgs/CameraInfo``: size in pixels, fields of view from the focal lengths,
    and the distortion as recorded (model name and coefficients)."""

    width: int
    height: int
    hfov_deg: float
    vfov_deg: float
    distortion_model: str
    distortion: tuple[float, ...]

    @classmethod
    def from_message(cls, msg: object, topic: str, t_ns: int) -> CameraIntrinsics:
        k = np.asarray(field(msg, "k"), np.float64).ravel()
        w, h = int(msg.width), int(msg.height)  # type: ignore[attr-defined]
        if k.size != 9 or not np.all(np.isfinite(k)) or k[0] <= 0 or k[4] <= 0 \
                or w <= 0 or h <= 0:
            raise InputError(f"{_where(topic, t_ns)}: camera info without a usable size and "
                             f"focal length (width {w}, height {h}, K {k.tolist()})")
        hfov = float(np.degrees(2 * np.arctan(w / (2 * k[0]))))
        vfov = float(np.degrees(2 * np.arctan(h / (2 * k[4]))))
        d = tuple(float(v) for v in np.asarray(field(msg, "d"), np.float64).ravel())
        return cls(w, h, hfov, vfov, str(msg.distortion_model), d)  # type: ignore[attr-defined]
