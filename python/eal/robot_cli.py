"""The command line of the real-robot path's two ends before a run: ``eal import-bag`` (a ROS
bag to a replay dataset) and ``eal label`` (frames out to Label Studio, corrected labels back
in as the held-out or pretraining set). ``eal.cli`` adds these subcommands."""

from __future__ import annotations

import argparse

from eal.errors import InputError

__all__ = ["add_robot_commands"]


def _names(text: str) -> tuple[str, ...]:
    names = tuple(n.strip() for n in text.split(",") if n.strip())
    if not names:
        raise argparse.ArgumentTypeError(f"{text!r} names nothing")
    return names


def _floats(text: str) -> tuple[float, ...]:
    try:
        return tuple(float(v) for v in text.split(",") if v.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a comma-separated list of "
                                         f"numbers") from None


def _class_map(pairs: list[str]) -> dict[str, str]:
    out = {}
    for pair in pairs:
        old, sep, new = pair.partition("=")
        if not sep or not old or not new:
            raise InputError(f"--class-map expects OLD=NEW, got {pair!r}")
        out[old] = new
    return out


def _import_bag(args: argparse.Namespace) -> int:
    from eal.bags import BagImportOptions, import_bag

    options = BagImportOptions(
        image_topic=args.image_topic, depth_topic=args.depth_topic,
        camera_info_topic=args.camera_info_topic, pose_topic=args.pose_topic,
        world_frame=args.world_frame, camera_frame=args.camera_frame,
        camera_axis=args.camera_axis, tolerance_s=args.tolerance_ms / 1000.0,
        rate_hz=args.rate, split_gap_s=args.split_gap, split_topic=args.split_topic,
        steps=args.steps, min_steps=args.min_steps, cell_m=args.cell, yaw_deg=args.yaw,
        heights=args.heights, height_thresholds=args.height_thresholds,
        hfov_deg=args.hfov, class_names=args.classes or (), image_format=args.image_format,
        skip_still=args.skip_still)
    summary = import_bag(args.bag, args.out, options, heldout=args.heldout,
                         pretrain=args.pretrain, class_map=_class_map(args.class_map))
    print(summary.text())
    if args.heldout is None:
        print(f"next: label a held-out set with `eal label {args.out} --export "
              f"{args.out}-labels`")
    else:
        print(f"next: eal run --env replay --data {args.out}")
    return 0


def _label(args: argparse.Namespace) -> int:
    from eal.envs.replay.labels import export_for_labelling, import_labelling

    if (args.export is None) == (args.import_batch is None):
        raise InputError("label: give --export FOLDER (frames out) or --import FOLDER "
                         "(corrected labels in)")
    if args.export is not None:
        folder = export_for_labelling(args.dataset, args.export, count=args.count,
                                      seed=args.seed, trajectories=args.trajectories,
                                      owl_weights=args.owl_weights)
        print(f"{folder}: {args.count} frames for Label Studio (tasks.json, "
              f"label_config.xml) or COCO (coco.json). Save the corrected export as "
              f"{folder}/corrected.json, then: eal label {args.dataset} --import {folder} "
              f"--as {args.as_set}")
        return 0
    meta = import_labelling(args.dataset, args.import_batch, labels=args.labels,
                            as_set=args.as_set, class_map=_class_map(args.class_map))
    aside = meta.get("set_aside", {}).get(args.as_set, [])
    print(f"{args.dataset}/{args.as_set}.json written; {len(aside)} trajectories set aside "
          f"({len(meta['trajectories'])} left to replay)")
    return 0


