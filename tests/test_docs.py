"""The documentation site builds in strict mode (a broken link, a missing page or a stale API
reference fails it) and its API reference covers the public package and the native stubs."""

from __future__ import annotations

import ast
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def site(tmp_path_factory):
    pytest.importorskip("mkdocs")
    pytest.importorskip("mkdocstrings")
    out = tmp_path_factory.mktemp("site")
    env = {**os.environ, "NO_MKDOCS_2_WARNING": "1"}
    done = subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir",
                           str(out)], cwd=ROOT, capture_output=True, text=True, env=env,
                          timeout=300)
    assert done.returncode == 0, done.stdout + done.stderr
    return out


def _anchors(page: Path) -> set[str]:
    return set(re.findall(r'id="([^"]+)"', page.read_text()))


def test_the_reference_covers_every_public_name(site):
    import eal

    anchors = _anchors(site / "reference" / "eal" / "index.html")
    missing = [name for name in eal.__all__ if name != "__version__"
               and f"eal.{name}" not in anchors
               and not any(a.endswith(f".{name}") for a in anchors)]
    assert not missing, missing


def test_the_reference_covers_the_native_stubs(site):
    stub = ast.parse((ROOT / "python" / "eal" / "_eal.pyi").read_text())
    public = [node.name for node in stub.body
              if isinstance(node, ast.FunctionDef | ast.ClassDef)
              and not node.name.startswith("_")]
    anchors = _anchors(site / "reference" / "native" / "index.html")
    missing = [name for name in public if f"eal._eal.{name}" not in anchors]
    assert public and not missing, missing


def _doc_numbers():
    """scripts/doc_numbers.py as a module (scripts/ is not a package)."""
    sys.path.insert(0, str(ROOT / "scripts"))
    try:
        import doc_numbers
    finally:
        sys.path.pop(0)
    return doc_numbers


def test_every_table_of_the_results_quotes_its_source_files():
    """scripts/doc_numbers.py: each decimal number in the results pages' tables
    (docs/results-cpu.md, results-adaptations.md, results.md) is a value of the CSV/JSON
    files its table names, rounded as shown; a table without sources fails."""
    doc_numbers = _doc_numbers()
    for page, at_least in (("results-cpu.md", 10), ("results-adaptations.md", 25)):
        document = ROOT / "docs" / page
        assert doc_numbers.check(document) == []
        tables = doc_numbers._tables(document.read_text().splitlines())
        assert len(tables) >= at_least and all(sources for _, sources, _ in tables), page
    # The summary page: every table names its sources and agrees with them.
    summary = ROOT / "docs" / "results.md"
    assert doc_numbers.check(summary) == []
    assert doc_numbers.sourced_tables(summary) >= 4
    # The benchmarks: every table that names its source files agrees with them (those kept
    # in no file, such as a run's console or an earlier version's timings, are not checked).
    benchmarks = ROOT / "docs" / "benchmarks.md"
    assert doc_numbers.check(benchmarks, require_sources=False) == []
    assert doc_numbers.sourced_tables(benchmarks) >= 14


def test_the_number_check_catches_a_wrong_number(tmp_path):
    doc_numbers = _doc_numbers()
    (tmp_path / "src.csv").write_text("method,iqm\nrandom,0.6784\n")
    doc = tmp_path / "doc.md"
    doc.write_text("<!-- numbers: src.csv -->\n| method | IQM |\n| --- | --- |\n"
                   "| Random | 0.678 |\n")
    assert doc_numbers.check(doc) == []
    doc.write_text(doc.read_text().replace("0.678", "0.679"))
    assert "0.679 is in none of" in doc_numbers.check(doc)[0]
    doc.write_text("| method | IQM |\n| --- | --- |\n| Random | 0.678 |\n")
    assert "without a" in doc_numbers.check(doc)[0]
    # A ratio with its unit is checked as well.
    (tmp_path / "cost.json").write_text('{"cpu_ratio": 1.2897}')
    doc.write_text("<!-- numbers: cost.json -->\n| run | CPU time |\n| --- | --- |\n"
                   "| recipe | 1.29x |\n")
    assert doc_numbers.check(doc) == []
    doc.write_text(doc.read_text().replace("1.29x", "1.31x"))
    assert "1.31 is in none of" in doc_numbers.check(doc)[0]


