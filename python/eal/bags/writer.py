"""Writes ROS bags with ``rosbags``' own writers (ROS 2 sqlite3 and MCAP, ROS 1): recordings
made in a simulator, for tests, benchmarks and trying ``eal import-bag`` without a robot.

Poses are given in eal's convention (``x``, ``y`` metres, heading in degrees clockwise from
``+y``, camera height ``z``) and written in ROS's (REP 103: yaw counter-clockwise from
``+x``, ``yaw = 90 - heading``), as odometry, stamped poses or TF.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from eal.errors import InputError

__all__ = ["STORAGES", "BagPose", "write_bag"]

STORAGES = ("sqlite3", "mcap", "ros1")


@dataclass(frozen=True)
class BagPose:
    """A camera pose at ``t_ns``: ``x``, ``y``, ``z`` metres, heading degrees clockwise from
    ``+y`` (eal's convention)."""

    t_ns: int
    x: float
    y: float
    z: float
    heading_deg: float


def _ros_quaternion(heading_deg: float) -> tuple[float, float, float, float]:
    yaw = math.radians(90.0 - heading_deg)
    return 0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2)


class _Messages:
    """Builds messages of one typestore (ROS 1 headers carry ``seq``)."""

    def __init__(self, ros1: bool) -> None:
        from rosbags.typesys import Stores, get_types_from_msg, get_typestore

        self.ros1 = ros1
        self.store = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
        if ros1 and "tf2_msgs/msg/TFMessage" not in self.store.types:
            self.store.register(get_types_from_msg("geometry_msgs/TransformStamped[] transforms",
                                                   "tf2_msgs/msg/TFMessage"))
        self.types = self.store.types

    def header(self, t_ns: int, frame: str):
        time = self.types["builtin_interfaces/msg/Time"](sec=t_ns // 1_000_000_000,
                                                          nanosec=t_ns % 1_000_000_000)
        if self.ros1:
            return self.types["std_msgs/msg/Header"](seq=0, stamp=time, frame_id=frame)
        return self.types["std_msgs/msg/Header"](stamp=time, frame_id=frame)

    def serialize(self, msg, msgtype: str) -> bytes:
        return (self.store.serialize_ros1(msg, msgtype) if self.ros1
                else self.store.serialize_cdr(msg, msgtype))

    def pose(self, p: BagPose):
        t = self.types
        qx, qy, qz, qw = _ros_quaternion(p.heading_deg)
        return t["geometry_msgs/msg/Pose"](position=t["geometry_msgs/msg/Point"](x=p.x, y=p.y,
                                                                                  z=p.z),
                                           orientation=t["geometry_msgs/msg/Quaternion"](
                                               x=qx, y=qy, z=qz, w=qw))

    def transform(self, t_ns: int, parent: str, child: str, xyz: Sequence[float],
                  quat: Sequence[float]):
        t = self.types
        return t["geometry_msgs/msg/TransformStamped"](
            header=self.header(t_ns, parent), child_frame_id=child,
            transform=t["geometry_msgs/msg/Transform"](
                translation=t["geometry_msgs/msg/Vector3"](x=xyz[0], y=xyz[1], z=xyz[2]),
                rotation=t["geometry_msgs/msg/Quaternion"](x=quat[0], y=quat[1], z=quat[2],
                                                            w=quat[3])))


