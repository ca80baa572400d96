"""The backends' names: the built-in ones and those registered at run time. A leaf module
(it imports nothing of eal), so that a configuration can check its ``env`` against it
without importing the backends themselves."""

from __future__ import annotations

from typing import Any

__all__ = ["BUILTIN", "REGISTERED", "backend_names"]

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
