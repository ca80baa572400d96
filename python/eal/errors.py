"""The exception hierarchy of eal, rooted at :class:`EalError`.

Bad input raises :class:`InputError`, which is both an ``EalError`` and a ``ValueError``, so
``except ValueError`` works as it does for numpy. The Rust core raises these same classes
(``crates/eal_py/src/error.rs`` maps its error enum here).
"""

from __future__ import annotations

__all__ = ["EalError", "InputError", "PlanningError"]


class EalError(Exception):
    """Base class of every error eal raises on purpose."""


class InputError(EalError, ValueError):
    """An argument, array, file or configuration value is invalid; the message names it.

    Attributes:
        argument: the name of the bad argument when one is known (the native kernels always
            give it, e.g. ``"regions_a"``), else None.
    """

    def __init__(self, message: str = "", argument: str | None = None) -> None:
        super().__init__(message)
        self.argument = argument


class PlanningError(EalError):
    """The planner found no reachable candidate destination."""
