"""Navigation agents: Adaptive (ours), Frontier-Based Exploration, Sweep and Random walk.

Every agent answers ``next_action(state)`` with a legal action id; the round loop calls it
exactly T times a round.
"""

from eal.agents.adaptive import AdaptiveAgent
from eal.agents.base import Agent, AgentContext
from eal.agents.baselines import FrontierAgent, RandomWalkAgent, SweepAgent

AGENTS = {
    "adaptive": AdaptiveAgent,
    "frontier": FrontierAgent,
    "sweep": SweepAgent,
    "random": RandomWalkAgent,
}
"""The agents by name."""

__all__ = ["AGENTS", "AdaptiveAgent", "Agent", "AgentContext", "FrontierAgent",
           "RandomWalkAgent", "SweepAgent"]
