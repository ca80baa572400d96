"""eal import-bag and eal label: ROS bags written here by rosbags' own writers (ROS 2 sqlite3
and MCAP, ROS 1) from frames and known poses of an embedded MuJoCo house, imported as replay
datasets; bad bags refused with the topic and time, nothing written."""

from __future__ import annotations

import itertools
import json
import math
import shutil
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("rosbags")
pytest.importorskip("cv2")

from eal.bags import BagImportError, BagImportOptions, bag_topics, import_bag, infer_action
from eal.bags.transforms import PoseTrack, TransformTree, matrix, quaternion
from eal.bags.writer import BagPose, write_bag
from eal.envs.replay import load_replay
from eal.errors import InputError

SECOND = 1_000_000_000
HEIGHTS = {"sit": 0.45, "crouch": 0.65, "stand": 0.9}


def _bag_path(root: Path, storage: str, name: str = "bag") -> Path:
    return root / (f"{name}.bag" if storage == "ros1" else name)


def _random_frames(n: int, rate_hz: float, start: int = SECOND, size=(48, 64), seed=0):
    rng = np.random.default_rng(seed)
    for k in range(n):
        yield int(start + k * SECOND / rate_hz), rng.integers(0, 255, (*size, 3), np.uint8)


def _line_poses(n: int, rate_hz: float, start: int = SECOND) -> list[BagPose]:
    return [BagPose(int(start + k * SECOND / rate_hz), 1.0 + 0.01 * k, 2.0, 0.9, 90.0)
            for k in range(n)]


def _no_partial(parent: Path) -> bool:
    return not list(parent.glob(".*.importing-*"))


# -- The house recording: known poses, lattice actions, rendered frames -----------------------


@pytest.fixture(scope="module")
def house_walk():
    """Two trajectories of 8 steps of the replay recorder's Spot-like pilot in house 1000 (64
    px): ``[(pose dict, action, rgb, ground truth), ...]`` each."""
    pytest.importorskip("mujoco")
    from eal.envs.replay.recorder import _Pilot
    from eal.envs.suite import suite_env

    rng = np.random.default_rng(5)
    walks = []
    with suite_env(1000, image_size=64) as env:
        for _ in range(2):
            pilot = _Pilot(env, rng, 0.15, 10.0)
            steps = []
            for k in range(8):
                action = None if k == 0 else pilot.act()
                rgb, gt = pilot.film()
                steps.append((pilot.pose(), action, rgb, gt))
            walks.append(steps)
    return walks


def _house_bag(path: Path, walks, storage: str, pose_kind: str, encoding: str = "rgb8",
               rate_hz: float = 3.0, gap_s: float = 5.0) -> list[int]:
    """Writes the walks at ``rate_hz``, ``gap_s`` apart; returns the frames' stamps."""
    frames, poses, stamps = [], [], []
    t = SECOND
    for steps in walks:
        for pose, _, rgb, _ in steps:
            frames.append((t, rgb))
            poses.append(BagPose(t, pose["x"], pose["y"], HEIGHTS[pose["height"]],
                                 pose["yaw_deg"]))
            stamps.append(t)
            t += int(SECOND / rate_hz)
        t += int(gap_s * SECOND)
    write_bag(path, frames, poses, storage=storage, pose_kind=pose_kind, encoding=encoding)
    return stamps


@pytest.mark.parametrize("storage,pose_kind,encoding", [
    ("sqlite3", "odometry", "rgb8"), ("mcap", "pose", "bgr8"), ("ros1", "tf", "png"),
    ("sqlite3", "tf", "jpeg")])
