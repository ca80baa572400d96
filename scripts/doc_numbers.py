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

A source may be tied to one column of the table as ``cN=PATH`` (columns counted from 1, the
row names' first), to one row of its body as ``rN=PATH`` (counted from 1 below the header),
or to one cell as ``rNcM=PATH``. A number is checked against the files tied to its cell if
any are, else those tied to its row, else those tied to its column, else the untied ones; so
a wrong number that happens to equal a value of another row's or column's file is caught::

    <!-- numbers: c2=results-cpu/map50_by_round.csv c3=results-cpu/adapt/map50_by_round.csv -->

A JSON source may name the part of the file that holds the table's numbers as
``PATH#KEY.KEY`` (a list's items by index, ``methods.0``): only the numbers under that key
count, as ``r2c3=results-cpu/adapt/targets.json#missed_class_loss``.

``--columns`` prints, for each table with several untied sources, the fewest of its files
that hold every number of each column and of each row (a column that needs more files than
the others is worth a look), and checks nothing.
"""

from __future__ import annotations

import csv
import json
import math
import re
import sys
from collections.abc import Sequence
from functools import cache
from pathlib import Path

SOURCES = re.compile(r"<!--\s*numbers:\s*(.*?)\s*-->")
TIED_SOURCE = re.compile(r"^(r\d+c\d+|[cr]\d+)=(.+)$")
# A ratio written with its unit (``1.29x``) is a number too; other letters glued to digits
# (``1.5e-3``, ``0.35a``) are not.
DECIMAL = re.compile(r"(?<![\w.])[-+−]?\d+\.\d+(?=x\b|(?![\w.]))")
FLOAT_TEXT = re.compile(r"[-+]?(?:\d+\.\d*|\.\d+|\d+)(?:[eE][-+]?\d+)?")


@cache
def _values(path: Path, selector: str = "") -> tuple[float, ...]:
    """Every number a source file holds, or with a ``selector`` (``a.b.0``) every number
    under that key path of a JSON file (read once however many tables name it)."""
    return tuple(_read_values(path, selector))


def _read_values(path: Path, selector: str = "") -> list[float]:
    text = path.read_text()
    if selector and path.suffix != ".json":
        raise ValueError(f"{path}: a '#' key path selects inside a JSON file only")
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
        value = json.loads(text)
        for key in selector.split(".") if selector else ():
            if isinstance(value, list) and key.isdigit() and int(key) < len(value):
                value = value[int(key)]
            elif isinstance(value, dict) and key in value:
                value = value[key]
            else:
                raise ValueError(f"{path}: no key {key!r} on the path {selector!r}")
        walk(value)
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


def _source_values(document: Path, rel: str) -> tuple[float, ...]:
    """The numbers of one source named in ``document`` as ``PATH`` or ``PATH#KEY.KEY``."""
    path, _, selector = rel.partition("#")
    return _values((document.parent / path).resolve(), selector)


def _source_problem(document: Path, rel: str) -> str | None:
    """What keeps a source named in ``document`` from being read, worded to follow "source
    PATH" (" does not exist", ": no key ..."), or None when it can be read."""
    if not (document.parent / rel.partition("#")[0]).is_file():
        return " does not exist"
    try:
        _source_values(document, rel)
    except ValueError as error:
        return f": {error}"
    return None


def _matches(shown: str, values: Sequence[float]) -> bool:
    digits = len(shown.split(".")[1])
    number = float(shown.replace("−", "-"))
    tolerance = 0.5 * 10 ** -digits + 1e-9
    for v in values:
        for candidate in (v, 100 * v, 1000 * v):
            if math.isfinite(candidate) and abs(abs(candidate) - abs(number)) <= tolerance:
                return True
    return False


def _cells(row: str) -> list[str]:
    """The cells of a Markdown table row, the first column's first."""
    return row.strip().strip("|").split("|")


def _tie_of(token: str) -> tuple[str | None, str]:
    """``(tie, path)`` of one source token: ``c3=a.csv`` -> ``("c3", "a.csv")``, ``r2=a.csv``
    -> ``("r2", "a.csv")``, ``r2c3=a.csv`` -> ``("r2c3", "a.csv")``, an untied ``a.csv`` ->
    ``(None, "a.csv")``."""
    match = TIED_SOURCE.match(token)
    return (match.group(1), match.group(2)) if match else (None, token)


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
        numbers = [(i, column, n) for i, row in enumerate(body)
                   for column, cell in enumerate(_cells(row), start=1)
                   for n in DECIMAL.findall(cell)]
        if not numbers or (not sources and not require_sources):
            continue
        if not sources:
            problems.append(f"{document}:{line_no}: a table of numbers without a "
                            f"'<!-- numbers: FILE ... -->' comment above it")
            continue
        untied: list[str] = []
        tied: dict[str, list[str]] = {}
        for token in sources:
            tie, rel = _tie_of(token)
            problem = _source_problem(document, rel)
            if problem is not None:
                problems.append(f"{document}:{line_no}: source {rel}{problem}")
            elif tie is None:
                untied.append(rel)
            else:
                tied.setdefault(tie, []).append(rel)
        # The values each set of files holds, gathered once a table, not once a number.
        pooled = {tie: [v for rel in named for v in _source_values(document, rel)]
                  for tie, named in [(None, untied), *tied.items()]}
        for i, column, shown in numbers:
            tie = next((t for t in (f"r{i + 1}c{column}", f"r{i + 1}", f"c{column}")
                        if t in tied), None)
            named = tied[tie] if tie else untied
            if not _matches(shown, pooled[tie]):
                where = f"{tie}'s " if tie else ""
                problems.append(f"{document}:{line_no + 2 + i}: {shown} is in none of "
                                f"{where}{named}")
    return problems


def column_covers(document: Path) -> list[tuple[int, str, list[str]]]:
    """``(table's line, "cN" or "rN", files)`` for every column and body row of numbers of a
    table with several untied sources: the fewest of the table's files that together hold
    every number of it (greedy: each step takes the file holding most of the numbers left,
    of those the one with the fewest numbers). A number no file holds is left out
    (:func:`check` reports it)."""
    out = []
    for line_no, sources, body in _tables(document.read_text().splitlines()):
        untied = [rel for tie, rel in map(_tie_of, sources)
                  if tie is None and _source_problem(document, rel) is None]
        if len(untied) < 2:
            continue
        groups: dict[str, list[str]] = {}
        for i, row in enumerate(body):
            for column, cell in enumerate(_cells(row), start=1):
                for n in DECIMAL.findall(cell):
                    groups.setdefault(f"c{column}", []).append(n)
                    groups.setdefault(f"r{i + 1}", []).append(n)
        for group, shown in sorted(groups.items(), key=lambda g: (g[0][0], int(g[0][1:]))):
            holders = {rel: {n for n in set(shown)
                             if _matches(n, _source_values(document, rel))}
                       for rel in untied}
            left = set().union(*holders.values())
            cover: list[str] = []
            while left:  # ties go to the file with the fewest numbers, the most specific
                best = max(untied, key=lambda rel: (len(holders[rel] & left),
                                                    -len(_source_values(document, rel))))
                cover.append(best)
                left -= holders[best]
            if cover:
                out.append((line_no, group, cover))
    return out


def main(argv: list[str]) -> int:
    import argparse

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("documents", type=Path, nargs="+", metavar="DOC.md")
    parser.add_argument("--sourced-only", action="store_true",
                        help="leave the tables that name no source unchecked")
    parser.add_argument("--columns", action="store_true",
                        help="print the files each column and row of numbers needs; check nothing")
    args = parser.parse_args(argv)
    for doc in args.documents:
        if not doc.is_file():
            parser.error(f"{str(doc)!r} is not a file")
    if args.columns:
        for doc in args.documents:
            for line_no, group, cover in column_covers(doc):
                print(f"{doc}:{line_no}: {group}: {' '.join(cover)}")
        return 0
    problems = [p for doc in args.documents for p in check(doc, not args.sourced_only)]
    for p in problems:
        print(p)
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
