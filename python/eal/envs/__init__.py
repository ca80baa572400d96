"""Environments: one protocol, three backends (MuJoCo houses, AI2-THOR, recorded trajectories).

Backends import their heavy dependencies lazily, so ``import eal.envs`` is cheap.
"""

from eal.envs.protocol import Environment, GroundTruth, Observation, StepResult

__all__ = ["Environment", "GroundTruth", "Observation", "StepResult"]
