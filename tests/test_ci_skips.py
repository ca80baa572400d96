"""The CI rule for skips: with ``CI`` set, a skip fails the run unless marked
``needs_hardware``; without ``CI``, skips are only reported."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent

CASES = '''
import pytest

def test_runs():
    assert True

def test_skips_for_a_missing_package():
    pytest.importorskip("no_such_package_eal")

@pytest.mark.needs_hardware("a GPU")
def test_skips_for_hardware():
    pytest.skip("no GPU")
'''


def _pytest(tmp_path: Path, ci: bool) -> subprocess.CompletedProcess:
    (tmp_path / "test_cases.py").write_text(CASES)
    env = {k: v for k, v in os.environ.items() if k != "CI"}
    if ci:
        env["CI"] = "true"
    env["PYTHONPATH"] = os.pathsep.join([str(HERE), env.get("PYTHONPATH", "")])
    return subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "ci_skips", "-p",
                           "no:cacheprovider", str(tmp_path / "test_cases.py")],
                          capture_output=True, text=True, cwd=tmp_path, env=env, timeout=120)


def test_a_skip_fails_under_ci_unless_marked(tmp_path):
    run = _pytest(tmp_path, ci=True)
    assert run.returncode == 1, run.stdout
    assert "1 failed, 1 passed, 1 skipped" in run.stdout
    assert "skipped under CI without a needs_hardware mark" in run.stdout


def test_skips_are_only_reported_without_ci(tmp_path):
    run = _pytest(tmp_path, ci=False)
    assert run.returncode == 0, run.stdout
    assert "1 passed, 2 skipped" in run.stdout