def write_bag(path: str | Path, frames: Iterable[tuple],
              poses: Sequence[BagPose], *, storage: str = "sqlite3",
              encoding: str = "rgb8", pose_kind: str = "odometry",
              hfov_deg: float | None = 90.0, image_topic: str = "/camera/image",
              camera_frame: str = "camera", markers: Sequence[int] = (),
              depth: bool = False) -> Path:
    """Writes a bag of ``frames`` and ``poses``.

    ``frames`` are ``(t_ns, uint8 (H, W, 3) RGB)``, streamed, or ``(t_ns, rgb, stamp_ns)``
    when the header's stamp differs from the bag's receive time ``t_ns``.

    Args:
        storage: ``sqlite3`` or ``mcap`` (ROS 2 folders) or ``ros1`` (a ``.bag`` file).
        encoding: ``rgb8``, ``bgr8``, ``mono8`` (``sensor_msgs/Image``) or ``jpeg``, ``png``
            (``CompressedImage``).
        pose_kind: ``odometry`` (``/odom``, ``odom -> camera``), ``pose`` (``/pose``,
            ``PoseStamped`` in ``map``) or ``tf`` (``/tf`` ``map -> base_link`` and a
            ``/tf_static`` ``base_link -> camera`` at 0.1 m forward).
        hfov_deg: writes ``/camera/camera_info`` with this field of view (None: none).
        markers: stamps of ``std_msgs/Empty`` messages on ``/trajectory_start``.
        depth: also writes ``/camera/depth`` (16UC1, millimetres) with each frame: ten times
            its red channel, so that a reader can check which depth went with which frame.

    Returns:
        The bag's path.
    """
    import cv2
    from rosbags.rosbag1 import Writer as Writer1
    from rosbags.rosbag2 import StoragePlugin
    from rosbags.rosbag2 import Writer as Writer2

    if storage not in STORAGES:
        raise InputError(f"write_bag: storage must be one of {STORAGES}, got {storage!r}")
    path = Path(path)
    ros1 = storage == "ros1"
    m = _Messages(ros1)
    t = m.types
    writer = Writer1(path) if ros1 else Writer2(
        path, version=9, storage_plugin=StoragePlugin.MCAP if storage == "mcap"
        else StoragePlugin.SQLITE3)
    compressed = encoding in ("jpeg", "png")
    image_type = "sensor_msgs/msg/CompressedImage" if compressed else "sensor_msgs/msg/Image"
    with writer:
        def connection(topic: str, msgtype: str):
            return writer.add_connection(topic, msgtype, typestore=m.store)

        images = connection(image_topic, image_type)
        info = connection("/camera/camera_info", "sensor_msgs/msg/CameraInfo") \
            if hfov_deg is not None else None
        pose_topic = {"odometry": ("/odom", "nav_msgs/msg/Odometry"),
                      "pose": ("/pose", "geometry_msgs/msg/PoseStamped"),
                      "tf": ("/tf", "tf2_msgs/msg/TFMessage")}[pose_kind]
        pose_conn = connection(*pose_topic)
        marker_conn = connection("/trajectory_start", "std_msgs/msg/Empty") if markers else None
        depth_conn = connection("/camera/depth", "sensor_msgs/msg/Image") if depth else None
        events: list[tuple[int, int, object]] = []  # (t, order, payload) for the small topics
        if pose_kind == "tf":
            static = connection("/tf_static", "tf2_msgs/msg/TFMessage")
            first = poses[0].t_ns if poses else 0
            msg = t["tf2_msgs/msg/TFMessage"](transforms=[m.transform(
                first, "base_link", camera_frame, (0.1, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0))])
            writer.write(static, first, m.serialize(msg, "tf2_msgs/msg/TFMessage"))
        for p in poses:
            if pose_kind == "odometry":
                cov = np.zeros(36, np.float64)
                msg = t["nav_msgs/msg/Odometry"](
                    header=m.header(p.t_ns, "odom"), child_frame_id=camera_frame,
                    pose=t["geometry_msgs/msg/PoseWithCovariance"](pose=m.pose(p),
                                                                   covariance=cov),
                    twist=t["geometry_msgs/msg/TwistWithCovariance"](
                        twist=t["geometry_msgs/msg/Twist"](
                            linear=t["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0),
                            angular=t["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0)),
                        covariance=cov))
            elif pose_kind == "pose":
                msg = t["geometry_msgs/msg/PoseStamped"](header=m.header(p.t_ns, "map"),
                                                        pose=m.pose(p))
            else:  # the body 0.1 m behind the camera, on its heading
                h = math.radians(p.heading_deg)
                body = (p.x - 0.1 * math.sin(h), p.y - 0.1 * math.cos(h), p.z)
                msg = t["tf2_msgs/msg/TFMessage"](transforms=[m.transform(
                    p.t_ns, "map", "base_link", body, _ros_quaternion(p.heading_deg))])
            events.append((p.t_ns, 0, (pose_conn, m.serialize(msg, pose_topic[1]))))
        for k in markers:
            events.append((int(k), 1, (marker_conn, m.serialize(t["std_msgs/msg/Empty"](),
                                                                "std_msgs/msg/Empty"))))
        events.sort(key=lambda e: (e[0], e[1]))
        queue = iter(events)
        pending = next(queue, None)
        info_written = False
        for item in frames:
            t_ns, rgb = item[0], item[1]
            stamp = item[2] if len(item) > 2 else t_ns
            while pending is not None and pending[0] <= t_ns:  # the bag in time order
                writer.write(pending[2][0], pending[0], pending[2][1])
                pending = next(queue, None)
            h, w = rgb.shape[:2]
            if info is not None and not info_written:
                f = w / (2 * math.tan(math.radians(hfov_deg) / 2))  # type: ignore[arg-type]
                k = [f, 0.0, w / 2, 0.0, f, h / 2, 0.0, 0.0, 1.0]
                fields = {"D" if ros1 else "d": np.zeros(5), "K" if ros1 else "k": np.array(k),
                          "R" if ros1 else "r": np.eye(3).ravel(),
                          "P" if ros1 else "p": np.array([f, 0, w / 2, 0, 0, f, h / 2, 0, 0, 0,
                                                          1, 0], np.float64)}
                roi = t["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0,
                                                             width=0, do_rectify=False)
                msg = t["sensor_msgs/msg/CameraInfo"](
                    header=m.header(t_ns, camera_frame), height=h, width=w,
                    distortion_model="plumb_bob", binning_x=0, binning_y=0, roi=roi, **fields)
                writer.write(info, t_ns, m.serialize(msg, "sensor_msgs/msg/CameraInfo"))
                info_written = True
            if compressed:
                ok, data = cv2.imencode(f".{'jpg' if encoding == 'jpeg' else 'png'}",
                                        cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
                if not ok:
                    raise InputError(f"write_bag: cannot encode a frame as {encoding}")
                msg = t[image_type](header=m.header(stamp, camera_frame), format=encoding,
                                    data=np.asarray(data, np.uint8).ravel())
            else:
                pixels = {"rgb8": rgb, "bgr8": rgb[:, :, ::-1],
                          "mono8": cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)[:, :, None]}[encoding]
                pixels = np.ascontiguousarray(pixels)
                msg = t[image_type](header=m.header(stamp, camera_frame), height=h, width=w,
                                    encoding=encoding, is_bigendian=0,
                                    step=w * pixels.shape[2], data=pixels.ravel())
            writer.write(images, t_ns, m.serialize(msg, image_type))
            if depth_conn is not None:
                mm = np.ascontiguousarray(rgb[:, :, 0].astype("<u2") * 10)
                msg = t["sensor_msgs/msg/Image"](header=m.header(stamp, camera_frame), height=h,
                                                 width=w, encoding="16UC1", is_bigendian=0,
                                                 step=2 * w, data=mm.view(np.uint8).ravel())
                writer.write(depth_conn, t_ns, m.serialize(msg, "sensor_msgs/msg/Image"))
        while pending is not None:
            writer.write(pending[2][0], pending[0], pending[2][1])
            pending = next(queue, None)
    return path
