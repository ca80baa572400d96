"""Navigation agents: Adaptive (ours), Frontier-Based Exploration, Sweep and Random walk.

Every agent answers ``next_action(state)`` with a legal action id; the round loop calls it
exactly T times a round.
"""

from eal.agents.adaptive import AdaptiveAgent
from eal.agents.base import Agent, AgentContext
from eal.agents.baselines import FrontierAgent, RandomWalkAgent, SweepAgent
from eal.checks import check_choice, check_count, check_number
from eal.surrogate import SURROGATES

AGENTS = {
    "adaptive": AdaptiveAgent,
    "frontier": FrontierAgent,
    "sweep": SweepAgent,
    "random": RandomWalkAgent,
}
"""The agents by name."""


def check_settings(*, agent: str, candidates: int, kappa: float, forest_trees: int,
                   surrogate: str) -> None:
    """A configuration's ``[agent]`` section (``name``, ``candidates``, ``kappa``,
    ``forest_trees``, ``surrogate``), by the settings' flat names.

    Raises:
        InputError: an unknown agent or surrogate, a count out of range, a negative or
            non-finite ``kappa``.
    """
    check_choice("agent", agent, AGENTS)
    check_count("candidates", candidates, 1, 100_000)
    check_number("kappa", kappa, 0.0)
    check_count("forest_trees", forest_trees, 1, 10_000)
    check_choice("surrogate", surrogate, SURROGATES)

__all__ = ["AGENTS", "AdaptiveAgent", "Agent", "AgentContext", "FrontierAgent",
           "RandomWalkAgent", "SweepAgent", "check_settings"]
