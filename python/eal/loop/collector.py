"""What the round driver asks of the part of a run that collects frames: the
:class:`Collector` interface, and :class:`Shared`, what the driver shares with it.

Two collectors exist: :class:`eal.loop.lattice_walk.LatticeWalk` (an agent walking a
simulator's lattice) and :class:`eal.loop.replay.TrajectoryReplay` (recorded trajectories
chosen and replayed). The driver, :class:`eal.loop.rounds.ActiveLearningRounds`, does
everything else of a round.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

if TYPE_CHECKING:
    from eal.config import RunConfig
    from eal.detector import Detector
    from eal.envs.protocol import GroundTruth
    from eal.loop.buffer import CollectionBuffer
    from eal.run_dir import RunDir
    from eal.scoring import ScoringContext

__all__ = ["Collector", "Shared", "SharedView"]


@dataclass
class Shared:
    """What the driver shares with its collector (the collector reads the detector and the
    annotations, and adds to the buffer).

    Attributes:
        config: the run's configuration.
        detector: the current detector (the collector predicts each new frame with it).
        buffer: the collection buffer (one frame per visited state).
        annotated: buffer frame -> its labels, for the frames the oracle has labelled.
        rng: the driver's generator (the scores' random draws).
        scores: the configured score of buffer frames (float64 ``(K,)`` for ``K`` frames).
        progress: where to say what happens (one line a call).
    """

    config: RunConfig
    detector: Detector
    buffer: CollectionBuffer
    annotated: dict[int, GroundTruth]
    rng: np.random.Generator
    scores: Callable[[list[int]], np.ndarray]
    progress: Callable[[str], None]

    def unannotated(self) -> list[int]:
        """Buffer frames the oracle has not labelled, in buffer order."""
        return [f for f in range(len(self.buffer)) if f not in self.annotated]

    def unannotated_states(self) -> np.ndarray:
        """int64 ``(K,)``: the states of :meth:`unannotated`."""
        return np.asarray([self.buffer.states[f] for f in self.unannotated()], np.int64)


class SharedView:
    """What both collectors keep of the driver's :class:`Shared` once bound: ``shared``, and
    ``_shared``, which says so when a collector is used before :meth:`Collector.bind`."""

    shared: Shared | None = None

    def bind(self, shared: Shared) -> None:
        self.shared = shared

    @property
    def _shared(self) -> Shared:
        if self.shared is None:
            raise RuntimeError(f"{type(self).__name__}.bind was not called")
        return self.shared


class Collector(Protocol):
    """How a run collects frames, what the scores and the oracle see of them, and what of
    it a checkpoint keeps."""

    where: str
    """Where the run adapts, in words (the figures' titles)."""

    agent_name: str
    """The method's agent part (``adaptive``, ``frontier``, ``replay``, ...)."""

    def make_buffer(self, run_dir: RunDir) -> CollectionBuffer:
        """The run's empty collection buffer (frames on disk, or read from a dataset)."""

    def bind(self, shared: Shared) -> None:
        """Called once, before any other call but :meth:`make_buffer`."""

    def begin(self) -> None:
        """Before round 1 of a fresh run."""

    def collect(self, round_index: int) -> None:
        """Adds the round's frames and their predictions to the buffer."""

    def scoring_context(self) -> ScoringContext:
        """What the scores see of the whole buffer (the driver adds truths and class AP)."""

    def ground_truth(self, frames: list[int]) -> list[GroundTruth]:
        """The labels of buffer frames (the default oracle, and the Oracle score's input)."""

    def frame_record(self, frame: int) -> dict[str, Any]:
        """How selections and oracle answers name a frame besides its id (e.g. its state)."""

    def steps_done(self, round_index: int) -> int:
        """Navigation steps taken by the end of round ``round_index``."""

    def after_retrain(self) -> None:
        """After the buffer's predictions are refreshed by the retrained detector."""

    def state(self) -> dict[str, Any]:
        """What a resumed run needs of the collector (JSON values and arrays)."""

    def state_problem(self, state: dict[str, Any]) -> str | None:
        """What is wrong with a checkpoint's collector part (None: nothing)."""

    def restore_buffer(self, state: dict[str, Any]) -> None:
        """Re-creates the buffer's frames of a checkpoint (without predictions)."""

    def restore(self, state: dict[str, Any]) -> None:
        """Restores what :meth:`state` saved (the driver's rng is restored after)."""

    def write_records(self, run_dir: RunDir) -> None:
        """Writes the collector's own record (a trajectory, the replayed picks)."""

    def draw_map(self, plt, annotated: Iterable[int]):
        """The run's map as ``(file name, matplotlib figure)``, or None."""