def test_the_number_check_holds_each_cell_to_the_files_tied_to_it(tmp_path):
    """A source tied to a column, a row or a cell (``c2=``, ``r1=``, ``r1c2=``), or to a key
    path of a JSON file (``#a.b``), is the only one its numbers are checked against: a number
    that is another column's value fails."""
    doc_numbers = _doc_numbers()
    (tmp_path / "a.csv").write_text("method,iqm\nrandom,0.678\n")
    (tmp_path / "b.json").write_text('{"loss": {"mean": 0.201}, "per_run": [0.177]}')
    header = "| method | protocol | adapted |\n| --- | --- | --- |\n"
    doc = tmp_path / "doc.md"

    def problems(sources: str, row: str) -> list[str]:
        doc.write_text(f"<!-- numbers: {sources} -->\n{header}{row}\n")
        return doc_numbers.check(doc)

    right = "| Random | 0.678 | 0.201 |"
    swapped = "| Random | 0.201 | 0.678 |"
    assert problems("a.csv b.json", swapped) == []  # untied: any file's value passes
    assert problems("c2=a.csv c3=b.json", right) == []
    assert "c2's" in problems("c2=a.csv c3=b.json", swapped)[0]
    assert problems("r1=a.csv c3=b.json", right)[0].startswith(f"{doc}:4: 0.201")
    assert problems("c2=a.csv r1c3=b.json", right) == []
    # A key path keeps only the numbers under it.
    assert problems("c2=a.csv c3=b.json#loss", right) == []
    other_key = "| Random | 0.678 | 0.177 |"
    assert "0.177 is in none" in problems("c2=a.csv c3=b.json#loss", other_key)[0]
    assert "no key 'lost'" in problems("c2=a.csv c3=b.json#lost", right)[0]
    assert "JSON file only" in problems("c2=a.csv#x c3=b.json", right)[0]
    # --columns names the one file each column's numbers come from.
    doc.write_text(f"<!-- numbers: a.csv b.json -->\n{header}{right}\n")
    assert [(g, c) for _, g, c in doc_numbers.column_covers(doc)] == [
        ("c2", ["a.csv"]), ("c3", ["b.json"]), ("r1", ["a.csv", "b.json"])]


# "docs/results-cpu.md, *Alpha 0.25*", "benchmarks.md, *The adaptation recipe*" or
# "docs/results-cpu.md ("What orders every method")": a page and
# one of its sections, named in prose (a comment's "#" at a line break is part of the prose).
_SECTION_REFERENCE = re.compile(r"\b((?:docs/)?[\w-]+\.md)\)?,?\s+\(?[*\"]([^*\"]+)[*\"]")


def _section_titles(page: Path) -> list[str]:
    """A page's headings and bold paragraph lead-ins, lower-case, spaces collapsed, without
    code marks or a section number ("7. ")."""
    text = page.read_text()
    titles = re.findall(r"^#+\s+(.+)$", text, re.M) + re.findall(r"\*\*([^*]+)\*\*", text)
    return [re.sub(r"^\d+\.\s*", "", " ".join(t.replace("`", "").split()).lower())
            for t in titles]


def test_every_section_named_in_prose_is_on_its_page():
    """Where a doc, docstring or config names a section of a page in words ("docs/X.md,
    *Section*"), that page has a heading or a bold paragraph starting so: a section moved to
    another page or renamed fails here (links with an anchor are mkdocs' to check)."""
    pages = {p.name: _section_titles(p) for p in (ROOT / "docs").glob("*.md")}
    files = [ROOT / "README.md", *(ROOT / "docs").glob("*.md"),
             *(ROOT / "python").rglob("*.py"), *(ROOT / "benches").glob("*.py"),
             *(ROOT / "scripts").glob("*.py"), *(ROOT / "configs").glob("*.toml")]
    checked, stale = 0, []
    for path in files:
        prose = re.sub(r"\n[ \t]*#+[ \t]*", "\n", path.read_text())
        for match in _SECTION_REFERENCE.finditer(prose):
            page = Path(match.group(1)).name
            if page not in pages:
                continue
            section = " ".join(match.group(2).split()).lower()
            checked += 1
            if not any(title.startswith(section) for title in pages[page]):
                stale.append(f"{path.relative_to(ROOT)}: {page}, *{match.group(2)}*")
    assert checked >= 20 and not stale, stale


@pytest.mark.slow
def test_the_documented_run_path_is_what_a_run_executes():
    """docs/design.md §7 names the modules one eal run goes through: a traced tiny run (in a
    fresh interpreter: functions cached by earlier tests would not run again) executes each of
    them (the command line and the other backends' alternatives aside), and the number of
    modules it executes in all is the one the section states."""
    pytest.importorskip("mujoco")
    done = subprocess.run([sys.executable, str(ROOT / "scripts" / "run_path.py"), "--json"],
                          capture_output=True, text=True, timeout=600,
                          env={**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")})
    assert done.returncode == 0, done.stderr[-2000:]
    executed = json.loads(done.stdout.strip().splitlines()[-1])
    text = (ROOT / "docs" / "design.md").read_text()
    section = text.split("## 7. The path of one `eal run`")[1].split("\n## ")[0]
    steps = re.findall(r"^\d+\. (.*(?:\n {2,}.*)*)", section, flags=re.M)
    assert len(steps) == 12
    named = set()
    for step in steps:
        step = re.sub(r"\(or [^)]*\)", "", step)  # another backend's or collector's module
        named |= set(re.findall(r"`(eal(?:\.\w+)+)`", step))
    named -= {"eal.cli", "eal.plan"}  # the command line parses only; the planner is native
    assert named and not named - set(executed), sorted(named - set(executed))
    stated = int(re.search(r"executes functions of (\d+) modules", section).group(1))
    assert stated == len(executed), executed
