"""Recorded robot trajectories (the paper's Spot experiments), replayed offline.

A replay dataset is a folder (docs/replay-format.md gives the format in full)::

    DIR/dataset.json          format, class names, lattice, camera, the file lists below
    DIR/trajectories/*.json   per trajectory: frames, poses, actions, optional labels
    DIR/heldout.json          labelled frames for the evaluation (paper: 200)
    DIR/pretrain.json         labelled frames for the initial detector (optional; paper: 100)
    DIR/images/...            the frames (PNG or JPEG), referenced by relative paths

:func:`load_replay` validates all of it and names every problem it finds (missing frames,
mismatched lengths, bad poses, labels outside the frame, paths that leave the root).
:func:`record_house_dataset` films such a dataset in a MuJoCo house of the embedded suite,
with a robot that moves like the paper's Spot, so that the real-robot path runs here end to
end.

The robot lattice is the paper's: 0.15 m cells, 10 degree headings, three body heights; the
actions are forward, backward, left, right, rotate clockwise and counter-clockwise, sit,
stand and crouch. Poses are continuous (the robot does not move on the lattice); a state is a
pose binned to the lattice.

One concept a module: :mod:`eal.envs.replay.dataset` (the format and the robot lattice),
:mod:`eal.envs.replay.validation` (:func:`load_replay`, which checks it all),
:mod:`eal.envs.replay.env` (:class:`ReplayEnv`, one trajectory played back),
:mod:`eal.envs.replay.labels` (labelled sets in and out) and :mod:`eal.envs.replay.recorder`
(:func:`record_house_dataset`).
"""

from eal.envs.replay.dataset import (
    REPLAY_FORMAT,
    ROBOT_ACTIONS,
    LabelledFrames,
    ReplayDataError,
    ReplayDataset,
    RobotLattice,
    Trajectory,
    image_size,
)
from eal.envs.replay.env import ReplayEnv
from eal.envs.replay.recorder import record_house_dataset
from eal.envs.replay.validation import load_replay

__all__ = [
    "REPLAY_FORMAT",
    "ROBOT_ACTIONS",
    "LabelledFrames",
    "ReplayDataError",
    "ReplayDataset",
    "ReplayEnv",
    "RobotLattice",
    "Trajectory",
    "image_size",
    "load_replay",
    "record_house_dataset",
]
