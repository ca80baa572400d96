"""The package's surface: exports, the stub file against the extension, and exceptions."""

from __future__ import annotations

import ast
import inspect
from pathlib import Path

import numpy as np
import pytest

import eal
import eal._eal as native

STUB = Path(eal.__file__).with_name("_eal.pyi")


def _stub_tree():
    return ast.parse(STUB.read_text())


def test_all_is_exported_and_sorted():
    for name in eal.__all__:
        assert hasattr(eal, name), name
    assert sorted(eal.__all__) == eal.__all__
    assert (Path(eal.__file__).parent / "py.typed").exists()


def test_stub_matches_extension():
    tree = _stub_tree()
    stub_names = {n.name for n in tree.body if isinstance(n, ast.FunctionDef | ast.ClassDef)}
    stub_names |= {n.target.id for n in tree.body if isinstance(n, ast.AnnAssign)}
    runtime = {n for n in dir(native) if not n.startswith("_") or n == "__version__"}
    assert stub_names - {"StateLike"} == runtime - {"StateLike"}
    for node in tree.body:
        if isinstance(node, ast.FunctionDef):
            sig = inspect.signature(getattr(native, node.name))
            stub_params = [a.arg for a in node.args.args]
            assert list(sig.parameters) == stub_params, node.name
            stub_defaults = [ast.literal_eval(d) for d in node.args.defaults]
            runtime_defaults = [p.default for p in sig.parameters.values()
                                if p.default is not inspect.Parameter.empty]
            assert stub_defaults == runtime_defaults, node.name
        if isinstance(node, ast.ClassDef):
            cls = getattr(native, node.name)
            for item in node.body:
                if isinstance(item, ast.FunctionDef) and not item.name.startswith("__"):
                    assert hasattr(cls, item.name), f"{node.name}.{item.name}"
            public = {m for m in dir(cls) if not m.startswith("_")}
            stubbed = {i.name for i in node.body if isinstance(i, ast.FunctionDef)}
            assert public <= stubbed, f"{node.name}: {public - stubbed} missing from the stub"


def test_rust_function_through_the_extension():
    lattice = eal.Lattice(np.ones((2, 3), bool), 4, 1)
    assert lattice.shape == (2, 3, 4, 1) and lattice.n_states == 24
    p = eal.plan(lattice, np.zeros(lattice.shape), np.zeros((2, 3), bool), (0, 0, 1, 0),
                 candidates=[(0, 2, 1, 0)])
    assert p.path == [(0, 1, 1, 0), (0, 2, 1, 0)] and p.actions == [0, 0]


def test_exception_hierarchy():
    assert issubclass(eal.InputError, eal.EalError) and issubclass(eal.InputError, ValueError)
    assert issubclass(eal.PlanningError, eal.EalError)
    with pytest.raises(eal.InputError, match="n_yaw"):
        eal.Lattice(np.ones((2, 2), bool), n_yaw=5)
    with pytest.raises(ValueError):
        eal.kmedoids(np.zeros((2, 2), np.float32), 5)


def test_version():
    assert eal.__version__ == native.__version__
    assert eal.__version__.count(".") == 2


def test_native_docstrings_say_what_each_function_does():
    """help(eal.plan) and the others describe the call itself, not a pointer elsewhere."""
    for name in ("plan", "discrepancy", "discrepancy_batch", "ccms", "kmedoids", "Lattice",
                 "Plan", "Forest"):
        doc = getattr(native, name).__doc__ or ""
        assert len(doc) > 120 and not doc.lstrip().startswith("See "), name


def test_setup_installs_the_extras_pyproject_declares_pinned_by_constraints():
    """One source of truth: scripts/setup.sh installs what pyproject.toml's extras list (via
    scripts/requirements.py), and constraints.txt only pins packages those extras name."""
    import re
    import subprocess
    import sys

    root = Path(__file__).resolve().parents[1]
    listed = subprocess.run([sys.executable, str(root / "scripts" / "requirements.py"), "all",
                             "dev"], capture_output=True, text=True, check=True).stdout
    names = {re.split(r"[<>=!;\[ ]", line, maxsplit=1)[0].lower()
             for line in listed.splitlines() if line.strip()}
    assert {"torch", "ultralytics", "mujoco", "tqdm", "matplotlib", "scipy", "pytest"} <= names
    pinned = {line.split("==")[0].strip().lower()
              for line in (root / "constraints.txt").read_text().splitlines()
              if line.strip() and not line.startswith("#")}
    assert pinned and pinned <= names, pinned - names
    setup = (root / "scripts" / "setup.sh").read_text()
    assert "scripts/requirements.py all dev" in setup and "-c constraints.txt" in setup
    assert "torch>=" not in setup  # no second, hand-kept list
    bad = subprocess.run([sys.executable, str(root / "scripts" / "requirements.py"), "nope"],
                         capture_output=True, text=True)
    assert bad.returncode != 0 and "unknown extra" in bad.stderr


def test_every_third_party_import_is_declared_by_an_extra():
    """What eal imports (at module level or inside functions) comes from a distribution that
    pyproject.toml declares, directly or as a dependency of one it declares: a user who
    installs the extras never meets a ModuleNotFoundError for an undeclared package."""
    import re
    import subprocess
    import sys
    from importlib import metadata

    root = Path(__file__).resolve().parents[1]
    imported: dict[str, set[str]] = {}
    for path in (root / "python" / "eal").rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names = [node.module]
            for name in names:
                top = name.split(".")[0]
                if top != "eal" and top not in sys.stdlib_module_names:
                    imported.setdefault(top, set()).add(path.name)

    def requirement_names(lines):
        return {re.split(r"[<>=!;\[ ~]", r.strip(), maxsplit=1)[0].lower().replace("_", "-")
                for r in lines if r.strip()}

    def extra(*extras):
        listed = subprocess.run([sys.executable, str(root / "scripts" / "requirements.py"),
                                 *extras], capture_output=True, text=True, check=True).stdout
        return requirement_names(listed.splitlines())

    def closure(names):
        seen, todo = set(), list(names)
        while todo:
            name = todo.pop()
            if name in seen:
                continue
            seen.add(name)
            try:
                requires = metadata.requires(name) or []
            except metadata.PackageNotFoundError:
                continue
            todo += requirement_names(r for r in requires if "extra ==" not in r)
        return seen

    declared = closure(extra("all", "thor"))
    providers = {k: {d.lower().replace("_", "-") for d in v}
                 for k, v in metadata.packages_distributions().items()}
    providers.setdefault("ai2thor", {"ai2thor"})  # not installable here (needs its build)
    missing = {module: sorted(where) for module, where in imported.items()
               if not providers.get(module, {module}) & declared}
    assert not missing, f"imported but no extra declares them: {missing}"
    # What `eal run` itself needs is in eal[run], not only in some other extra.
    run = closure(extra("run"))
    for module in ("tqdm", "matplotlib", "cv2", "mujoco", "torch", "ultralytics", "sklearn"):
        assert providers.get(module, {module}) & run, module
