"""Baseline agents that do not use the score (paper §IV-B)."""

from __future__ import annotations

import math

import numpy as np

from eal.agents.base import Agent, AgentContext

__all__ = ["FrontierAgent", "RandomWalkAgent", "SweepAgent"]


class RandomWalkAgent(Agent):
    """A uniformly random legal action at every step."""

    name = "random"

    def plan(self, state: int) -> list[int]:
        legal = [a for a, _ in self.ctx.lattice.transitions(state)]
        return [int(self.ctx.rng.choice(legal))]


def sweep_actions(pitch: int, n_yaw: int, n_pitch: int) -> list[int]:
    """Actions that visit every yaw at every pitch from the current cell: up to the top
    pitch, then a full turn at each pitch on the way down."""
    actions = [6] * pitch
    for p in range(n_pitch):
        actions += [5] * n_yaw
        if p + 1 < n_pitch:
            actions.append(7)
    return actions


class SweepAgent(Agent):
    """Walks to a random destination, then sweeps every yaw and pitch there."""

    name = "sweep"

    def plan(self, state: int) -> list[int]:
        goal = self.random_goal(state)
        self.destinations.append(goal)
        path = self.path_to(state, goal)
        lattice = self.ctx.lattice
        return path + sweep_actions(lattice.state(goal)[3], lattice.n_yaw, lattice.n_pitch)


class FrontierAgent(Agent):
    """Frontier-Based Exploration (Yamauchi 1997) on the lattice.

    A cell is *seen* when it lies in the camera's 90° cone within ``depth`` metres of a
    visited pose; frontier cells are unseen reachable cells next to seen ones. The agent goes
    to the nearest frontier state (fewest actions), facing it, and repeats; with no frontier
    left it walks to a random destination.
    """

    name = "frontier"

    def __init__(self, ctx: AgentContext, *, depth_m: float = 1.0, cell_m: float = 0.25,
                 cone_deg: float = 90.0) -> None:
        super().__init__(ctx)
        h, w = ctx.lattice.height, ctx.lattice.width
        self.seen = np.zeros((h, w), bool)
        self.depth_cells = depth_m / cell_m
        self.half_cone = math.radians(cone_deg) / 2
        ii, jj = np.mgrid[0:h, 0:w]
        self._cells = (ii, jj)

    def observe(self, state: int) -> None:
        """Marks the cells in view from ``state`` as seen."""
        i, j, yaw, _ = self.ctx.lattice.state(state)
        heading = 2 * math.pi * yaw / self.ctx.lattice.n_yaw  # clockwise from +i
        di, dj = self._cells[0] - i, self._cells[1] - j
        dist = np.hypot(di, dj)
        bearing = np.arctan2(dj, di)  # angle from +i towards +j
        diff = np.abs((bearing - heading + np.pi) % (2 * np.pi) - np.pi)
        self.seen |= (dist <= self.depth_cells) & ((diff <= self.half_cone) | (dist == 0))

    def next_action(self, state: int) -> int:
        self.observe(state)
        return super().next_action(state)

    def state_dict(self) -> dict:
        return {**super().state_dict(), "seen": np.flatnonzero(self.seen).tolist()}

    def load_state_dict(self, state: dict) -> None:
        super().load_state_dict(state)
        self.seen[:] = False
        self.seen.flat[np.asarray(state["seen"], np.int64)] = True

    def plan(self, state: int) -> list[int]:
        lattice = self.ctx.lattice
        free = lattice.reachable
        unseen = free & ~self.seen
        near_seen = np.zeros_like(self.seen)
        near_seen[1:] |= self.seen[:-1]
        near_seen[:-1] |= self.seen[1:]
        near_seen[:, 1:] |= self.seen[:, :-1]
        near_seen[:, :-1] |= self.seen[:, 1:]
        frontier = unseen & near_seen
        dist = lattice.distances(state).reshape(lattice.shape)
        per_cell = np.where(dist >= 0, dist, np.iinfo(np.int64).max)
        best_cell_dist = per_cell.min(axis=(2, 3))
        candidates = frontier & (best_cell_dist < np.iinfo(np.int64).max) & (best_cell_dist > 0)
        if not candidates.any():
            goal = self.random_goal(state)
        else:
            cells = np.argwhere(candidates)
            d = best_cell_dist[candidates]
            i, j = cells[int(np.argmin(d))]
            flat = per_cell[i, j].reshape(-1)
            goal = lattice.index((int(i), int(j), 0, 0)) + int(np.argmin(flat))
        self.destinations.append(goal)
        path = self.path_to(state, goal)
        return path or [int(self.ctx.rng.choice([a for a, _ in lattice.transitions(state)]))]
