"""Agents of the real-robot path: which recorded trajectory to replay next (paper §V).

A trajectory agent answers ``choose(candidates)`` with one of the unused trajectories and
the value it gave it. ``adaptive`` (the paper's) refits the surrogate forest on the buffer's
unannotated frames and their scores and takes the trajectory with the largest sum of the
acquisition (UCB = mu + kappa sigma) over its states, ties broken at random; ``random``
takes one at random (the baseline).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from eal.surrogate import FeatureForest

__all__ = ["TRAJECTORY_AGENTS", "RandomTrajectories", "SurrogateTrajectories",
           "TrajectoryAgent"]


class TrajectoryAgent:
    """The interface: ``choose``, and a state for checkpoints (the generator's)."""

    def __init__(self, rng: np.random.Generator) -> None:
        self.rng = rng

    def choose(self, candidates: list[int]) -> tuple[int, float]:
        """One of ``candidates`` (trajectory indices) and the value it was chosen by."""
        raise NotImplementedError

    def state_dict(self) -> dict:
        return {"rng": self.rng.bit_generator.state}

    def load_state_dict(self, state: dict) -> None:
        self.rng.bit_generator.state = state["rng"]


class SurrogateTrajectories(TrajectoryAgent):
    """The paper's trajectory choice: the largest summed UCB over a trajectory's states.

    Args:
        rng: the agent's generator (seeds the forest, breaks ties).
        features: float64 ``(K, D)`` surrogate features of ``K`` states.
        trajectory_states: a trajectory's int64 states.
        seen: the buffer's unannotated states and their scores (``(states, scores)``).
        kappa, surrogate, forest_trees: the acquisition's weight and the forest.
    """

    def __init__(self, rng: np.random.Generator, features: Callable[[np.ndarray], np.ndarray],
                 trajectory_states: Callable[[int], np.ndarray],
                 seen: Callable[[], tuple[np.ndarray, np.ndarray]], *, kappa: float,
                 surrogate: str, forest_trees: int) -> None:
        super().__init__(rng)
        self.features, self.trajectory_states, self.seen = features, trajectory_states, seen
        self.kappa = float(kappa)
        self.surrogate = FeatureForest(surrogate, seed=int(rng.integers(2**31)),
                                       n_estimators=forest_trees)

    def values(self, candidates: list[int]) -> np.ndarray:
        """float64 ``(K,)``: the sum of UCB over the states of each candidate trajectory,
        after refitting the surrogate on the buffer's unannotated frames and their scores."""
        states, scores = self.seen()
        if len(states):
            self.surrogate.fit(self.features(states), scores)
        out = np.zeros(len(candidates))
        for k, t in enumerate(candidates):
            mu, sigma = self.surrogate.mean_std(self.features(self.trajectory_states(t)))
            out[k] = float(np.sum(mu + self.kappa * sigma))
        return out

    def choose(self, candidates: list[int]) -> tuple[int, float]:
        values = self.values(candidates)
        best = np.flatnonzero(values == values.max())
        return candidates[int(best[self.rng.integers(len(best))])], float(values.max())


class RandomTrajectories(TrajectoryAgent):
    """A trajectory drawn uniformly from the unused ones (value NaN)."""

    def choose(self, candidates: list[int]) -> tuple[int, float]:
        return candidates[int(self.rng.integers(len(candidates)))], float("nan")


TRAJECTORY_AGENTS = {"adaptive": SurrogateTrajectories, "random": RandomTrajectories}
"""The replay path's agents by the name ``config.agent`` gives."""