def add_robot_commands(sub, folder_type, seed_type) -> None:
    """Adds ``import-bag`` and ``label`` to the ``eal`` subparsers ``sub``."""
    b = sub.add_parser("import-bag", help="a ROS 1 or ROS 2 bag (sqlite3, MCAP) -> a replay "
                                          "dataset (docs/robot-bags.md)")
    b.add_argument("bag", help="a ROS 1 .bag file or a ROS 2 bag folder")
    b.add_argument("--out", type=folder_type, required=True, help="the new dataset's folder")
    b.add_argument("--image-topic", help="sensor_msgs/Image or CompressedImage (default: the "
                                         "bag's only one)")
    b.add_argument("--depth-topic", help="16-bit depth images to keep beside the frames")
    b.add_argument("--camera-info-topic", help="sensor_msgs/CameraInfo (default: the only one)")
    b.add_argument("--pose-topic", help="nav_msgs/Odometry or geometry_msgs/PoseStamped, or "
                                        "/tf for the TF tree (default: the only pose topic, "
                                        "else /tf)")
    b.add_argument("--world-frame", help="the fixed frame (default: the poses' frame or the "
                                         "TF tree's root)")
    b.add_argument("--camera-frame", help="the camera's TF frame (default: the images' "
                                          "frame_id)")
    b.add_argument("--camera-axis", default="auto", choices=["auto", "x", "z"],
                   help="the camera frame's viewing axis (auto: z for *optical* frames)")
    b.add_argument("--tolerance-ms", type=float, default=50.0,
                   help="drop frames farther than this from every pose (default: 50)")
    b.add_argument("--rate", type=float, default=3.0, help="frames kept per second (3)")
    b.add_argument("--split-gap", type=float, default=2.0,
                   help="a longer gap (seconds) starts a new trajectory (2)")
    b.add_argument("--split-topic", help="any message on it starts a new trajectory")
    b.add_argument("--steps", type=int, default=None, help="cut trajectories every T frames")
    b.add_argument("--min-steps", type=int, default=2, help="drop shorter trajectories (2)")
    b.add_argument("--cell", type=float, default=0.15, help="lattice cell, metres (0.15)")
    b.add_argument("--yaw", type=float, default=10.0, help="lattice heading bin, degrees (10)")
    b.add_argument("--heights", type=_names, default=("sit", "crouch", "stand"),
                   help="body heights, lowest first (sit,crouch,stand)")
    b.add_argument("--height-thresholds", type=_floats, default=(0.55, 0.775),
                   help="camera heights (m) between them (0.55,0.775)")
    b.add_argument("--hfov", type=float, default=None,
                   help="horizontal field of view (degrees) when the bag has no camera info")
    b.add_argument("--classes", type=_names, default=None,
                   help="the detector's classes, comma-separated (default: the label files')")
    b.add_argument("--heldout", default=None, metavar="FILE",
                   help="a COCO file or Label Studio export (images beside it): the "
                        "evaluation set")
    b.add_argument("--pretrain", default=None, metavar="FILE",
                   help="the same, for the initial detector's training set")
    b.add_argument("--class-map", action="append", default=[], metavar="OLD=NEW",
                   help="rename a label file's class")
    b.add_argument("--image-format", default="png", choices=["png", "jpeg"])
    b.add_argument("--skip-still", action="store_true",
                   help="drop frames taken where the last kept one was (a robot standing "
                        "still)")
    b.set_defaults(handler=_import_bag)
    lab = sub.add_parser("label", help="frames of a replay dataset out to Label Studio, and "
                                       "the corrected labels back in as its held-out or "
                                       "pretraining set")
    lab.add_argument("dataset", help="the replay dataset")
    lab.add_argument("--export", type=folder_type, default=None, metavar="FOLDER",
                     help="write frames to label here")
    lab.add_argument("--import", dest="import_batch", default=None, metavar="FOLDER",
                     help="read FOLDER/corrected.json (or --labels) back")
    lab.add_argument("--labels", default=None, help="the corrected file (default: "
                                                    "FOLDER/corrected.json)")
    lab.add_argument("--as", dest="as_set", default="heldout", choices=["heldout", "pretrain"])
    lab.add_argument("--count", type=int, default=200, help="frames to export (200)")
    lab.add_argument("--trajectories", type=int, nargs="+", default=None,
                     help="export from these trajectories only (they are set aside on import)")
    lab.add_argument("--owl-weights", default=None, metavar="DIR",
                     help="a local OWLv2 folder: pre-label the frames")
    lab.add_argument("--class-map", action="append", default=[], metavar="OLD=NEW")
    lab.add_argument("--seed", type=seed_type, default=0)
    lab.set_defaults(handler=_label)
