"""The Adaptive agent (paper §III-C): path-aware Bayesian optimisation of the score."""

from __future__ import annotations

import numpy as np

from eal._eal import plan
from eal.agents.base import Agent, AgentContext
from eal.errors import PlanningError
from eal.surrogate import ForestSurrogate

__all__ = ["AdaptiveAgent"]


class AdaptiveAgent(Agent):
    """Fits the forest surrogate before each acquisition, plans to the best of ``candidates``
    random destinations by mean UCB along the cheapest path, and follows the whole path."""

    name = "adaptive"

    def __init__(self, ctx: AgentContext, *, candidates: int = 50, kappa: float = 3.0,
                 n_estimators: int = 100, surrogate: str = "sklearn") -> None:
        super().__init__(ctx)
        self.candidates = candidates
        self.surrogate = ForestSurrogate(ctx.lattice, kappa=kappa,
                                         seed=int(ctx.rng.integers(2**31)),
                                         n_estimators=n_estimators, backend=surrogate)
        self.last_ucb: np.ndarray | None = None

    def refit(self) -> np.ndarray:
        states = self.ctx.buffer_states()
        self.surrogate.fit(states, self.ctx.feedback() if len(states) else [])
        self.last_ucb = self.surrogate.ucb()
        return self.last_ucb

    def plan(self, state: int) -> list[int]:
        ucb = self.refit()
        try:
            decision = plan(self.ctx.lattice, ucb, self.ctx.visited, state,
                            candidates=self.candidates, seed=int(self.ctx.rng.integers(2**63)))
        except PlanningError:
            return []  # nowhere to go: next_action takes a random legal move
        self.destinations.append(decision.destination_index)
        return decision.actions

    def on_retrain(self) -> None:
        self.refit()
