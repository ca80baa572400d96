"""``eal import-bag``: a robot's ROS bag (ROS 1 ``.bag``, ROS 2 sqlite3 or MCAP) to a replay
dataset (``eal-replay/1``), streamed a message at a time.

The import reads the bag twice: first the small topics (camera info, poses, TF, split
markers), then the images, each decoded, given the camera's pose interpolated at its stamp,
downsampled (the paper's 3 Hz), cut into trajectories and written at once, so a bag larger
than memory imports. Everything is written into a temporary folder beside ``out`` and renamed
when complete: an interrupted or failed import leaves no dataset behind.

Conventions (written into the dataset's ``source``): poses keep the bag's world frame ``x``,
``y`` in metres; the heading is eal's (degrees clockwise from the world's ``+y`` axis, so
``heading = 90 - ROS yaw``, with ROS's yaw counter-clockwise from ``+x``); the body height
is the camera's ``z`` binned by thresholds.
"""

from __future__ import annotations

import json
import shutil
import tempfile
from collections.abc import Sequence
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np

from eal.bags.messages import (
    CAMERA_INFO_TYPES,
    IMAGE_TYPES,
    POSE_TYPES,
    TF_TYPES,
    CameraIntrinsics,
    decode_depth,
    decode_image,
    stamp_ns,
)
from eal.bags.options import BagImportError, BagImportOptions, BagImportSummary
from eal.bags.topics import listing, messages, open_reader, pick_topic, reader_errors
from eal.bags.trajectories import Trajectories, pose_of, write_image
from eal.bags.transforms import TransformTree
from eal.envs.replay.dataset import REPLAY_FORMAT
from eal.envs.replay.validation import load_replay
from eal.errors import InputError

__all__ = ["import_bag"]


@dataclass
class _Poses:
    """Pass 1's result: the TF tree (pose topics included), camera info, split markers."""

    tree: TransformTree
    intrinsics: CameraIntrinsics | None
    markers: list[int]
    pose_frames: tuple[str, str] | None  # (world, child) of a pose topic


def _vector(v: object) -> np.ndarray:
    return np.array([v.x, v.y, v.z], np.float64)  # type: ignore[attr-defined]


def _quat(q: object) -> np.ndarray:
    return np.array([q.x, q.y, q.z, q.w], np.float64)  # type: ignore[attr-defined]


def _first_pass(reader, pose_topic: str, tf_topics: Sequence[str], info_topic: str | None,
                split_topic: str | None, progress) -> _Poses:
    tree = TransformTree()
    intrinsics = None
    markers: list[int] = []
    pose_frames = None
    topics = [t for t in (pose_topic, *tf_topics, info_topic, split_topic) if t]
    for topic, msgtype, t_ns, msg in messages(reader, list(dict.fromkeys(topics))):
        progress.update(1)
        if topic == split_topic:
            markers.append(t_ns)
        if topic == info_topic and intrinsics is None:
            intrinsics = CameraIntrinsics.from_message(msg, topic, t_ns)
        if msgtype in TF_TYPES:
            static = topic.endswith("tf_static")
            for tf in msg.transforms:  # type: ignore[attr-defined]
                parent, child = tf.header.frame_id.lstrip("/"), tf.child_frame_id.lstrip("/")
                tree.track(parent, child, f"topic {topic!r}", static).add(
                    stamp_ns(tf.header), _vector(tf.transform.translation),
                    _quat(tf.transform.rotation))
        elif topic == pose_topic and msgtype in POSE_TYPES:
            parent = msg.header.frame_id.lstrip("/") or "world"  # type: ignore[attr-defined]
            child = (getattr(msg, "child_frame_id", "") or "").lstrip("/") \
                or f"pose:{topic}"
            pose = msg.pose.pose if msgtype == "nav_msgs/msg/Odometry" else msg.pose  # type: ignore[attr-defined]
            pose_frames = (parent, child)
            tree.track(parent, child, f"topic {topic!r}").add(
                stamp_ns(msg.header), _vector(pose.position),  # type: ignore[attr-defined]
                _quat(pose.orientation))
    return _Poses(tree, intrinsics, sorted(markers), pose_frames)


