"""What every agent shares: the context it may read, and path following."""

from __future__ import annotations

from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from eal._eal import Lattice
from eal.camera import Camera

__all__ = ["Agent", "AgentContext"]


@dataclass
class AgentContext:
    """What an agent may read (never the ground truth).

    Attributes:
        lattice, camera: of the environment.
        visited: bool ``(H, W)`` cells visited so far (updated by the loop).
        buffer_states: callable returning the flat states of the collection buffer.
        feedback: callable returning the current score of every buffer frame (same order).
        rng: the agent's seeded generator.
    """

    lattice: Lattice
    camera: Camera
    visited: np.ndarray
    buffer_states: Callable[[], np.ndarray]
    feedback: Callable[[], np.ndarray]
    rng: np.random.Generator


class Agent:
    """Base class: follows a queue of planned actions, asking :meth:`plan` for more."""

    name = "agent"

    def __init__(self, ctx: AgentContext) -> None:
        self.ctx = ctx
        self._queue: deque[int] = deque()
        self.destinations: list[int] = []

    def plan(self, state: int) -> list[int]:
        """A new list of actions from ``state`` (at least one)."""
        raise NotImplementedError

    def next_action(self, state: int) -> int:
        """The next legal action from ``state``."""
        if not self._queue:
            self._queue.extend(self.plan(state))
        action = self._queue.popleft() if self._queue else None
        legal = {a for a, _ in self.ctx.lattice.transitions(state)}
        if action is None or action not in legal:
            # A plan made stale (e.g. by a teleport) is dropped; a random legal move instead.
            self._queue.clear()
            action = int(self.ctx.rng.choice(sorted(legal)))
        return int(action)

    def on_retrain(self) -> None:
        """Called after each retrain (predictions, and so scores, have changed)."""

    def state_dict(self) -> dict:
        """What a resumed run needs to continue exactly as an uninterrupted one."""
        return {"rng": self.ctx.rng.bit_generator.state, "queue": list(self._queue),
                "destinations": list(self.destinations)}

    def load_state_dict(self, state: dict) -> None:
        self.ctx.rng.bit_generator.state = state["rng"]
        self._queue = deque(int(a) for a in state["queue"])
        self.destinations = [int(d) for d in state["destinations"]]

    def path_to(self, state: int, goal: int) -> list[int]:
        return list(self.ctx.lattice.shortest_path(state, goal))

    def random_goal(self, state: int) -> int:
        states = self.ctx.lattice.reachable_states()
        dist = self.ctx.lattice.distances(state)
        reachable = states[(dist[states] > 0)]
        if len(reachable) == 0:
            return state
        return int(reachable[self.ctx.rng.integers(len(reachable))])
