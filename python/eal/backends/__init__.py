"""The backends a run can use, looked up by name (a configuration's ``env``).

Built in: ``house`` (the embedded MuJoCo house suite, :mod:`eal.backends.house`), ``thor``
(AI2-THOR on a local ProcTHOR file, :mod:`eal.backends.thor`) and ``replay`` (recorded
trajectories, :mod:`eal.backends.replay`). A backend module is imported only when a run uses
it. Adding one is one module defining a :class:`Backend` subclass, registered with
:func:`register_backend` (or listed in :data:`BUILTIN`).
"""

from __future__ import annotations

import importlib

from eal.backends.base import Backend, Scene
from eal.backends.registry import BUILTIN, REGISTERED, backend_names
from eal.errors import InputError

__all__ = ["BUILTIN", "Backend", "Scene", "backend_names", "get_backend", "register_backend"]

_REGISTERED = REGISTERED  # the registry's table (tests register a toy backend in it)


def register_backend(backend: Backend) -> None:
    """Makes ``backend`` available as ``env = backend.name`` (replacing one of that name)."""
    if not isinstance(backend, Backend):
        raise TypeError(f"register_backend: expected a Backend instance, got {backend!r}")
    _REGISTERED[backend.name] = backend


def get_backend(name: str) -> Backend:
    """The backend registered as ``name``; an :class:`eal.InputError` naming the known ones
    for any other name."""
    if name not in _REGISTERED:
        if name not in BUILTIN:
            raise InputError(f"env must be one of {list(backend_names())}, got {name!r}")
        backend = importlib.import_module(BUILTIN[name]).BACKEND
        _REGISTERED[name] = backend
    return _REGISTERED[name]
