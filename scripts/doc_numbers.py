"""Checks the numbers that docs quote against the files they come from.

Every Markdown table with a decimal number in it must be preceded (within the three lines
above it) by a comment naming its sources, paths relative to the document's folder::

    <!-- numbers: results-cpu/adapt/targets.json results-cpu/adapt/map50_by_round.csv -->

Each decimal number of the table's body (``0.612``, ``+0.080``, ``[0.511, 0.557]``, ``53.7``,
a ratio ``1.29x``) must then be a value of one of those files rounded to the digits shown: a
CSV's cells, a JSON file's numbers at any depth, or a Markdown file's numbers. A number shown
as a percentage of a fraction in the source (``67.1`` for 0.671), or in milliseconds for
seconds (``15.7`` for 0.0157), counts too; signs are compared as shown, with the magnitude
accepted as well (a loss written as a positive "lose 0.188").

    python scripts/doc_numbers.py [--sourced-only] docs/results-cpu.md [more.md ...]

exits 1 listing every number without a source value, and every table without sources
(with ``--sourced-only``, tables that name no source are left unchecked).
"""

from __future__ import annotations

import csv
import json
import math
import re
import sys
from functools import cache
from pathlib import Path

SOURCES = re.compile(r"<!--\s*numbers:\s*(.*?)\s*-->")
# A ratio written with its unit (``1.29x``) is a number too; other letters glued to digits
# (``1.5e-3``, ``0.35a``) are not.
DECIMAL = re.compile(r"(?<![\w.])[-+−]?\d+\.\d+(?=x\b|(?![\w.]))")
FLOAT_TEXT = re.compile(r"[-+]?(?:\d+\.\d*|\.\d+|\d+)(?:[eE][-+]?\d+)?")


@cache
def _values(path: Path) -> tuple[float, ...]:
    """Every number a source file holds (read once however many tables name it)."""
    return tuple(_read_values(path))


def _read_values(path: Path) -> list[float]:
    text = path.read_text()
    if path.suffix == ".json":
        out: list[float] = []

        def walk(value: object) -> None:
            if isinstance(value, bool):
                return
            if isinstance(value, int | float):
                out.append(float(value))
            elif isinstance(value, dict):
                for v in value.values():
                    walk(v)
            elif isinstance(value, list):
                for v in value:
                    walk(v)
        walk(json.loads(text))
        return out
    if path.suffix == ".csv":
        out = []
        for row in csv.reader(text.splitlines()):
            for cell in row:
                try:
                    out.append(float(cell))
                except ValueError:
                    continue
        return out
    return [float(m) for m in FLOAT_TEXT.findall(text)]


def _matches(shown: str, values: list[float]) -> bool:
    digits = len(shown.split(".")[1])
    number = float(shown.replace("−", "-"))
    tolerance = 0.5 * 10 ** -digits + 1e-9
    for v in values:
        for candidate in (v, 100 * v, 1000 * v):
            if math.isfinite(candidate) and abs(abs(candidate) - abs(number)) <= tolerance:
                return True
    return False


def _tables(lines: list[str]) -> list[tuple[int, list[str], list[str]]]:
    """``(first line number, source paths, body lines)`` of every table."""
    tables = []
    k = 0
    while k < len(lines):
        if lines[k].startswith("|") and k + 1 < len(lines) and \
                re.match(r"^\|[\s:|-]+\|\s*$", lines[k + 1]):
            start = k
            end = k + 2
            while end < len(lines) and lines[end].startswith("|"):
                end += 1
            sources: list[str] = []
            for back in lines[max(0, start - 3):start]:
                match = SOURCES.search(back)
                if match:
                    sources = match.group(1).split()
            tables.append((start + 1, sources, lines[start + 2:end]))
            k = end
        else:
            k += 1
    return tables


def sourced_tables(document: Path) -> int:
    """How many of a document's tables of numbers name their sources."""
    return sum(1 for _, sources, body in _tables(document.read_text().splitlines())
               if sources and any(DECIMAL.search(row) for row in body))


def check(document: Path, require_sources: bool = True) -> list[str]:
    """The problems of one document (empty: every quoted number has its source). Without
    ``require_sources``, a table that names no source is not checked (measurements kept in
    no file: a run's console, an earlier version's numbers)."""
    problems = []
    lines = document.read_text().splitlines()
    for line_no, sources, body in _tables(lines):
        numbers = [(i, n) for i, row in enumerate(body) for n in DECIMAL.findall(row)]
        if not numbers or (not sources and not require_sources):
            continue
        if not sources:
            problems.append(f"{document}:{line_no}: a table of numbers without a "
                            f"'<!-- numbers: FILE ... -->' comment above it")
            continue
        values: list[float] = []
        for rel in sources:
            path = document.parent / rel
            if not path.is_file():
                problems.append(f"{document}:{line_no}: source {rel} does not exist")
                continue
            values += _values(path.resolve())
        for i, shown in numbers:
            if not _matches(shown, values):
                problems.append(f"{document}:{line_no + 2 + i}: {shown} is in none of "
                                f"{sources}")
    return problems


def main(argv: list[str]) -> int:
    import argparse

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("documents", type=Path, nargs="+", metavar="DOC.md")
    parser.add_argument("--sourced-only", action="store_true",
                        help="leave the tables that name no source unchecked")
    args = parser.parse_args(argv)
    for doc in args.documents:
        if not doc.is_file():
            parser.error(f"{str(doc)!r} is not a file")
    problems = [p for doc in args.documents for p in check(doc, not args.sourced_only)]
    for p in problems:
        print(p)
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
