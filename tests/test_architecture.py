"""How a run is put together: one backend interface looked up by name, and no import circle
among eal's modules (imports inside functions count too)."""

from __future__ import annotations

import ast
import json
from dataclasses import replace
from pathlib import Path
from types import SimpleNamespace

import pytest

import eal

PACKAGE = Path(eal.__file__).parent


def _modules() -> dict[str, Path | None]:
    mods: dict[str, Path | None] = {"eal._eal": None}  # the native module: a leaf
    for path in PACKAGE.rglob("*.py"):
        parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
        name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
        mods[name] = path
    return mods


def import_graph(typing: bool = False) -> dict[str, set[str]]:
    """eal module -> the eal modules it imports anywhere (with ``typing``, under
    ``TYPE_CHECKING`` too)."""
    mods = _modules()

    def owner(name: str) -> str:
        while name and name not in mods:
            name = name.rpartition(".")[0]
        return name

    graph: dict[str, set[str]] = {m: set() for m in mods}
    for module, path in mods.items():
        if path is None:
            continue
        tree = ast.parse(path.read_text())
        typing_only = {id(n) for node in ast.walk(tree) if isinstance(node, ast.If)
                       and "TYPE_CHECKING" in ast.unparse(node.test) for n in ast.walk(node)}
        for node in ast.walk(tree):
            if id(node) in typing_only and not typing:
                continue
            targets = []
            if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                targets = [f"{node.module}.{a.name}" if f"{node.module}.{a.name}" in mods
                           else node.module for a in node.names]
            elif isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            for target in targets:
                if target.split(".")[0] == "eal" and owner(target) not in ("", module):
                    graph[module].add(owner(target))
    return graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components of more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    found: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def test_no_import_circle():
    graph = import_graph()
    assert cycles(graph) == []
    assert cycles(import_graph(typing=True)) == []  # type-only imports make no circle either
    # The checker sees a circle when there is one.
    assert cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": set()}) == [["a", "b", "c"]]


def test_run_names_no_backend_and_plots_no_loop_kind():
    graph = import_graph()
    backends = {m for m in graph if m.startswith("eal.backends.") and m != "eal.backends.base"}
    collectors = {"eal.loop.lattice_walk", "eal.loop.replay", "eal.loop"}
    assert not graph["eal.run"] & (backends | collectors | {"eal.envs.suite"})
    assert "eal.loop.rounds" in graph["eal.run"]  # the one round driver
    assert not graph["eal.plots"] & (collectors | {"eal.loop.rounds", "eal.backends"})


def test_the_registry_knows_the_built_in_backends():
    from eal.backends import backend_names, get_backend

    assert {"house", "thor", "replay"} <= set(backend_names())
    assert get_backend("house").default_preset == "quick"
    assert get_backend("replay").default_preset == "robot"
    assert get_backend("thor").default_preset == "thor"
    with pytest.raises(eal.InputError, match="env must be one of"):
        get_backend("gazebo")
    with pytest.raises(TypeError):
        from eal.backends import register_backend

        register_backend(object())


def test_a_new_backend_is_one_registered_class(tmp_path, monkeypatch):
    """eal.run drives a backend it has never heard of through the interface alone."""
    import numpy as np

    import eal.backends as backends
    from eal.backends import Backend, Scene
    from eal.config import PRESETS
    from eal.run import run

    calls = []

    class ToyScene(Scene):
        @property
        def class_names(self):
            return ["thing"]

        def initial_detector(self, workdir):
            calls.append("detector")
            return SimpleNamespace(provenance={"source": "toy"})

        def eval_set(self):
            calls.append("eval")
            return np.zeros((1, 8, 8, 3), np.uint8), []

        def collector(self):
            calls.append("collector")
            return SimpleNamespace(where="the toy scene", agent_name="toy",
                                   draw_map=lambda plt, annotated: None)

        def close(self):
            calls.append("close")

    class ToyBackend(Backend):
        name = "toy"
        suite = "toy-suite-v0"

        def run_name(self, config):
            return "toy"

        def open(self, config, progress):
            return ToyScene(config, progress)

    class ToyRounds:
        """The round driver, standing in (it is tested with real collectors elsewhere): it
        gets the toy scene's detector, held-out set and collector."""

        def __init__(self, config, detector, eval_set, collector, run_dir, **kwargs):
            calls.append(("rounds", collector.where))
            self.collector, self.run_dir, self.annotated = collector, run_dir, {}
            self.metrics = [{"round": 0, "map50": 0.25}, {"round": 1, "map50": 0.5}]
            self.method, self.where = "random / toy", collector.where
            self.buffer = SimpleNamespace(frames=SimpleNamespace(folder=None))

        def run(self, resume):
            return self.metrics

    import eal.loop.rounds

    monkeypatch.setattr(eal.loop.rounds, "ActiveLearningRounds", ToyRounds)
    monkeypatch.setitem(backends._REGISTERED, "toy", ToyBackend())
    metrics = run(replace(PRESETS["quick"], env="toy"), tmp_path / "run",
                  progress=lambda _: None)
    assert metrics[-1]["map50"] == 0.5
    assert calls == ["detector", "eval", "collector", ("rounds", "the toy scene"), "close"]
    saved = json.loads((tmp_path / "run" / "config.json").read_text())
    assert saved["suite"] == "toy-suite-v0" and saved["initial_detector"] == {"source": "toy"}