def test_a_house_walk_round_trips_through_a_bag(house_walk, tmp_path, storage, pose_kind,
                                                encoding):
    bag = _bag_path(tmp_path, storage)
    _house_bag(bag, house_walk, storage, pose_kind, encoding)
    summary = import_bag(bag, tmp_path / "data", BagImportOptions(class_names=("cup",)),
                         progress=False)
    assert summary.frames_read == summary.frames_kept == 16
    assert summary.trajectory_steps == [8, 8] and summary.splits["time gap"] == 1
    data = load_replay(tmp_path / "data", require_heldout=False)
    assert len(data.trajectories) == 2 and data.camera.width == 64
    assert data.camera.hfov_deg == pytest.approx(90.0, abs=1e-3)
    for steps, trajectory in zip(house_walk, data.trajectories, strict=True):
        record = json.loads((tmp_path / "data" / "trajectories" /
                             f"{trajectory.name}.json").read_text())
        for k, (pose, action, rgb, _) in enumerate(steps):
            got = record["poses"][k]
            assert math.hypot(got["x"] - pose["x"], got["y"] - pose["y"]) < 1e-3
            assert abs((got["yaw_deg"] - pose["yaw_deg"] + 180) % 360 - 180) < 0.1
            assert got["height"] == pose["height"]
            # The pilot moves by lattice actions: each one is recovered from the poses.
            assert record["actions"][k] == action
            frame = data.read_frame(trajectory.frames[k])
            if encoding == "jpeg":
                assert np.abs(frame.astype(int) - rgb).mean() < 12
            else:
                np.testing.assert_array_equal(frame, rgb)


