"""One backend over a simulator's suite of houses: the :class:`Suite` interface (class
names, a house's environment, its static held-out set, the initial detector) that the
embedded MuJoCo suite and a ProcTHOR file implement, and the :class:`SimulatorBackend` and
:class:`SimulatorScene` that run any suite with an agent walking a house's lattice."""

from __future__ import annotations

from abc import abstractmethod
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Protocol

import numpy as np

from eal.backends.base import Backend, Scene

if TYPE_CHECKING:
    from eal.config import RunConfig
    from eal.detector import Detector
    from eal.envs.lattice_env import LatticeEnvironment
    from eal.envs.protocol import GroundTruth
    from eal.loop import LatticeWalk

__all__ = ["SimulatorBackend", "SimulatorScene", "Suite"]


class Suite(Protocol):
    """A simulator's houses: some pretrain the initial detector, others are adapted to."""

    version: str
    """What a run's ``config.json`` records as its suite."""

    def class_names(self) -> list[str]:
        """The labelled classes, in label-id order."""

    def describe(self, house: int) -> str:
        """An adaptation house in words (the figures' titles)."""

    def env(self, house: int, image_size: int) -> LatticeEnvironment:
        """The environment of adaptation house ``house`` (the caller closes it)."""

    def eval_set(self, house: int, n_frames: int,
                 image_size: int) -> tuple[np.ndarray, list[GroundTruth]]:
        """The static held-out set of adaptation house ``house``."""

    def initial_detector(self, config: RunConfig, workdir: Path,
                         progress: Callable[[str], None]) -> Detector:
        """The run's initial detector (:func:`eal.pretraining.initial_detector` on the
        suite's pretraining houses, and its shipped weights if any)."""


class SimulatorScene(Scene):
    """One adaptation house of a suite; its simulator opens with the collector."""

    def __init__(self, config: RunConfig, progress: Callable[[str], None],
                 suite: Suite) -> None:
        super().__init__(config, progress)
        self.suite = suite

    @property
    def class_names(self) -> list[str]:
        return self.suite.class_names()

    def initial_detector(self, workdir: Path) -> Detector:
        return self.suite.initial_detector(self.config, workdir, self.progress)

    def eval_set(self) -> tuple[np.ndarray, list[GroundTruth]]:
        return self.suite.eval_set(self.config.house, self.config.eval_frames,
                                   self.config.detector.image_size)

    def collector(self) -> LatticeWalk:
        from eal.loop import LatticeWalk

        self._env = self.suite.env(self.config.house, self.config.detector.image_size)
        return LatticeWalk(self.config, self._env, where=self.suite.describe(self.config.house))


class SimulatorBackend(Backend):
    """A backend whose runs walk a house of a suite (:meth:`open_suite`)."""

    @abstractmethod
    def open_suite(self, config: RunConfig, progress: Callable[[str], None]) -> Suite:
        """The suite a run of ``config`` adapts in."""

    def open(self, config: RunConfig, progress: Callable[[str], None]) -> SimulatorScene:
        self.check(config)
        return SimulatorScene(config, progress, self.open_suite(config, progress))