def _camera_chain(poses: _Poses, options: BagImportOptions, image_frame: str,
                  notes: list[str]) -> tuple[list, str, str]:
    """The chain world -> camera, and the two frames' names."""
    tree = poses.tree
    camera = (options.camera_frame or image_frame or "").lstrip("/")
    if poses.pose_frames is not None:
        world = options.world_frame or poses.pose_frames[0]
        # A named camera frame must connect (chain raises, naming the frames); the images'
        # own frame may not, and then the pose message's child stands in for it.
        if camera:
            try:
                return tree.chain(world, camera), world, camera
            except InputError:
                if options.camera_frame is not None:
                    raise
        child = poses.pose_frames[1]
        notes.append(f"no TF from {child!r} to the camera frame {camera or '(none)'!r}: the "
                     f"camera's pose is taken as {child!r}'s")
        return tree.chain(world, child), world, child
    if not tree.tracks:
        raise BagImportError("import-bag: the bag records no poses (no Odometry, PoseStamped "
                             "or TF messages on the chosen topics)")
    if not camera:
        raise BagImportError(f"import-bag: the images have no frame_id; name the camera's TF "
                             f"frame with --camera-frame (frames: {tree.frames})")
    if options.world_frame is not None:
        world = options.world_frame
    else:
        roots = [r for r in tree.roots() if camera in tree.reachable(r)]
        if not roots:
            raise BagImportError(f"import-bag: the camera frame {camera!r} is not in the TF "
                                 f"tree; frames: {tree.frames}")
        world = roots[0]
    return tree.chain(world, camera), world, camera


def _attach_depth(reader, topic: str, trajectories: list[dict], root: Path,
                  tolerance_ns: int, summary: BagImportSummary, progress) -> None:
    """Pass 3: each kept frame's nearest depth image within the tolerance."""
    stamps = np.asarray([t for r in trajectories for t in r["stamps_ns"]], np.int64)
    where = [(i, k) for i, r in enumerate(trajectories) for k in range(len(r["frames"]))]
    order = np.argsort(stamps, kind="stable")
    sorted_stamps = stamps[order]
    best = np.full(len(stamps), tolerance_ns + 1, np.int64)
    for r in trajectories:
        r["depth"] = [None] * len(r["frames"])
    # Each frame's closest message so far waits, undecoded, until the messages' stamps have
    # passed the frame's tolerance window: one depth image decoded and written per frame
    # (a later, closer message after all, from unordered stamps, is written over it).
    pending: dict[int, tuple[object, str, int]] = {}

    def write(f: int, msg: object, msgtype: str, t_ns: int) -> None:
        i, k = where[f]
        rel = f"images/t{i:03d}/{k:04d}-depth.png"
        write_image(root / rel, decode_depth(msg, msgtype, topic, t_ns))
        trajectories[i]["depth"][k] = rel

    for _, msgtype, t_bag, msg in messages(reader, [topic]):
        progress.update(1)
        t_ns = stamp_ns(msg.header) or t_bag  # type: ignore[attr-defined]
        j = int(np.searchsorted(sorted_stamps, t_ns))
        for c in (j - 1, j):
            if 0 <= c < len(order) and abs(int(sorted_stamps[c]) - t_ns) < best[order[c]]:
                f = int(order[c])
                best[f] = abs(int(sorted_stamps[c]) - t_ns)
                pending[f] = (msg, msgtype, t_ns)
        for f in [f for f in pending if stamps[f] + tolerance_ns < t_ns]:
            write(f, *pending.pop(f))
    for f, waiting in pending.items():
        write(f, *waiting)
    missing = int((best > tolerance_ns).sum())
    if missing:  # the frames stay; they have no depth (null)
        summary.dropped["no depth within tolerance"] += missing


