"""The backends' names, the built-in ones and those registered at run time, and the check of
a configuration's ``[env]`` section. It imports only the shared checks, so that a
configuration can check its ``env`` without importing the backends themselves."""

from __future__ import annotations

from typing import Any

from eal.checks import check_choice, check_count, check_path

__all__ = ["BUILTIN", "REGISTERED", "backend_names", "check_settings"]

BUILTIN: dict[str, str] = {
    "house": "eal.backends.house",
    "thor": "eal.backends.thor",
    "replay": "eal.backends.replay",
}
"""Built-in backend name -> the module whose ``BACKEND`` is its instance."""

REGISTERED: dict[str, Any] = {}
"""Backend name -> its instance, once registered or first used (:mod:`eal.backends`)."""


def backend_names() -> tuple[str, ...]:
    """Every backend a configuration's ``env`` may name."""
    return tuple(dict.fromkeys([*BUILTIN, *REGISTERED]))


def check_settings(*, env: str, data: str | None, house: int, any_house: bool) -> None:
    """A configuration's ``[env]`` section (``name``, ``data``, ``house``, ``any_house``), by
    the settings' flat names. What a house index means is the backend's (a suite seed, an
    index into a ProcTHOR file's adaptation houses): it checks the range when it opens.

    Raises:
        InputError: an unknown backend, a ``data`` path that does not exist, a negative house.
    """
    del any_house  # a bool (the file check); its meaning is the house backend's
    check_choice("env", env, backend_names())
    check_path("data", data)
    check_count("house", house, 0)
