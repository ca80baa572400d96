"""Algorithm 1: R rounds of collection (T steps), selection (A annotations), retraining from
the initial weights, prediction refresh and evaluation, on one house or recording.

The collection buffer holds one frame per visited state (frames seen from one state are the
same view) with the current model's predictions; selected frames move to the annotation
buffer once the oracle has labelled them.

One concept a module: :mod:`eal.loop.rounds` (the round driver), :mod:`eal.loop.collector`
(what the driver asks of a collector), :mod:`eal.loop.lattice_walk` (an agent walking a
simulator's lattice), :mod:`eal.loop.replay` (recorded trajectories replayed),
:mod:`eal.loop.buffer` (the collection buffer) and :mod:`eal.loop.checkpoints` (what a run
saves as it goes, and how ``--resume`` reads it back).
"""

from eal.loop.buffer import CollectionBuffer
from eal.loop.collector import Collector, Shared
from eal.loop.lattice_walk import LatticeWalk
from eal.loop.replay import TrajectoryReplay
from eal.loop.rounds import ActiveLearningRounds

__all__ = ["ActiveLearningRounds", "CollectionBuffer", "Collector", "LatticeWalk", "Shared",
           "TrajectoryReplay"]
