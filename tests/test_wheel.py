"""Packaging: ``maturin build --release`` makes an abi3 wheel that installs and imports in a
fresh virtualenv."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import venv
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.slow
def test_abi3_wheel_installs_and_imports_in_a_fresh_virtualenv(tmp_path):
    maturin = shutil.which("maturin")
    if maturin is None:
        pytest.skip("maturin is not installed")
    subprocess.run([maturin, "build", "--release", "-q", "--out", str(tmp_path / "dist")],
                   cwd=ROOT, check=True, timeout=900)
    wheels = list((tmp_path / "dist").glob("eal-*.whl"))
    assert len(wheels) == 1 and "abi3" in wheels[0].name
    assert wheels[0].stat().st_size < 25 * 2**20  # the wheel stays small (weights included)
    import zipfile

    names = zipfile.ZipFile(wheels[0]).namelist()
    shipped = [n for n in names if n.startswith("eal/weights/")]
    assert {Path(n).suffix for n in shipped} == {".pt", ".json"}, shipped
    env_dir = tmp_path / "fresh"
    venv.create(env_dir, with_pip=True)
    python = env_dir / ("Scripts" if os.name == "nt" else "bin") / "python"
    subprocess.run([python, "-m", "pip", "install", "-q", str(wheels[0])], check=True,
                   timeout=900)
    code = ("import numpy as np, eal; "
            "l = eal.Lattice(np.ones((3, 3), bool), 8, 1); "
            "p = eal.plan(l, np.zeros(l.shape), np.zeros((3, 3), bool), 0, candidates='all'); "
            "assert len(p.path) >= 1; "
            "import eal._eal, pathlib; "
            "assert (pathlib.Path(eal.__file__).parent / 'py.typed').exists(); "
            "assert (pathlib.Path(eal.__file__).parent / '_eal.pyi').exists(); "
            "assert list((pathlib.Path(eal.__file__).parent / 'weights').glob('*.pt')); "
            "print(eal.__version__)")
    out = subprocess.run([python, "-c", code], check=True, capture_output=True, text=True,
                         cwd=tmp_path, timeout=120)
    assert out.stdout.strip() == __import__("eal").__version__
    assert sys.executable != str(python)