DATA_TABLES = {"eal.envs.house.catalog"}
"""Modules that are tables of data (the house catalogue's objects), not code."""


def test_no_module_over_400_lines_and_each_says_what_it_holds():
    long = {}
    for module, path in _modules().items():
        if path is None:
            continue
        text = path.read_text()
        tree = ast.parse(text)
        assert ast.get_docstring(tree), f"{module} has no docstring saying what it holds"
        if module not in DATA_TABLES and len(text.splitlines()) > 400:
            long[module] = len(text.splitlines())
    assert not long, long


def test_the_cli_offers_exactly_the_scores_and_agents_there_are():
    import argparse

    from eal.agents import AGENTS
    from eal.cli import main
    from eal.scoring import SCORES

    seen = {}
    real = argparse.ArgumentParser.parse_args

    def spy(self, args=None, namespace=None):
        for action in self._subparsers._group_actions[0].choices["run"]._actions:
            if action.dest in ("score", "agent"):
                seen[action.dest] = set(action.choices)
        raise SystemExit(0)

    argparse.ArgumentParser.parse_args = spy
    try:
        with pytest.raises(SystemExit):
            main(["run"])
    finally:
        argparse.ArgumentParser.parse_args = real
    assert seen == {"score": set(SCORES), "agent": set(AGENTS)}


def test_each_config_section_is_checked_by_the_module_that_owns_it():
    from dataclasses import replace

    from eal.config import PRESETS, SECTION_CHECKS, SECTIONS

    owners = {"selection": "eal.selection", "agent": "eal.agents", "env": "eal.backends.registry",
              "oracle": "eal.oracle"}
    assert {check.__module__ for check in SECTION_CHECKS.values()} == set(owners.values())
    for section, check in SECTION_CHECKS.items():
        assert check.__module__ == owners[section]
        # Each check takes exactly its section's settings, by their flat names.
        quick = {name: getattr(PRESETS["quick"], name) for name in SECTIONS[section].values()}
        check(**quick)  # the preset passes its own section
        with pytest.raises(TypeError):
            check(**quick, not_a_setting=1)
    # Every section but the budget (the run's own, checked in eal.config) has its owner.
    assert set(SECTION_CHECKS) == set(SECTIONS) - {"budget"}
    # An owner's check refuses what the whole configuration refuses, with the same words.
    from eal.agents import check_settings

    agent = {name: getattr(PRESETS["quick"], name) for name in SECTIONS["agent"].values()}
    with pytest.raises(eal.InputError, match="kappa must be a finite number >= 0"):
        check_settings(**{**agent, "kappa": -1.0})
    with pytest.raises(eal.InputError, match="kappa must be a finite number >= 0"):
        replace(PRESETS["quick"], kappa=-1.0)


def test_both_collectors_keep_the_shared_view_one_way():
    from eal.loop.collector import SharedView
    from eal.loop.lattice_walk import LatticeWalk
    from eal.loop.replay import TrajectoryReplay

    assert issubclass(LatticeWalk, SharedView) and issubclass(TrajectoryReplay, SharedView)

    class Unbound(SharedView):
        pass

    with pytest.raises(RuntimeError, match=r"Unbound\.bind was not called"):
        _ = Unbound()._shared
