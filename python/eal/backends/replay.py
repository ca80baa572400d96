"""Recorded trajectories as a backend (``env = "replay"``, paper §V).

The dataset's pretraining split makes the initial detector (or the given weights file is used as
it is), its held-out split is the evaluation set, and :class:`eal.loop.TrajectoryReplay` replays
whole trajectories chosen by a trajectory agent (:mod:`eal.agents.trajectories`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

import numpy as np

from eal.backends.base import Backend, Scene
from eal.config import RunConfig
from eal.detector import Detector, PretrainingSet, write_yolo_dataset
from eal.envs.protocol import GroundTruth
from eal.envs.replay import ReplayDataset, load_replay
from eal.errors import InputError
from eal.loop import TrajectoryReplay

__all__ = ["BACKEND", "ReplayBackend", "ReplayScene", "pretraining_set"]


def pretraining_set(dataset: ReplayDataset) -> PretrainingSet:
    """The dataset's pretraining split as :meth:`eal.Detector.pretrain` takes it, named by
    the dataset's fingerprint."""
    def make(root: Path) -> Path:
        pre = dataset.pretrain
        if pre is None:
            raise InputError("replay: the dataset has no pretraining split (pretrain.json), "
                             "which rehearsal samples; set retrain_rehearsal = 0")
        return write_yolo_dataset(root, list(dataset.read_frames(pre.frames)), list(pre.labels),
                                  dataset.class_names)

    return PretrainingSet(f"replay:{dataset.fingerprint()}", make)


class ReplayScene(Scene):
    """A loaded replay dataset (validated as it loads)."""

    def __init__(self, config: RunConfig, progress: Callable[[str], None]) -> None:
        super().__init__(config, progress)
        self.dataset = load_replay(config.data)

    @property
    def class_names(self) -> list[str]:
        return list(self.dataset.class_names)

    def initial_detector(self, workdir: Path) -> Detector:
        det_cfg = self.config.detector
        if self.dataset.pretrain is None:  # nothing to pretrain on: the yaml or the weights
            if det_cfg.pretrain_epochs > 0 and not det_cfg.model.endswith((".pt",
                                                                          ".safetensors")):
                self.progress("replay: the dataset has no pretraining split; the detector "
                              "starts untrained")
            det_cfg = replace(det_cfg, pretrain_epochs=0)
        from eal.pretraining import initial_detector

        return initial_detector(det_cfg, self.dataset.class_names, workdir,
                                pretraining_set(self.dataset), self.progress)

    def eval_set(self) -> tuple[np.ndarray, list[GroundTruth]]:
        heldout = self.dataset.heldout
        return self.dataset.read_frames(heldout.frames), list(heldout.labels)

    def collector(self) -> TrajectoryReplay:
        return TrajectoryReplay(self.config, self.dataset)


class ReplayBackend(Backend):
    name = "replay"
    default_preset = "robot"
    suite = "replay"

    def check(self, config: RunConfig) -> None:
        if config.data is None:
            raise InputError("replay: no dataset (--data DIR)")
        if not Path(config.data).is_dir():
            raise InputError(f"config: data {config.data!r} is not a folder (env 'replay' "
                             f"reads a replay dataset's folder)")
        from eal.agents.trajectories import TRAJECTORY_AGENTS

        if config.agent not in TRAJECTORY_AGENTS:
            raise InputError(f"config: agent {config.agent!r} walks a lattice; the replay "
                             f"path chooses trajectories with {sorted(TRAJECTORY_AGENTS)}")

    def run_name(self, config: RunConfig) -> str:
        return f"replay-{Path(config.data or 'data').name}"

    def open(self, config: RunConfig, progress: Callable[[str], None]) -> ReplayScene:
        self.check(config)
        return ReplayScene(config, progress)


BACKEND = ReplayBackend()