def import_bag(bag: str | Path, out: str | Path, options: BagImportOptions | None = None, *,
               heldout: str | Path | None = None, pretrain: str | Path | None = None,
               class_map: dict[str, str] | None = None,
               progress: bool = True) -> BagImportSummary:
    """Imports a ROS bag as a replay dataset in ``out`` (a new folder).

    Args:
        bag: a ROS 1 ``.bag`` file or a ROS 2 bag folder (sqlite3 or MCAP storage).
        out: the dataset folder to create (it must not exist, or be empty).
        options: topics, frames, rates and lattice (:class:`BagImportOptions`).
        heldout, pretrain: labelled frames (a COCO file or a Label Studio JSON export, images
            beside it) for the evaluation and the initial detector; without ``heldout`` the
            dataset gets one with ``eal label`` before a run.
        class_map: label names renamed on reading (``{"mug": "cup"}``).
        progress: show progress bars.

    Returns:
        What was kept and dropped (:class:`BagImportSummary`). The dataset passes
        :func:`eal.envs.replay.load_replay`; without ``heldout`` it has no evaluation set
        yet (``"heldout": null``; ``eal label`` makes one).

    Raises:
        BagImportError: (an :class:`eal.InputError`) a missing topic, an unsupported
            encoding, no pose near any frame, stamps going backwards, a damaged bag, a TF
            chain that does not connect, a label naming an unknown class; nothing is
            written.
    """
    from tqdm.auto import tqdm

    from eal.envs.replay.labels import copy_labelled_set, label_names

    options = options or BagImportOptions()
    options.check()
    bag, out = Path(bag), Path(out)
    if out.is_symlink() or (out.exists() and (not out.is_dir() or any(out.iterdir()))):
        raise BagImportError(f"import-bag: {str(out)!r} exists and is not an empty folder")
    names = list(options.class_names)
    if not names:
        for labels in (heldout, pretrain):
            if labels is not None:
                names += [n for n in label_names(Path(labels), class_map) if n not in names]
    if not names:
        raise BagImportError("import-bag: no class names: give --classes or a labelled set "
                         "(--heldout/--pretrain)")
    out.parent.mkdir(parents=True, exist_ok=True)
    temp = Path(tempfile.mkdtemp(prefix=f".{out.name}.importing-", dir=out.parent))
    summary = BagImportSummary(out)
    try:
        _read_bag(bag, temp, options, names, summary, progress, tqdm)
        labelled = {}
        for name, path in (("heldout", heldout), ("pretrain", pretrain)):
            if path is not None:
                labelled[name] = copy_labelled_set(Path(path), temp, f"images/{name}",
                                                   names, class_map, name)
        meta = json.loads((temp / "dataset.json").read_text())
        meta["heldout"] = "heldout.json" if "heldout" in labelled else None
        meta["pretrain"] = "pretrain.json" if "pretrain" in labelled else None
        for name, value in labelled.items():
            (temp / f"{name}.json").write_text(json.dumps(value))
        (temp / "dataset.json").write_text(json.dumps(meta, indent=1))
        load_replay(temp, require_heldout=False)
        if out.exists():
            out.rmdir()
        temp.rename(out)
    except OSError as err:
        # Past the bag's reading: a labelled set or the output folder (full disk, no rights).
        shutil.rmtree(temp, ignore_errors=True)
        raise BagImportError(f"import-bag: {err}") from err
    except BaseException:
        shutil.rmtree(temp, ignore_errors=True)
        raise
    return summary


