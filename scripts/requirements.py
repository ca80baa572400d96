"""Prints the requirements of eal's extras, one per line, read from pyproject.toml (the one
place they are declared), with the extras that name other extras (``eal[sim,yolo]``)
expanded. Usage: ``python scripts/requirements.py run gym dev``."""

from __future__ import annotations

import re
import sys
from pathlib import Path

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10
    import tomli as tomllib


def requirements(extras: list[str], table: dict[str, list[str]]) -> list[str]:
    out: list[str] = []
    seen: set[str] = set()
    todo = list(extras)
    while todo:
        extra = todo.pop(0)
        if extra in seen:
            continue
        if extra not in table:
            sys.exit(f"requirements: unknown extra {extra!r}; pyproject.toml has {sorted(table)}")
        seen.add(extra)
        for req in table[extra]:
            inner = re.fullmatch(r"eal\[([^\]]+)\]", req.strip())
            if inner:
                todo += [e.strip() for e in inner.group(1).split(",")]
            elif req not in out:
                out.append(req)
    return out


if __name__ == "__main__":
    pyproject = Path(__file__).resolve().parents[1] / "pyproject.toml"
    project = tomllib.loads(pyproject.read_text())["project"]
    print("\n".join(project["dependencies"] + requirements(
        sys.argv[1:], project["optional-dependencies"])))
