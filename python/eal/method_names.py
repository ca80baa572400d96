"""Methods in the paper's words: a run's ``score / agent`` method named as the paper names
it ("Prediction Discrepancy, Adaptive"), figure labels for a set of methods, and the
paper's comparisons among them (Figure 3: scores; Figure 5: agents)."""

from __future__ import annotations

from collections import defaultdict

__all__ = ["PAPER_NAMES", "comparisons", "method_labels", "method_name", "paper_names"]


PAPER_NAMES = {
    "discrepancy": "Prediction Discrepancy", "count": "Count", "entropy": "Entropy",
    "random": "Random", "oracle": "Oracle", "adaptive": "Adaptive",
    "frontier": "Frontier-Based Exploration", "sweep": "Sweep", "replay": "Replay",
}
"""The paper's names of eal's scores and agents, for figures."""


def paper_names(method: str) -> tuple[str, str]:
    """The paper's names of a ``score / agent`` method's two parts. The random walk agent is
    "Random walk", to tell it from the Random score."""
    score, _, agent = method.partition(" / ")
    agent_name = "Random walk" if agent == "random" else PAPER_NAMES.get(agent, agent)
    return PAPER_NAMES.get(score, score), agent_name


def method_name(method: str) -> str:
    """A ``score / agent`` method in the paper's names, e.g. "Prediction Discrepancy,
    Adaptive"."""
    return ", ".join(part for part in paper_names(method) if part)


def method_labels(methods: list[str]) -> dict[str, str]:
    """Figure labels of ``score / agent`` methods in the paper's names: the part that all of
    them share is left out (Figure 3 compares scores, Figure 5 agents)."""
    named = [paper_names(m) for m in methods]
    one_score = len({n[0] for n in named}) == 1
    one_agent = len({n[1] for n in named}) == 1
    labels = {}
    for method, (score, agent) in zip(methods, named, strict=True):
        if one_agent and not (one_score and len(methods) == 1):
            labels[method] = score
        elif one_score and len(methods) > 1:
            labels[method] = agent
        else:
            labels[method] = method_name(method)
    return labels


def comparisons(methods: list[str]) -> dict[str, list[str]]:
    """The paper's comparisons among ``score / agent`` methods: for each agent run with
    several scores, those methods (Figure 3: the scores with the Adaptive agent); for each
    score run with several agents, those (Figure 5: the agents with Prediction
    Discrepancy). Keys are titles in the paper's names; with no such group, all methods."""
    by_agent: dict[str, list[str]] = defaultdict(list)
    by_score: dict[str, list[str]] = defaultdict(list)
    for m in methods:
        score, _, agent = m.partition(" / ")
        by_agent[agent].append(m)
        by_score[score].append(m)
    out: dict[str, list[str]] = {}
    for agent, members in sorted(by_agent.items()):
        if len(members) > 1:
            out[f"Scores with the {paper_names(f'_ / {agent}')[1]} agent"] = members
    for score, members in sorted(by_score.items()):
        if len(members) > 1:
            out[f"Agents with {paper_names(f'{score} / _')[0]}"] = members
    return out or {"All methods": list(methods)}