def _read_bag(bag: Path, temp: Path, options: BagImportOptions, names: list[str],
              summary: BagImportSummary, progress: bool, tqdm) -> None:
    """The bag's frames into ``temp``; what rosbags or its storage raise while opening or
    reading the bag is a :class:`BagImportError` (an error writing into ``temp`` is not the
    bag's: it passes on as it is)."""
    opened = False
    try:
        with open_reader(bag) as reader:
            opened = True
            _import(reader, bag, temp, options, names, summary, progress, tqdm)
    except BagImportError:
        raise
    except reader_errors() as err:
        if isinstance(err, OSError) and err.filename and Path(err.filename).is_relative_to(temp):
            raise
        state = "is damaged or truncated" if opened else "cannot be read as a ROS bag"
        raise BagImportError(f"import-bag: {str(bag)!r} {state} "
                             f"({type(err).__name__}: {err})") from err


def _import(reader, bag: Path, root: Path, options: BagImportOptions, names: list[str],
            summary: BagImportSummary, progress: bool, tqdm) -> None:
    topics = {c.topic: (c.msgtype, int(c.msgcount)) for c in reader.connections}
    image_topic = pick_topic(topics, options.image_topic, IMAGE_TYPES, "image", "--image-topic",
                        exclude=[t for t in topics if "depth" in t.lower()]
                        + ([options.depth_topic] if options.depth_topic else []))
    depth_topic = (pick_topic(topics, options.depth_topic, IMAGE_TYPES, "depth", "--depth-topic")
                   if options.depth_topic else None)
    info_topic = pick_topic(topics, options.camera_info_topic, CAMERA_INFO_TYPES, "camera info",
                       "--camera-info-topic", required=options.hfov_deg is None,
                       exclude=[t for t in topics if "depth" in t.lower()])
    tf_topics = [t for t, (m, _) in topics.items() if m in TF_TYPES]
    if options.pose_topic in ("/tf", "tf"):
        pose_topic = None
        if not tf_topics:
            raise BagImportError("import-bag: --pose-topic /tf, but the bag has no TF topics"
                                 + listing(topics))
    else:
        pose_topic = pick_topic(topics, options.pose_topic, POSE_TYPES, "pose", "--pose-topic",
                           required=not tf_topics)
    if options.split_topic is not None and options.split_topic not in topics:
        raise BagImportError(f"import-bag: split topic {options.split_topic!r} is not in the "
                             f"bag" + listing(topics))
    small = sum(topics[t][1] for t in {pose_topic, info_topic, options.split_topic,
                                       *tf_topics} if t)
    with tqdm(total=small, desc="reading poses", unit="msg", disable=not progress) as bar:
        poses = _first_pass(reader, pose_topic or "", tf_topics, info_topic,
                            options.split_topic, bar)
    if pose_topic is not None and poses.pose_frames is None:  # set by its first message
        raise BagImportError(f"import-bag: pose topic {pose_topic!r} holds no messages")
    notes: list[str] = []
    tolerance_ns = round(options.tolerance_s * 1e9)
    period_ns = 1e9 / options.rate_hz
    trajectories = Trajectories(root, options, poses.markers, summary)
    chain: list | None = None
    axis = options.camera_axis
    width = height = None
    last_stamp: int | None = None
    due: float | None = None
    with tqdm(total=topics[image_topic][1], desc="importing frames", unit="frame",
              disable=not progress) as bar:
        for topic, msgtype, t_bag, msg in messages(reader, [image_topic]):
            bar.update(1)
            summary.frames_read += 1
            t_ns = stamp_ns(msg.header) or t_bag  # type: ignore[attr-defined]
            if last_stamp is not None and t_ns < last_stamp:
                raise BagImportError(f"import-bag: topic {topic!r} at t = {t_ns / 1e9:.3f} s: "
                                     f"stamps go backwards (after {last_stamp / 1e9:.3f} s)")
            if t_ns == last_stamp:
                summary.dropped["repeated stamp"] += 1
                continue
            last_stamp = t_ns
            # A frame up to 2 % of the period early counts as on time (stamp jitter).
            if due is not None and t_ns < due - 0.02 * period_ns:
                summary.downsampled += 1
                continue
            if chain is None:
                frame_id = msg.header.frame_id  # type: ignore[attr-defined]
                chain, world, camera = _camera_chain(poses, options, frame_id, notes)
                if axis == "auto":
                    axis = "z" if "optical" in camera.lower() else "x"
                summary.source.update(world_frame=world, camera_frame=camera,
                                      camera_axis=axis)
            transform = poses.tree.lookup(chain, t_ns, tolerance_ns)
            if transform is None:
                summary.dropped["no pose within tolerance"] += 1
                continue
            image = decode_image(msg, msgtype, topic, t_ns)
            if width is None:
                height, width = image.shape[:2]
            elif image.shape[:2] != (height, width):
                raise BagImportError(f"import-bag: topic {topic!r} at t = {t_ns / 1e9:.3f} s: "
                                     f"a {image.shape[1]}x{image.shape[0]} frame among "
                                     f"{width}x{height} ones")
            pose = pose_of(transform, axis, options.height_thresholds)
            if trajectories.add(t_ns, pose, image):
                summary.frames_kept += 1
            due = t_ns + period_ns if due is None or t_ns >= due + period_ns else due + period_ns
    if summary.frames_kept == 0:
        why = ("no pose within tolerance for any frame"
               if summary.dropped["no pose within tolerance"] else "no frames")
        raise BagImportError(f"import-bag: topic {image_topic!r}: {why} "
                             f"({summary.frames_read} read, tolerance "
                             f"{options.tolerance_s * 1000:.0f} ms)")
    records = trajectories.records
    if depth_topic is not None:
        with tqdm(total=topics[depth_topic][1], desc="matching depth", unit="frame",
                  disable=not progress) as bar:
            _attach_depth(reader, depth_topic, records, root, tolerance_ns, summary, bar)
    kept, files = [], []
    for record in records:
        if len(record["frames"]) < options.min_steps:
            summary.dropped[f"trajectory shorter than {options.min_steps} steps"] += \
                len(record["frames"])
            summary.frames_kept -= len(record["frames"])
            for rel in record["frames"] + [d for d in record.get("depth", []) if d]:
                (root / rel).unlink()
            continue
        # Image folders keep the number a trajectory had when cut; files are renumbered.
        rel = f"trajectories/{len(kept):03d}.json"
        kept.append(record)
        (root / "trajectories").mkdir(exist_ok=True)
        (root / rel).write_text(json.dumps(record))
        files.append(rel)
        summary.trajectory_steps.append(len(record["frames"]))
    if not kept:
        raise BagImportError(f"import-bag: topic {image_topic!r}: every trajectory is shorter "
                             f"than {options.min_steps} steps")
    intr = poses.intrinsics
    if intr is not None and (intr.width, intr.height) != (width, height):
        notes.append(f"camera info says {intr.width}x{intr.height}, the images are "
                     f"{width}x{height}: the field of view is from the camera info")
    camera = {"width": width, "height": height,
              "hfov_deg": round(intr.hfov_deg if intr else options.hfov_deg, 4),  # type: ignore[arg-type]
              "vfov_deg": round(intr.vfov_deg if intr else options.hfov_deg, 4)}  # type: ignore[arg-type]
    if intr is not None:
        camera["distortion"] = {"model": intr.distortion_model,
                                "coefficients": list(intr.distortion)}
    summary.source.update(
        bag=bag.name, image_topic=image_topic, depth_topic=depth_topic,
        camera_info_topic=info_topic, pose_topic=pose_topic or "/tf",
        heading="degrees clockwise from the world frame's +y axis (90 - ROS yaw)",
        options={k: v for k, v in asdict(replace(options, class_names=())).items()
                 if k != "class_names"}, notes=notes)
    meta = {"format": REPLAY_FORMAT, "class_names": names,
            "lattice": {"cell_m": options.cell_m, "yaw_deg": options.yaw_deg,
                        "heights": list(options.heights)},
            "camera": camera, "trajectories": files, "heldout": None, "pretrain": None,
            "source": {"importer": "eal import-bag", **summary.source}}
    (root / "dataset.json").write_text(json.dumps(meta, indent=1))

