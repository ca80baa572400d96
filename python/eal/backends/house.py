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

from eal.backends.simulator import SimulatorBackend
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
from eal.pretraining import suite_detector

__all__ = ["BACKEND", "HouseBackend", "HouseSuite"]


class HouseSuite:
    """The embedded suite (``house-suite-v1``) as a :class:`eal.backends.simulator.Suite`."""

    version = SUITE_VERSION

    def class_names(self) -> list[str]:
        return suite_class_names()

    def describe(self, house: int) -> str:
        return f"house {house}"

    def env(self, house: int, image_size: int):
        return suite_env(house, image_size=image_size)

    def eval_set(self, house: int, n_frames: int,
                 image_size: int) -> tuple[np.ndarray, list[GroundTruth]]:
        evals = static_eval_set(house, n_frames, image_size)
        return evals.frames, evals.labels

    def initial_detector(self, config: RunConfig, workdir: Path,
                         progress: Callable[[str], None]) -> Detector:
        return suite_detector(config.detector, workdir, progress)


class HouseBackend(SimulatorBackend):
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

    def open_suite(self, config: RunConfig, progress: Callable[[str], None]) -> HouseSuite:
        return HouseSuite()


BACKEND = HouseBackend()