def test_frames_are_downsampled_and_poses_interpolated(tmp_path):
    # 30 Hz frames for 2 s, poses at 100 Hz moving 1 m/s along +x (heading 90: east).
    poses = [BagPose(SECOND + k * SECOND // 100, 0.01 * k, 0.0, 0.9, 90.0) for k in range(230)]
    bag = write_bag(tmp_path / "bag", _random_frames(60, 30.0, start=SECOND + 5_000_000),
                    poses)
    summary = import_bag(bag, tmp_path / "data", BagImportOptions(class_names=("cup",)),
                         progress=False)
    assert summary.frames_kept == 6 and summary.downsampled == 54
    record = json.loads((tmp_path / "data" / "trajectories" / "000.json").read_text())
    # The first frame is 5 ms after a pose sample: halfway to the next (0.005 m on).
    assert record["poses"][0]["x"] == pytest.approx(0.005, abs=1e-6)
    steps = np.diff([p["x"] for p in record["poses"]])
    assert np.allclose(steps, 1 / 3, atol=0.02)  # 3 Hz at 1 m/s
    assert record["actions"][1:] == ["unknown"] * 5  # 0.33 m: more than 2 cells, not one


def test_frames_far_from_every_pose_are_dropped_and_counted(tmp_path):
    bag = write_bag(tmp_path / "bag", _random_frames(30, 10.0), _line_poses(50, 50.0))
    summary = import_bag(bag, tmp_path / "data", BagImportOptions(class_names=("cup",),
                                                                  rate_hz=10.0),
                         progress=False)
    # Poses cover 1.00 to 1.98 s: frames up to 2.03 s are within 50 ms.
    assert summary.frames_kept == 11 and summary.dropped["no pose within tolerance"] == 19


def test_depth_is_kept_beside_its_frame(tmp_path):
    import cv2

    bag = write_bag(tmp_path / "bag", _random_frames(9, 9.0), _line_poses(100, 50.0),
                    storage="mcap", depth=True)
    summary = import_bag(bag, tmp_path / "data", BagImportOptions(
        class_names=("cup",), depth_topic="/camera/depth"), progress=False)
    assert summary.frames_kept == 3 and not summary.dropped
    data = load_replay(tmp_path / "data", require_heldout=False)
    record = json.loads((tmp_path / "data" / "trajectories" / "000.json").read_text())
    for frame, rel in zip(data.trajectories[0].frames, record["depth"], strict=True):
        depth = cv2.imread(str(tmp_path / "data" / rel), cv2.IMREAD_UNCHANGED)
        assert depth.dtype == np.uint16
        np.testing.assert_array_equal(depth, data.read_frame(frame)[:, :, 0].astype(int) * 10)


def test_an_interrupted_import_leaves_nothing(tmp_path, monkeypatch):
    import eal.bags.importer as importer

    bag = write_bag(tmp_path / "bag", _random_frames(9, 3.0), _line_poses(200, 50.0))
    calls = []

    def interrupted(*args):
        calls.append(1)
        if len(calls) == 3:
            raise KeyboardInterrupt
        return original(*args)

    original = importer.decode_image
    monkeypatch.setattr(importer, "decode_image", interrupted)
    with pytest.raises(KeyboardInterrupt):
        import_bag(bag, tmp_path / "data", BagImportOptions(class_names=("cup",)),
                   progress=False)
    assert not (tmp_path / "data").exists() and _no_partial(tmp_path)


def test_markers_and_fixed_lengths_cut_trajectories(tmp_path):
    bag = write_bag(tmp_path / "bag", _random_frames(12, 3.0), _line_poses(250, 50.0),
                    markers=[int(SECOND + 2.1 * SECOND)])
    summary = import_bag(bag, tmp_path / "a", BagImportOptions(
        class_names=("cup",), split_topic="/trajectory_start"), progress=False)
    assert summary.trajectory_steps == [7, 5] and summary.splits["marker"] == 1
    summary = import_bag(bag, tmp_path / "b", BagImportOptions(class_names=("cup",), steps=5),
                         progress=False)
    assert summary.trajectory_steps == [5, 5, 2]
    summary = import_bag(bag, tmp_path / "c", BagImportOptions(class_names=("cup",), steps=5,
                                                               min_steps=3), progress=False)
    assert summary.trajectory_steps == [5, 5]
    assert summary.dropped["trajectory shorter than 3 steps"] == 2
    assert not list((tmp_path / "c").glob("images/t002/*"))


def test_infer_action_names_the_one_lattice_move():
    heights = ("sit", "crouch", "stand")
    start = (1.0, 1.0, 90.0, 2)  # facing +x
    assert infer_action(start, (1.15, 1.0, 90.0, 2), 0.15, 10, heights) == "forward"
    assert infer_action(start, (0.85, 1.0, 90.0, 2), 0.15, 10, heights) == "backward"
    assert infer_action(start, (1.0, 0.85, 90.0, 2), 0.15, 10, heights) == "right"
    assert infer_action(start, (1.0, 1.15, 90.0, 2), 0.15, 10, heights) == "left"
    assert infer_action(start, (1.0, 1.0, 100.0, 2), 0.15, 10, heights) == "rotate_cw"
    assert infer_action(start, (1.0, 1.0, 80.0, 2), 0.15, 10, heights) == "rotate_ccw"
    assert infer_action(start, (1.0, 1.0, 90.0, 0), 0.15, 10, heights) == "sit"
    assert infer_action(start, (1.0, 1.0, 90.0, 2), 0.15, 10, heights) == "unknown"
    assert infer_action(start, (1.15, 1.0, 100.0, 2), 0.15, 10, heights) == "unknown"
    assert infer_action(start, (1.1, 1.1, 90.0, 2), 0.15, 10, heights) == "unknown"
    assert infer_action((0, 0, 355.0, 2), (0, 0, 5.0, 2), 0.15, 10, heights) == "rotate_cw"


def test_transforms_chain_and_interpolate():
    rng = np.random.default_rng(1)
    for _ in range(20):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        t = matrix(rng.normal(size=3), q)
        assert np.allclose(t[:3, :3] @ t[:3, :3].T, np.eye(3))
        assert np.allclose(abs(np.dot(quaternion(t[:3, :3]), q)), 1.0)
    tree = TransformTree()
    track = tree.track("map", "base", "test")
    yaw = lambda deg: (0.0, 0.0, math.sin(math.radians(deg) / 2), math.cos(math.radians(deg) / 2))  # noqa: E731
    track.add(0, np.zeros(3), yaw(0))
    track.add(SECOND, np.array([2.0, 0.0, 0.0]), yaw(90))
    tree.track("base", "camera", "test", static=True).add(0, np.array([0.0, 0.0, 1.0]), yaw(0))
    chain = tree.chain("map", "camera")
    mid = tree.lookup(chain, SECOND // 2, SECOND)
    assert np.allclose(mid[:3, 3], [1.0, 0.0, 1.0])
    assert math.degrees(math.atan2(mid[1, 0], mid[0, 0])) == pytest.approx(45.0)
    # Reversed: the camera -> map chain is the inverse.
    back = tree.lookup(tree.chain("camera", "map"), SECOND // 2, SECOND)
    assert np.allclose(back @ mid, np.eye(4))
    assert tree.lookup(chain, 3 * SECOND, SECOND // 10) is None  # beyond the tolerance
    with pytest.raises(ValueError, match="backwards"):
        track.add(SECOND // 2, np.zeros(3), yaw(0))
    with pytest.raises(ValueError, match="does not connect"):
        tree.chain("map", "elsewhere")
    assert isinstance(track, PoseTrack) and tree.roots() == ["map"]


# -- Bad bags: a typed error naming topic and time, exit code 2, nothing written --------------


def _custom_image_bag(path: Path, encoding: str) -> Path:
    from rosbags.rosbag2 import Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_HUMBLE)
    t = store.types
    with Writer(path, version=9) as writer:
        conn = writer.add_connection("/camera/image", "sensor_msgs/msg/Image", typestore=store)
        odom = writer.add_connection("/pose", "geometry_msgs/msg/PoseStamped", typestore=store)
        header = t["std_msgs/msg/Header"](stamp=t["builtin_interfaces/msg/Time"](
            sec=1, nanosec=500_000_000), frame_id="camera")
        pose = t["geometry_msgs/msg/Pose"](
            position=t["geometry_msgs/msg/Point"](x=0.0, y=0.0, z=0.9),
            orientation=t["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0))
        writer.write(odom, int(1.5 * SECOND), store.serialize_cdr(
            t["geometry_msgs/msg/PoseStamped"](header=header, pose=pose),
            "geometry_msgs/msg/PoseStamped"))
        msg = t["sensor_msgs/msg/Image"](header=header, height=4, width=4, encoding=encoding,
                                         is_bigendian=0, step=8, data=np.zeros(32, np.uint8))
        writer.write(conn, int(1.5 * SECOND), store.serialize_cdr(msg, "sensor_msgs/msg/Image"))
    return path


def _truncated(tmp_path: Path, storage: str) -> Path:
    bag = write_bag(_bag_path(tmp_path, storage, "full"), _random_frames(20, 3.0),
                    _line_poses(400, 50.0), storage=storage)
    if storage == "ros1":
        data = bag.read_bytes()
        cut = tmp_path / "cut.bag"
        cut.write_bytes(data[: len(data) // 2])
        return cut
    cut = tmp_path / "cut"
    shutil.copytree(bag, cut)
    for f in cut.iterdir():
        if f.suffix in (".db3", ".mcap"):
            f.write_bytes(f.read_bytes()[: f.stat().st_size // 2])
    return cut


BAD_BAGS = {
    "a missing topic": (
        lambda p: write_bag(p / "bag", _random_frames(6, 3.0), _line_poses(100, 50.0)),
        ["--image-topic", "/nope"], "'/nope' is not in the bag.*holds.*/camera/image"),
    "an unsupported encoding": (
        lambda p: _custom_image_bag(p / "bag", "yuv422"), ["--hfov", "90"],
        "'/camera/image' at t = 1.500 s: image encoding 'yuv422'"),
    "no pose near any frame": (
        lambda p: write_bag(p / "bag", _random_frames(6, 3.0),
                            _line_poses(50, 50.0, start=20 * SECOND)), [],
        "no pose within tolerance for any frame"),
    "stamps going backwards": (
        lambda p: write_bag(p / "bag", [(SECOND + k * SECOND // 3, f, SECOND * (5 - k))
                                        for k, (_, f) in enumerate(_random_frames(5, 3.0))],
                            _line_poses(400, 50.0)), [],
        "'/camera/image' at t = 4.000 s: stamps go backwards"),
    "a truncated ROS 1 bag": (lambda p: _truncated(p, "ros1"), [], "damaged|cannot be read"),
    "a truncated ROS 2 bag": (lambda p: _truncated(p, "sqlite3"), [], "damaged|cannot be read"),
    "a TF chain that does not connect": (
        lambda p: write_bag(p / "bag", _random_frames(6, 3.0), _line_poses(100, 50.0),
                            pose_kind="tf"),
        ["--world-frame", "odom"], "TF chain from 'odom' to 'camera' does not connect"),
}


@pytest.mark.parametrize("name", sorted(BAD_BAGS))
def test_bad_bags_are_refused_with_nothing_written(tmp_path, capsys, name):
    from eal.cli import main

    make, flags, message = BAD_BAGS[name]
    bag = make(tmp_path)
    out = tmp_path / "dataset"
    code = main(["import-bag", str(bag), "--out", str(out), "--classes", "cup", *flags])
    err = capsys.readouterr().err
    assert code == 2, err
    assert __import__("re").search(message, err), err
    assert not out.exists() and _no_partial(tmp_path)


def test_a_label_naming_an_unknown_class_is_refused(house_walk, tmp_path, capsys):
    from eal.cli import main

    bag = _bag_path(tmp_path, "sqlite3")
    _house_bag(bag, house_walk, "sqlite3", "odometry")
    coco = _coco(tmp_path / "labels", house_walk, names=["cup", "unicorn", "gryphon"])
    out = tmp_path / "dataset"
    code = main(["import-bag", str(bag), "--out", str(out), "--classes", "cup",
                 "--heldout", str(coco)])
    err = capsys.readouterr().err
    assert code == 2 and "['gryphon', 'unicorn']" in err, err
    assert not out.exists() and _no_partial(tmp_path)
    # Renamed on reading, the same file imports.
    code = main(["import-bag", str(bag), "--out", str(out), "--classes", "cup",
                 "--heldout", str(coco), "--class-map", "unicorn=cup",
                 "--class-map", "gryphon=cup"])
    assert code == 0, capsys.readouterr().err
    assert len(load_replay(out).heldout) == 4


def test_a_bag_without_what_is_needed_says_what_it_holds(tmp_path):
    bag = write_bag(tmp_path / "bag", _random_frames(6, 3.0), _line_poses(100, 50.0))
    assert bag_topics(bag)["/camera/image"] == ("sensor_msgs/msg/Image", 6)
    with pytest.raises(BagImportError, match="no class names"):
        import_bag(bag, tmp_path / "x", progress=False)
    with pytest.raises(BagImportError, match=r"holds sensor_msgs/msg/Image, not nav_msgs.*the "
                                             r"bag holds /camera/camera_info"):
        import_bag(bag, tmp_path / "x", BagImportOptions(class_names=("cup",),
                                                         pose_topic="/camera/image"),
                   progress=False)
    only = write_bag(tmp_path / "poses", iter(()), _line_poses(10, 50.0))
    with pytest.raises(BagImportError, match=r"no frames \(0 read"):
        import_bag(only, tmp_path / "y", BagImportOptions(class_names=("cup",)),
                   progress=False)
    assert not (tmp_path / "x").exists() and not (tmp_path / "y").exists()


def _coco(folder: Path, walks, names=("cup",)) -> Path:
    """A COCO file of the walks' last 4 frames, every object named by ``names`` in turn."""
    import cv2

    folder.mkdir(parents=True, exist_ok=True)
    images, annotations = [], []
    frames = [s for steps in walks for s in steps][-4:]
    for k, (_, _, rgb, gt) in enumerate(frames):
        cv2.imwrite(str(folder / f"f{k}.png"), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
        images.append({"id": k, "file_name": f"f{k}.png", "width": 64, "height": 64})
        for j, box in enumerate(gt.boxes):
            x0, y0, x1, y1 = (float(v) for v in box)
            annotations.append({"id": len(annotations), "image_id": k,
                                "category_id": (k + j) % len(names),
                                "bbox": [x0, y0, x1 - x0, y1 - y0]})
    path = folder / "coco.json"
    path.write_text(json.dumps({"images": images, "annotations": annotations,
                                "categories": [{"id": i, "name": n}
                                               for i, n in enumerate(names)]}))
    return path


def test_label_exports_frames_and_reads_the_corrections_back(house_walk, tmp_path, capsys):
    from eal.cli import main

    bag = _bag_path(tmp_path, "mcap")
    _house_bag(bag, house_walk, "mcap", "odometry")
    data = tmp_path / "dataset"
    assert main(["import-bag", str(bag), "--out", str(data), "--classes", "cup,plant"]) == 0
    assert "eal label" in capsys.readouterr().out
    with pytest.raises(ValueError, match="heldout is null"):
        load_replay(data)
    batch = tmp_path / "batch"
    assert main(["label", str(data), "--export", str(batch), "--count", "3",
                 "--trajectories", "1"]) == 0
    coco = json.loads((batch / "coco.json").read_text())
    assert len(coco["images"]) == 3 and (batch / "tasks.json").is_file()
    # The person draws one box per frame; one names a class the dataset lacks.
    coco["annotations"] = [{"id": k, "image_id": img["id"], "category_id": 1,
                            "bbox": [4, 4, 20, 20]} for k, img in enumerate(coco["images"])]
    coco["categories"].append({"id": 7, "name": "sofa"})
    coco["annotations"][0]["category_id"] = 7
    (batch / "corrected.json").write_text(json.dumps(coco))
    assert main(["label", str(data), "--import", str(batch)]) == 2
    assert "['sofa']" in capsys.readouterr().err
    # Renamed on reading (the check and the import both apply the map), it imports.
    assert main(["label", str(data), "--import", str(batch), "--as", "heldout",
                 "--class-map", "sofa=cup"]) == 0
    loaded = load_replay(data)
    assert len(loaded.heldout) == 3 and len(loaded.trajectories) == 1
    meta = json.loads((data / "dataset.json").read_text())
    assert meta["set_aside"]["heldout"] == ["trajectories/001.json"]
    assert [int(c) for gt in loaded.heldout.labels for c in gt.classes] == [0, 1, 1]
    # A second import interrupted after the set is written, before dataset.json names it,
    # leaves the dataset as it was; done again, it replaces the first set's file.
    import eal.envs.replay.labels as labels_module

    first = meta["heldout"]
    coco["annotations"] = coco["annotations"][1:]
    (batch / "corrected.json").write_text(json.dumps(coco))
    real_write = labels_module.write_json

    def interrupted(path, value):
        if Path(path).name == "dataset.json":
            raise KeyboardInterrupt
        real_write(path, value)

    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(labels_module, "write_json", interrupted)
        # The command says the interrupt in one line and exits 130 (as Ctrl-C would).
        assert main(["label", str(data), "--import", str(batch), "--as", "heldout",
                     "--class-map", "sofa=cup"]) == 130
    assert json.loads((data / "dataset.json").read_text()) == meta
    assert len(load_replay(data).heldout.labels[0].classes) == 1  # the first set, whole
    assert main(["label", str(data), "--import", str(batch), "--as", "heldout",
                 "--class-map", "sofa=cup"]) == 0
    again = json.loads((data / "dataset.json").read_text())
    assert again["heldout"] != first and not (data / first).exists()
    assert len(load_replay(data).heldout.labels[0].classes) == 0


@pytest.mark.slow
def test_bag_to_replay_run_to_onnx(house_walk, tmp_path, monkeypatch):
    """import -> load_replay -> a tiny eal run --env replay -> eal export --format onnx."""
    pytest.importorskip("ultralytics")
    pytest.importorskip("onnxruntime")
    import eal
    from eal.cli import main
    from eal.envs.suite import suite_class_names

    monkeypatch.setenv("EAL_CACHE", str(tmp_path / "cache"))
    bag = _bag_path(tmp_path, "ros1")
    _house_bag(bag, house_walk, "ros1", "odometry")
    names = suite_class_names()
    coco = _coco(tmp_path / "labels", house_walk, names=names)
    # The file names the suite's classes in its own order: the dataset keeps that order.
    data = tmp_path / "dataset"
    assert main(["import-bag", str(bag), "--out", str(data), "--classes", ",".join(names),
                 "--heldout", str(coco)]) == 0
    assert len(load_replay(data).heldout) == 4
    # A bag has no labels: the oracle is OWLv2 or a person. Here the house's own labels stand
    # in for the person's, written where a labelled dataset keeps them.
    for k, steps in enumerate(house_walk):
        path = data / "trajectories" / f"{k:03d}.json"
        record = json.loads(path.read_text())
        record["labels"] = [[{"class": names[int(c)], "box": [float(v) for v in b]}
                             for b, c in zip(gt.boxes, gt.classes, strict=True)]
                            for _, _, _, gt in steps]
        path.write_text(json.dumps(record))
    shipped = Path(eal.__file__).parent / "weights" / "quick-yolov5nu-320.safetensors"
    (tmp_path / "run.toml").write_text(f"""
rounds = 1
annotations = 2
trajectories = 1
forest_trees = 5
[detector]
model = "{shipped}"
image_size = 128
retrain_epochs = 1
batch = 4
device = "cpu"
retrain_interpolation = 0.5
""")
    run = tmp_path / "run"
    assert main(["run", "--env", "replay", "--data", str(data), "--config",
                 str(tmp_path / "run.toml"), "--out", str(run)]) == 0
    assert main(["export", str(run), "--format", "onnx", "--check-frames", "4"]) == 0
    record = json.loads((run / "export" / "export.json").read_text())
    assert record["parity"]["ok"] and record["round"] == 1
    assert record["parity"]["frames"] == 4 and record["parity"]["boxes"] > 0


def test_a_label_studio_export_is_a_labelled_set(house_walk, tmp_path):
    """A Label Studio JSON export (uploaded images named '<hash>-<name>', boxes in percent)
    as the pretraining set, beside a COCO held-out set."""
    import cv2

    bag = _bag_path(tmp_path, "sqlite3")
    _house_bag(bag, house_walk, "sqlite3", "odometry")
    coco = _coco(tmp_path / "heldout", house_walk, names=["cup", "plant"])
    folder = tmp_path / "ls"
    folder.mkdir()
    tasks = []
    for k, (_, _, rgb, _) in enumerate(house_walk[0][:3]):
        cv2.imwrite(str(folder / f"9f2c{k}-frame{k}.png"), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
        result = [{"type": "rectanglelabels", "original_width": 64, "original_height": 64,
                   "value": {"x": 10.0, "y": 20.0, "width": 25.0, "height": 50.0,
                             "rectanglelabels": ["plant"]}}]
        tasks.append({"id": k, "data": {"image": f"/data/upload/1/9f2c{k}-frame{k}.png"},
                      "annotations": [{"was_cancelled": False, "result": result}]})
    (folder / "export.json").write_text(json.dumps(tasks))
    out = tmp_path / "dataset"
    import_bag(bag, out, BagImportOptions(class_names=("cup", "plant")), heldout=coco,
               pretrain=folder / "export.json", progress=False)
    data = load_replay(out)
    assert len(data.pretrain) == 3 and len(data.heldout) == 4
    assert data.pretrain.labels[0].classes.tolist() == [1]
    np.testing.assert_allclose(data.pretrain.labels[0].boxes, [[6.4, 12.8, 22.4, 44.8]],
                               atol=0.01)
    np.testing.assert_array_equal(data.read_frame(data.pretrain.frames[2]),
                                  house_walk[0][2][2])


def test_skip_still_drops_the_frames_of_a_robot_standing_still(tmp_path):
    # 1 s moving along x, 2 s standing still, 1 s moving on; frames at 3 Hz.
    poses, x = [], 1.0
    for k in range(200):
        t = int(SECOND + k * SECOND / 50)
        if not 50 <= k < 150:
            x += 0.01
        poses.append(BagPose(t, x, 2.0, 0.9, 90.0))
    bag = write_bag(tmp_path / "bag", _random_frames(12, 3.0), poses)
    kept = import_bag(bag, tmp_path / "all", BagImportOptions(class_names=("cup",)),
                      progress=False)
    still = import_bag(bag, tmp_path / "moving", BagImportOptions(class_names=("cup",),
                                                                  skip_still=True),
                       progress=False)
    dropped = still.dropped["robot did not move"]
    assert kept.frames_kept == 12 and 4 <= dropped <= 6
    assert still.frames_kept == 12 - dropped
    record = json.loads((tmp_path / "moving" / "trajectories" / "000.json").read_text())
    assert "unknown" not in record["actions"][1:]  # every kept step is a move
    xs = [p["x"] for p in record["poses"]]
    assert all(b - a >= 0.075 for a, b in itertools.pairwise(xs))
    with pytest.raises(InputError, match="skip_still"):
        BagImportOptions(skip_still="yes").check()
