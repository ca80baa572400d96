"""The checks a configuration's settings share: a count in its range, a finite number, a
path that exists. Each section's owner (:mod:`eal.agents`, :mod:`eal.selection`,
:mod:`eal.backends.registry`, :mod:`eal.oracle`, :mod:`eal.config` for the budget) applies
them to its own settings; every failure is an :class:`eal.InputError` naming the setting."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from eal.errors import InputError

__all__ = ["check_choice", "check_count", "check_number", "check_path"]


def check_count(name: str, value: Any, low: int, cap: int | None = None) -> None:
    """``value`` is an int (not a bool) in ``low..cap``. The caps sit far above any
    experiment and low enough that a typo (``forest_trees = 1099511627776``) is an error at
    load instead of an allocation that aborts the process minutes later."""
    if isinstance(value, bool) or not isinstance(value, int) or value < low:
        raise InputError(f"config: {name} must be an int >= {low}, got {value!r}")
    if cap is not None and value > cap:
        raise InputError(f"config: {name} must be at most {cap:,}, got {value!r}")


def check_number(name: str, value: Any, low: float) -> None:
    """``value`` is a finite int or float (not a bool) of at least ``low``."""
    if (isinstance(value, bool) or not isinstance(value, int | float)
            or not math.isfinite(value) or value < low):
        raise InputError(f"config: {name} must be a finite number >= {low:g}, got {value!r}")


def check_choice(name: str, value: Any, choices: Any) -> None:
    """``value`` is one of ``choices`` (names listed in the error)."""
    if value not in choices:
        raise InputError(f"config: {name} must be one of {sorted(choices)}, got {value!r}")


def check_path(name: str, value: str | None, kind: str = "any") -> None:
    """``value`` (unless None) exists: any entry, or (``kind = "file"``) a file."""
    if value is None:
        return
    path = Path(value)
    if not (path.is_file() if kind == "file" else path.exists()):
        raise InputError(f"config: {name} {value!r} does not exist")
