"""The README's Python example runs as written, and its two Quick start commands are the
scripts .ci/run calls."""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_readme_python_example_runs(capsys):
    text = (ROOT / "README.md").read_text()
    block = re.search(r"```python\n(.*?)```", text, re.S).group(1)
    exec(compile(block, "README.md", "exec"), {})
    assert capsys.readouterr().out.strip().endswith("1")


def test_quick_start_commands_match_ci():
    text = (ROOT / "README.md").read_text()
    quick = text[text.index("## Quick start"):]
    commands = re.findall(r"```bash\n(.*?)\n```", quick, re.S)[:2]
    assert commands[0].startswith("bash scripts/setup.sh && ") and "eal run" in commands[0]
    assert commands[1] == "bash scripts/test.sh"
    ci = (ROOT / ".ci" / "run").read_text()
    assert "bash scripts/setup.sh" in ci and "bash scripts/test.sh" in ci
