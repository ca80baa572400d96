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
    visited pose and in line of sight: the segment from the agent's cell to it crosses no
    blocked cell (the agent's map is the lattice's reachable grid, so walls and furniture
    occlude; a blocked cell itself can be seen, what lies behind it cannot). Frontier cells
    are unseen reachable cells next to seen ones. The agent walks to the nearest frontier
    cell (fewest actions) and arrives turned towards the unseen space there: of the yaws at
    that cell, the one whose view would reveal the most unseen cells (ties: fewer actions).
    It repeats; with no frontier left it walks to a random destination.
    """

    name = "frontier"

    def __init__(self, ctx: AgentContext, *, depth_m: float = 1.0, cell_m: float = 0.25,
                 cone_deg: float = 90.0) -> None:
        super().__init__(ctx)
        h, w = ctx.lattice.height, ctx.lattice.width
        self.seen = np.zeros((h, w), bool)
        self.depth_cells = depth_m / cell_m
        self.half_cone = math.radians(cone_deg) / 2
        self._blocked = ~np.asarray(ctx.lattice.reachable, bool)
        # Offsets of the cells within reach, and per offset the cells its segment crosses
        # (sampled every quarter cell, the end cell excluded): line of sight is then one
        # lookup per crossed cell.
        r = math.ceil(self.depth_cells)
        di, dj = np.mgrid[-r:r + 1, -r:r + 1]
        near = np.hypot(di, dj) <= self.depth_cells
        self._offsets = np.stack([di[near], dj[near]], axis=1)
        self._bearings = np.arctan2(self._offsets[:, 1], self._offsets[:, 0])
        self._crossed = [self._segment(int(a), int(b)) for a, b in self._offsets]

    @staticmethod
    def _segment(di: int, dj: int) -> np.ndarray:
        n = max(1, math.ceil(4 * math.hypot(di, dj)))
        t = np.arange(1, n) / n
        cells = np.unique(np.stack([np.rint(t * di), np.rint(t * dj)], axis=1).astype(int),
                          axis=0)
        inner = ~(((cells[:, 0] == 0) & (cells[:, 1] == 0))
                  | ((cells[:, 0] == di) & (cells[:, 1] == dj)))
        return cells[inner]

    def visible(self, i: int, j: int, yaw: int) -> np.ndarray:
        """int ``(K, 2)`` cells in view from cell ``(i, j)`` facing ``yaw`` (cone, depth and
        line of sight on the reachable grid)."""
        h, w = self.seen.shape
        heading = 2 * math.pi * yaw / self.ctx.lattice.n_yaw  # clockwise from +i
        diff = np.abs((self._bearings - heading + np.pi) % (2 * np.pi) - np.pi)
        at_agent = (self._offsets == 0).all(axis=1)
        out = []
        for k in np.flatnonzero((diff <= self.half_cone) | at_agent):
            ti, tj = i + self._offsets[k, 0], j + self._offsets[k, 1]
            if not (0 <= ti < h and 0 <= tj < w):
                continue
            crossed = self._crossed[k] + (i, j)
            inside = ((crossed >= 0) & (crossed < (h, w))).all(axis=1)
            if inside.all() and not self._blocked[crossed[:, 0], crossed[:, 1]].any():
                out.append((ti, tj))
        return np.asarray(out, int).reshape(-1, 2)

    def observe(self, state: int) -> None:
        """Marks the cells in view from ``state`` as seen."""
        i, j, yaw, _ = self.ctx.lattice.state(state)
        cells = self.visible(i, j, yaw)
        self.seen[cells[:, 0], cells[:, 1]] = True

    def next_action(self, state: int) -> int:
        self.observe(state)
        return super().next_action(state)

    def state_dict(self) -> dict:
        return {**super().state_dict(), "seen": np.flatnonzero(self.seen).tolist()}

    def load_state_dict(self, state: dict) -> None:
        super().load_state_dict(state)
        self.seen[:] = False
        self.seen.flat[np.asarray(state["seen"], np.int64)] = True

    def frontier(self) -> np.ndarray:
        """bool ``(H, W)``: unseen reachable cells next to a seen cell."""
        unseen = self.ctx.lattice.reachable & ~self.seen
        near_seen = np.zeros_like(self.seen)
        near_seen[1:] |= self.seen[:-1]
        near_seen[:-1] |= self.seen[1:]
        near_seen[:, 1:] |= self.seen[:, :-1]
        near_seen[:, :-1] |= self.seen[:, 1:]
        return unseen & near_seen

    def plan(self, state: int) -> list[int]:
        lattice = self.ctx.lattice
        dist = lattice.distances(state).reshape(lattice.shape)
        never = np.iinfo(np.int64).max
        per_state = np.where(dist >= 0, dist, never)
        best_cell_dist = per_state.min(axis=(2, 3))
        candidates = self.frontier() & (best_cell_dist < never) & (best_cell_dist > 0)
        if not candidates.any():
            goal = self.random_goal(state)
        else:
            cells = np.argwhere(candidates)
            i, j = (int(v) for v in cells[int(np.argmin(best_cell_dist[candidates]))])
            goal = self._facing_unseen(i, j, per_state[i, j])
        self.destinations.append(goal)
        path = self.path_to(state, goal)
        return path or [int(self.ctx.rng.choice([a for a, _ in lattice.transitions(state)]))]

    def _facing_unseen(self, i: int, j: int, cell_dist: np.ndarray) -> int:
        """The state at cell ``(i, j)`` turned towards the most unseen cells (ties: the one
        reached in fewer actions); ``cell_dist`` is int ``(n_yaw, n_pitch)``."""
        lattice = self.ctx.lattice
        best = None
        for yaw in range(lattice.n_yaw):
            pitch = int(np.argmin(cell_dist[yaw]))
            if cell_dist[yaw, pitch] == np.iinfo(np.int64).max:
                continue
            cells = self.visible(i, j, yaw)
            gain = int((~self.seen[cells[:, 0], cells[:, 1]]).sum())
            key = (-gain, int(cell_dist[yaw, pitch]))
            if best is None or key < best[0]:
                best = (key, lattice.index((i, j, yaw, pitch)))
        assert best is not None  # the cell is reachable, so some yaw is
        return best[1]
