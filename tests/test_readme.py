"""The README's and getting-started page's Python examples run as written, the README stays
short, and its two Quick start commands are the scripts .ci/run calls."""

from __future__ import annotations

import inspect
import re
from pathlib import Path

import eal

ROOT = Path(__file__).resolve().parents[1]


def _python_blocks(path: Path) -> list[str]:
    return re.findall(r"```python\n(.*?)```", path.read_text(), re.S)


def test_readme_whole_run_example_calls_the_real_entry_point(monkeypatch, capsys):
    """The README's block, with run_experiment's arguments bound to its real signature and
    the run itself replaced (a whole run is tests/test_export.py's)."""
    from eal.config import load_config
    from eal.run import RunResult, run_experiment

    calls = []

    def fake(*args, **kwargs):
        bound = inspect.signature(run_experiment).bind(*args, **kwargs)
        calls.append(bound.arguments)
        config = load_config(bound.arguments["config"])
        return RunResult(Path(bound.arguments["out"]), config,
                         [{"map50": 0.6}, {"map50": 0.7}])

    monkeypatch.setattr(eal, "run_experiment", fake)
    (block,) = _python_blocks(ROOT / "README.md")
    exec(compile(block, "README.md", "exec"), {})
    assert calls and calls[0]["config"] == "quick"
    assert capsys.readouterr().out.strip() == "[0.6, 0.7]"


def test_getting_started_kernel_example_runs(capsys):
    blocks = _python_blocks(ROOT / "docs" / "getting-started.md")
    kernels = next(b for b in blocks if "eal.Lattice" in b)
    exec(compile(kernels, "getting-started.md", "exec"), {})
    assert capsys.readouterr().out.strip().endswith("1")


def test_readme_is_short():
    assert len((ROOT / "README.md").read_text().splitlines()) <= 150


def test_quick_start_commands_match_ci():
    text = (ROOT / "README.md").read_text()
    quick = text[text.index("## Quick start"):]
    commands = re.findall(r"```bash\n(.*?)\n```", quick, re.S)[:2]
    assert commands[0].startswith("bash scripts/setup.sh && ") and "eal run" in commands[0]
    assert commands[1] == "bash scripts/test.sh"
    ci = (ROOT / ".ci" / "run").read_text()
    assert "bash scripts/setup.sh" in ci and "bash scripts/test.sh" in ci


def test_getting_started_config_example_loads(tmp_path):
    from eal.config import load_config

    text = (ROOT / "docs" / "getting-started.md").read_text()
    (tmp_path / "run.toml").write_text(re.search(r"```toml\n(.*?)```", text, re.S).group(1))
    config = load_config("quick", tmp_path / "run.toml")
    assert (config.rounds, config.agent, config.env, config.detector.retrain_interpolation) == \
        (3, "adaptive", "house", 0.25)
