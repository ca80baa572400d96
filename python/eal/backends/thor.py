"""AI2-THOR on ProcTHOR houses as a backend (``env = "thor"``): the paper's own simulator.

``data`` is a local ProcTHOR file (``--houses FILE.jsonl.gz``) and ``house`` one of its
adaptation houses (0 to 9; :class:`eal.envs.procthor.ProcthorSuite`). The initial detector
is pretrained on the suite's pretraining houses (a weights file, e.g. COCO weights converted, is
fine-tuned there as the paper does), evaluated on the house's static held-out set, and an
agent walks the house's lattice (:class:`eal.loop.LatticeWalk`).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np

from eal.backends.base import Backend, Scene
from eal.config import RunConfig
from eal.detector import Detector
from eal.envs.procthor import THOR_SUITE_VERSION, ProcthorSuite
from eal.envs.protocol import GroundTruth
from eal.errors import InputError
from eal.loop import LatticeWalk

__all__ = ["BACKEND", "ThorBackend", "ThorScene"]


class ThorScene(Scene):
    """One adaptation house of a ProcTHOR suite; AI2-THOR starts with the collector."""

    def __init__(self, config: RunConfig, progress: Callable[[str], None]) -> None:
        super().__init__(config, progress)
        self.suite = ProcthorSuite.open(config.data)
        self.line = self.suite.adaptation_line(config.house)
        self._names = self.suite.class_names(progress)
        progress(f"thor: {self.suite.n_houses} houses in {Path(config.data).name}: "
                 f"{len(self.suite.pretraining)} pretrain, {len(self.suite.adaptation)} adapt; "
                 f"house {config.house} is line {self.line}; {len(self._names)} classes")

    @property
    def class_names(self) -> list[str]:
        return list(self._names)

    def initial_detector(self, workdir: Path) -> Detector:
        from eal.pretraining import initial_detector

        det = self.config.detector
        return initial_detector(det, self._names, workdir, self.suite.pretraining_dataset(
            det.pretrain_frames, det.image_size, self._names, houses=det.pretrain_houses,
            seed=det.seed, min_objects=det.pretrain_min_objects, progress=self.progress),
            self.progress)

    def eval_set(self) -> tuple[np.ndarray, list[GroundTruth]]:
        evals = self.suite.eval_set(self.config.house, self.config.eval_frames,
                                    self.config.detector.image_size, self._names)
        return evals.frames, evals.labels

    def collector(self) -> LatticeWalk:
        self._env = self.suite.env(self.line, image_size=self.config.detector.image_size,
                                   class_names=self._names)
        return LatticeWalk(self.config, self._env,
                           where=f"ProcTHOR house {self.config.house} (line {self.line})")


class ThorBackend(Backend):
    name = "thor"
    default_preset = "thor"
    suite = THOR_SUITE_VERSION

    def check(self, config: RunConfig) -> None:
        if config.data is None:
            raise InputError("thor: no ProcTHOR houses file (--houses FILE.jsonl.gz; "
                             "docs/thor.md)")
        if not Path(config.data).is_file():
            raise InputError(f"config: data {config.data!r} is not a file (env 'thor' reads "
                             f"a ProcTHOR .jsonl.gz or .jsonl file)")

    def run_name(self, config: RunConfig) -> str:
        return f"{config.agent}-thor{config.house}"

    def open(self, config: RunConfig, progress: Callable[[str], None]) -> ThorScene:
        self.check(config)
        return ThorScene(config, progress)


BACKEND = ThorBackend()
