"""What every backend gives a run: the :class:`Backend` interface and the :class:`Scene` it
opens for one run.

A backend is where a run's world comes from: the embedded MuJoCo house suite, AI2-THOR on
ProcTHOR houses, or recorded robot trajectories. For one run it opens a :class:`Scene`: the
class names, the initial detector (pretrained on the backend's pretraining set), the static
held-out set of the adaptation house, and the collector that fits it (an agent walking a
lattice, or trajectories replayed). :func:`eal.run` drives every backend through this
interface only, and :class:`eal.loop.ActiveLearningRounds` runs the rounds.
"""

from __future__ import annotations

import tempfile
from abc import ABC, abstractmethod
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, ClassVar

import numpy as np

if TYPE_CHECKING:
    from eal.config import RunConfig
    from eal.detector import Detector
    from eal.envs.protocol import GroundTruth
    from eal.loop import Collector

__all__ = ["Backend", "Scene"]


class Scene(ABC):
    """One run's world, opened by :meth:`Backend.open` (a context manager: closing it
    releases the simulator).

    Args:
        config: the run's configuration.
        progress: where the scene says what it does (one line a call).
    """

    def __init__(self, config: RunConfig, progress: Callable[[str], None]) -> None:
        self.config = config
        self.progress = progress
        self._env = None  # the environment the loop walks, if any: closed with the scene

    @property
    @abstractmethod
    def class_names(self) -> list[str]:
        """The detector's classes, in label-id order."""

    @abstractmethod
    def initial_detector(self, workdir: Path) -> Detector:
        """The run's initial detector, ready to adapt (cached, shipped, given or pretrained
        now on the backend's pretraining set); its ``provenance`` says which."""

    @abstractmethod
    def eval_set(self) -> tuple[np.ndarray, list[GroundTruth]]:
        """The static held-out set of the adaptation house: uint8 frames ``(N, H, W, 3)``
        and their labels. It never depends on the run's seed, score or agent."""

    @abstractmethod
    def collector(self) -> Collector:
        """How this backend's runs collect frames (:mod:`eal.loop.collector`): an agent
        walking the house's lattice, or recorded trajectories replayed."""

    def close(self) -> None:
        """Releases what the scene opened (the environment's simulator process or renderer)."""
        if self._env is not None:
            self._env.close()
            self._env = None

    def __enter__(self) -> Scene:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class Backend(ABC):
    """A source of scenes, registered by :attr:`name` (:func:`eal.backends.register_backend`).

    Attributes:
        name: the value of ``env`` in a configuration that selects this backend.
        default_preset: the preset ``eal run --env NAME`` starts from when none is named.
        suite: what a run's ``config.json`` records as its suite (a version string).
    """

    name: ClassVar[str]
    default_preset: ClassVar[str] = "quick"
    suite: ClassVar[str]

    def check(self, config: RunConfig) -> None:  # noqa: B027 - most backends need nothing
        """Raises :class:`eal.InputError` for what this backend cannot run, before a run
        writes anything (e.g. a missing dataset)."""

    @abstractmethod
    def run_name(self, config: RunConfig) -> str:
        """The part of a default run directory's name that says where (no spaces)."""

    @abstractmethod
    def open(self, config: RunConfig, progress: Callable[[str], None]) -> Scene:
        """The scene of one run of ``config``."""

    def prepare(self, config: RunConfig, progress: Callable[[str], None]) -> None:
        """Makes what runs of ``config`` share ready once (a sweep calls it before its
        parallel runs start, so that they do not race to pretrain one detector): by default,
        the scene's initial detector, built in a scratch folder (it is cached by its key)."""
        with self.open(config, progress) as scene, tempfile.TemporaryDirectory() as work:
            scene.initial_detector(Path(work))
