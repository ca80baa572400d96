"""The embedded MuJoCo house suite as a backend (``env = "house"``, the default).

The initial detector comes from :func:`eal.pretraining.suite_detector` (cached, shipped with
the package, or pretrained on the suite's 64 pretraining houses); the held-out set is the
house's static set (:func:`eal.envs.suite.static_eval_set`); the Adaptive, frontier, sweep or
random agent walks the house's lattice (:class:`eal.loop.LatticeWalk`).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np

from eal.backends.base import Backend, Scene
from eal.config import RunConfig
from eal.detector import Detector
from eal.envs.protocol import GroundTruth
from eal.envs.suite import (
    ADAPTATION_HOUSES,
    PRETRAINING_HOUSES,
    SUITE_VERSION,
    static_eval_set,
    suite_class_names,
    suite_env,
)
from eal.errors import InputError
from eal.loop import LatticeWalk
from eal.pretraining import suite_detector

__all__ = ["BACKEND", "HouseBackend", "HouseScene"]


class HouseScene(Scene):
    """An adaptation house of the embedded suite; its renderer opens with the loop."""

    @property
    def class_names(self) -> list[str]:
        return suite_class_names()

    def initial_detector(self, workdir: Path) -> Detector:
        return suite_detector(self.config.detector, workdir, self.progress)

    def eval_set(self) -> tuple[np.ndarray, list[GroundTruth]]:
        evals = static_eval_set(self.config.house, self.config.eval_frames,
                                self.config.detector.image_size)
        return evals.frames, evals.labels

    def collector(self) -> LatticeWalk:
        self._env = suite_env(self.config.house, image_size=self.config.detector.image_size)
        return LatticeWalk(self.config, self._env)


class HouseBackend(Backend):
    name = "house"
    suite = SUITE_VERSION

    def check(self, config: RunConfig) -> None:
        """The house must be one of the suite's adaptation houses (unless ``any_house``): a
        pretraining house is one the initial detector already learnt from, and any other
        seed is no house of the suite."""
        if config.house in ADAPTATION_HOUSES or config.any_house:
            return
        first, last = ADAPTATION_HOUSES[0], ADAPTATION_HOUSES[-1]
        what = ("a pretraining house: the initial detector learnt from it"
                if config.house in PRETRAINING_HOUSES else "not a house of the suite")
        raise InputError(f"config: house {config.house} is {what}; the suite's adaptation "
                         f"houses are {first}-{last} (set any_house = true to adapt on "
                         f"another seed anyway)")

    def run_name(self, config: RunConfig) -> str:
        return f"{config.agent}-h{config.house}"

    def open(self, config: RunConfig, progress: Callable[[str], None]) -> HouseScene:
        return HouseScene(config, progress)


BACKEND = HouseBackend()
