"""Reading a finished run folder's files for the diagnostics: a JSON file that must be a
table, any other content than eal writes said as an :class:`eal.InputError` naming the
folder (never a traceback), and the lattice of a suite house."""

from __future__ import annotations

import contextlib
from pathlib import Path

from eal.errors import InputError
from eal.files import read_json_table

__all__ = ["checked_run_files", "house_lattice", "run_json"]


def run_json(path: Path) -> dict:
    """A run file's JSON table; an :class:`InputError` naming it when it is not one."""
    return read_json_table(path, "diagnose")


@contextlib.contextmanager
def checked_run_files(run_dir: Path):
    """A run folder whose files (trajectory, selections, oracle answers, annotations) do not
    hold what eal writes is an :class:`InputError` naming it, not a traceback."""
    try:
        yield
    except (KeyError, TypeError, ValueError, IndexError, AttributeError) as err:
        if isinstance(err, InputError):
            raise
        raise InputError(f"diagnose: {str(run_dir)!r} holds a file eal did not write as it "
                         f"is ({type(err).__name__}: {err})") from err


def house_lattice(house: int):
    from eal.envs.house.env import house_lattice
    from eal.envs.house.generator import generate_house

    return house_lattice(generate_house(house))
