"""Files eal writes and reads: written atomically (temporary file, fsync, rename), so an
interrupted run never leaves a half-written file behind; read with limits (regular files
only, a size and nesting cap), since a file may come from anyone; CSV and Markdown text that
a spreadsheet or a viewer cannot turn into something else. The run folder's layout is
:mod:`eal.run_dir`'s."""

from __future__ import annotations

import csv
import io
import json
import os
import tempfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["atomic_write_bytes", "csv_text", "csv_value", "markdown_text", "read_json",
           "read_json_table", "write_csv", "write_json"]


# The process's umask, read once at import (reading it means setting it, which is not
# thread-safe later): a written file gets the permissions open() would give it.
_UMASK = os.umask(0o022)
os.umask(_UMASK)


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Writes ``data`` to ``path`` so that readers see the old file or the whole new one,
    with the permissions a plain ``open(path, "w")`` gives (mode 0o666 less the umask; the
    temporary file's own is owner-only)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        os.fchmod(fd, 0o666 & ~_UMASK)
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def markdown_text(value: Any) -> str:
    """Text for a Markdown report's table cell or line: ``|`` (a cell break), backticks and
    HTML (``<script>``) escaped, line breaks folded, so a name shows as written."""
    text = str(value).replace("\r", " ").replace("\n", " ")
    for raw, safe in (("&", "&amp;"), ("<", "&lt;"), (">", "&gt;"), ("|", "\\|"),
                      ("`", "\\`")):
        text = text.replace(raw, safe)
    return text


def _plain(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        return [_plain(v) for v in value.tolist()]
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not np.isfinite(value):
        return None  # JSON has no NaN: a missing value
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_plain(v) for v in value]
    if isinstance(value, Path):
        return str(value)
    return value


def write_json(path: Path, value: Any) -> None:
    atomic_write_bytes(path, (json.dumps(_plain(value), indent=2) + "\n").encode())


MAX_JSON_BYTES = 256 << 20
"""The largest JSON file eal reads (a run's largest, a long trajectory, is a few MB)."""


def read_json(path: Path, max_bytes: int = MAX_JSON_BYTES) -> Any:
    """A JSON file's value, read only when it is a regular file (never a FIFO, which would
    hang, nor a device such as ``/dev/zero``, which never ends) of at most ``max_bytes``.

    Raises:
        OSError: it cannot be read, or is not a regular file.
        ValueError: it is too large, not UTF-8, not JSON, or nested too deeply to parse.
    """
    import stat

    path = Path(path)
    st = os.stat(path)
    if not stat.S_ISREG(st.st_mode):
        raise OSError(f"{str(path)!r} is not a regular file")
    if st.st_size > max_bytes:
        raise ValueError(f"{str(path)!r} is larger than {max_bytes} bytes")
    with open(path, "rb") as fh:
        data = fh.read(max_bytes + 1)
    if len(data) > max_bytes:
        raise ValueError(f"{str(path)!r} is larger than {max_bytes} bytes")
    try:
        return json.loads(data.decode("utf-8"))
    except RecursionError:
        raise ValueError(f"{str(path)!r} is nested too deeply") from None


def read_json_table(path: Path, what: str) -> dict:
    """A JSON file that must hold a table (:func:`read_json`'s limits).

    Raises:
        eal.InputError: it cannot be read or is not a table; ``what`` starts the message.
    """
    from eal.errors import InputError

    try:
        value = read_json(path)
    except (OSError, ValueError) as err:
        raise InputError(f"{what}: cannot read {str(path)!r}: {err}") from err
    if not isinstance(value, dict):
        raise InputError(f"{what}: {str(path)!r} does not hold a JSON table")
    return value


_FORMULA_STARTS = ("=", "+", "-", "@", "\t", "\r")


def csv_text(value: Any) -> Any:
    """A cell for a CSV that a spreadsheet opens: a string starting with ``=``, ``+``, ``-``,
    ``@``, a tab or a carriage return (a formula to Excel and LibreOffice: a method or model
    name chosen by whoever wrote the sweep file) gets a leading apostrophe, which
    spreadsheets show as text; so does one starting with an apostrophe, so that
    :func:`csv_value` can always take exactly one off again. Other values pass."""
    if isinstance(value, str) and value.startswith((*_FORMULA_STARTS, "'")):
        return "'" + value
    return value


def csv_value(cell: str) -> str:
    """A string cell as :func:`write_csv` wrote it, its neutralising apostrophe removed."""
    return cell[1:] if cell.startswith("'") else cell


def write_csv(path: Path, rows: Sequence[dict[str, Any]]) -> None:
    """Rows of scalars as CSV (the union of their keys as columns, in first-seen order);
    strings a spreadsheet would run as formulas are neutralised (:func:`csv_text`)."""
    columns: list[str] = []
    for row in rows:
        columns += [k for k in row if k not in columns]
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=columns)
    writer.writeheader()
    for row in rows:
        writer.writerow({k: csv_text(_plain(v)) for k, v in row.items()})
    atomic_write_bytes(path, buf.getvalue().encode())
