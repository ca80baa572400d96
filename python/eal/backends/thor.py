"""AI2-THOR on ProcTHOR houses as a backend (``env = "thor"``): the paper's own simulator.

``data`` is a local ProcTHOR file (``--procthor-houses FILE.jsonl.gz``) and ``house`` one of its
adaptation houses (0 to 9; :class:`eal.envs.procthor.ProcthorSuite`). The initial detector
is pretrained on the suite's pretraining houses (a weights file, e.g. COCO weights converted, is
fine-tuned there as the paper does), evaluated on the house's static held-out set, and an
agent walks the house's lattice (:class:`eal.loop.LatticeWalk`).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np

from eal.backends.simulator import SimulatorBackend
from eal.config import RunConfig
from eal.detector import Detector
from eal.envs.procthor import THOR_SUITE_VERSION, ProcthorSuite
from eal.envs.protocol import GroundTruth
from eal.envs.thor import ThorEnv
from eal.errors import InputError

__all__ = ["BACKEND", "ThorBackend", "ThorSuite"]


class ThorSuite:
    """A ProcTHOR file's suite (:class:`eal.envs.procthor.ProcthorSuite`) as a
    :class:`eal.backends.simulator.Suite`: its class names computed once, houses named by
    their adaptation index (0 to 9)."""

    version = THOR_SUITE_VERSION

    def __init__(self, data: str, progress: Callable[[str], None]) -> None:
        self.procthor = ProcthorSuite.open(data)
        self._names = self.procthor.class_names(progress)
        self._progress = progress
        progress(f"thor: {self.procthor.n_houses} houses in {Path(data).name}: "
                 f"{len(self.procthor.pretraining)} pretrain, "
                 f"{len(self.procthor.adaptation)} adapt; {len(self._names)} classes")

    def class_names(self) -> list[str]:
        return list(self._names)

    def describe(self, house: int) -> str:
        return f"ProcTHOR house {house} (line {self.procthor.adaptation_line(house)})"

    def env(self, house: int, image_size: int) -> ThorEnv:
        return self.procthor.env(self.procthor.adaptation_line(house), image_size=image_size,
                                 class_names=self._names)

    def eval_set(self, house: int, n_frames: int,
                 image_size: int) -> tuple[np.ndarray, list[GroundTruth]]:
        evals = self.procthor.eval_set(house, n_frames, image_size, self._names)
        return evals.frames, evals.labels

    def initial_detector(self, config: RunConfig, workdir: Path,
                         progress: Callable[[str], None]) -> Detector:
        from eal.pretraining import initial_detector

        det = config.detector
        return initial_detector(det, self._names, workdir, self.procthor.pretraining_dataset(
            det.pretrain_frames, det.image_size, self._names, houses=det.pretrain_houses,
            seed=det.seed, min_objects=det.pretrain_min_objects, progress=progress),
            progress)


class ThorBackend(SimulatorBackend):
    name = "thor"
    default_preset = "thor"
    suite = THOR_SUITE_VERSION

    def check(self, config: RunConfig) -> None:
        if config.data is None:
            raise InputError("thor: no ProcTHOR houses file (--procthor-houses FILE.jsonl.gz; "
                             "docs/thor.md)")
        if not Path(config.data).is_file():
            raise InputError(f"config: data {config.data!r} is not a file (env 'thor' reads "
                             f"a ProcTHOR .jsonl.gz or .jsonl file)")

    def run_name(self, config: RunConfig) -> str:
        return f"{config.agent}-thor{config.house}"

    def open_suite(self, config: RunConfig, progress: Callable[[str], None]) -> ThorSuite:
        suite = ThorSuite(config.data, progress)
        suite.procthor.adaptation_line(config.house)  # an unknown house is said now
        return suite


BACKEND = ThorBackend()
