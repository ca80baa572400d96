"""Packaging: ``maturin build --release`` makes an abi3 wheel that installs and imports in a
fresh virtualenv, and whose ``run`` extra alone gives a working ``eal run``, ``eal sweep``,
``eal report`` and ``eal record`` (no undeclared dependency hides behind the test tools)."""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import subprocess
import sys
import venv
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    """The wheel ``maturin build --release`` makes of this tree (built once for the module)."""
    maturin = shutil.which("maturin")
    if maturin is None:
        pytest.skip("maturin is not installed")
    dist = tmp_path_factory.mktemp("dist")
    subprocess.run([maturin, "build", "--release", "-q", "--out", str(dist)], cwd=ROOT,
                   check=True, timeout=900)
    wheels = list(dist.glob("eal-*.whl"))
    assert len(wheels) == 1, wheels
    return wheels[0]


def _python(env_dir: Path) -> Path:
    return env_dir / ("Scripts" if os.name == "nt" else "bin") / "python"


@pytest.mark.slow
def test_abi3_wheel_installs_and_imports_in_a_fresh_virtualenv(tmp_path, wheel):
    assert "abi3" in wheel.name
    assert wheel.stat().st_size < 25 * 2**20  # the wheel stays small (weights included)
    import zipfile

    names = zipfile.ZipFile(wheel).namelist()
    shipped = [n for n in names if n.startswith("eal/weights/")]
    assert {Path(n).suffix for n in shipped} == {".safetensors", ".json"}, shipped
    env_dir = tmp_path / "fresh"
    venv.create(env_dir, with_pip=True)
    python = _python(env_dir)
    subprocess.run([python, "-m", "pip", "install", "-q", str(wheel)], check=True,
                   timeout=900)
    code = ("import numpy as np, eal; "
            "l = eal.Lattice(np.ones((3, 3), bool), 8, 1); "
            "p = eal.plan(l, np.zeros(l.shape), np.zeros((3, 3), bool), 0, candidates='all'); "
            "assert len(p.path) >= 1; "
            "import eal._eal, pathlib; "
            "assert (pathlib.Path(eal.__file__).parent / 'py.typed').exists(); "
            "assert (pathlib.Path(eal.__file__).parent / '_eal.pyi').exists(); "
            "assert list((pathlib.Path(eal.__file__).parent / 'weights').glob('*.safetensors')); "
            "print(eal.__version__)")
    out = subprocess.run([python, "-c", code], check=True, capture_output=True, text=True,
                         cwd=tmp_path, timeout=120)
    assert out.stdout.strip() == __import__("eal").__version__
    assert sys.executable != str(python)


def _run_extra_env(wheel: Path) -> Path:
    """A virtualenv holding the wheel and what its ``run`` extra declares, nothing else.

    Installing torch and its CUDA libraries takes minutes and 7 GB, so the environment is
    kept between test runs under ``$EAL_FRESH_VENVS`` (default ``~/.cache/eal/fresh-venvs``),
    keyed by what decides its contents: pyproject.toml's ``[project]`` table (the declared
    dependencies and extras), constraints.txt and the interpreter. A change to any of them
    makes a new one from nothing (and removes the old); built under a temporary name and
    renamed when complete, so an interrupted build is never reused. eal itself is reinstalled
    from the wheel every time.
    """
    try:
        import tomllib
    except ModuleNotFoundError:  # Python 3.10
        import tomli as tomllib
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    key = hashlib.sha256(json.dumps(
        [project, (ROOT / "constraints.txt").read_text(), sys.version]).encode()).hexdigest()
    root = Path(os.environ.get("EAL_FRESH_VENVS", Path.home() / ".cache" / "eal"
                               / "fresh-venvs"))
    env_dir = root / f"run-{key[:16]}"
    if not _python(env_dir).exists():
        for stale in root.glob("run-*"):
            shutil.rmtree(stale, ignore_errors=True)
        building = root / f"building-{key[:16]}"
        shutil.rmtree(building, ignore_errors=True)
        building.mkdir(parents=True)
        venv.create(building, with_pip=True)
        subprocess.run([_python(building), "-m", "pip", "install", "-q", "--no-cache-dir",
                        "-c", str(ROOT / "constraints.txt"), f"{wheel}[run]"],
                       check=True, timeout=1800)
        building.rename(env_dir)
    subprocess.run([_python(env_dir), "-m", "pip", "install", "-q", "--no-deps",
                    "--force-reinstall", str(wheel)], check=True, timeout=300)
    return env_dir


@pytest.mark.slow
def test_the_run_extra_alone_gives_a_working_eal_run_sweep_report_and_record(tmp_path, wheel):
    env_dir = _run_extra_env(wheel)
    bindir = _python(env_dir).parent
    env = {k: v for k, v in os.environ.items()
           if k not in ("PYTHONPATH", "VIRTUAL_ENV", "PYTHONHOME")}
    env.update(PATH=f"{bindir}{os.pathsep}{env.get('PATH', '')}", EAL_CACHE=str(tmp_path / "c"),
               MUJOCO_GL=env.get("MUJOCO_GL", "egl"), YOLO_OFFLINE="1")

    def eal(*args: str) -> None:
        done = subprocess.run([bindir / "eal", *args], cwd=tmp_path, env=env, timeout=900,
                              capture_output=True, text=True)
        assert done.returncode == 0, f"eal {' '.join(args)}:\n{done.stdout}\n{done.stderr}"

    # Only the declared closure is there: eal from this wheel, none of the test tools.
    probe = ("import importlib.util as u, pathlib, sys, eal; "
             f"assert pathlib.Path(eal.__file__).is_relative_to({str(env_dir)!r}), eal.__file__; "
             "assert all(u.find_spec(m) is None for m in ('pytest', 'hypothesis', 'mypy', 'ray')); "
             "print(eal.__version__)")
    done = subprocess.run([_python(env_dir), "-c", probe], cwd=tmp_path, env=env,
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr

    tiny = {"rounds": 1, "steps": 6, "annotations": 2, "eval_frames": 3, "forest_trees": 5,
            "detector": {"image_size": 96, "pretrain_houses": 1, "pretrain_frames": 3,
                         "pretrain_epochs": 1, "retrain_epochs": 1, "batch": 4}}
    (tmp_path / "tiny.json").write_text(json.dumps(tiny))
    (tmp_path / "sweep.json").write_text(json.dumps(
        {**tiny, "scores": ["entropy", "random"], "houses": [1000], "seeds": [0]}))
    eal("run", "--config", "tiny.json", "--out", "run")
    metrics = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert [r["round"] for r in metrics["rounds"]] == [0, 1]
    assert (tmp_path / "run" / "plots" / "map50.png").exists()
    eal("sweep", "--config", "sweep.json", "--out", "sweep", "--workers", "1")
    eal("report", "sweep")
    assert (tmp_path / "sweep" / "report" / "map50_by_round.png").exists()
    eal("record", "--out", "recorded", "--trajectories", "1", "--steps", "4", "--heldout", "2",
        "--pretrain", "2", "--image-size", "96")
    assert (tmp_path / "recorded").is_dir() and any((tmp_path / "recorded").iterdir())
