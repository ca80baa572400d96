"""What every simulator environment shares: a lattice, a camera, the current state, and
``reset``/``step``/``teleport`` with their checks (:class:`LatticeEnvironment`). A simulator
writes only how a state is shown (:meth:`LatticeEnvironment._show`: its frame), how it is
labelled (``ground_truth``) and how it is released (``close``)."""

from __future__ import annotations

from abc import ABC, abstractmethod

import numpy as np

from eal._eal import Lattice
from eal.camera import Camera
from eal.envs.protocol import GroundTruth, Observation, StepResult, random_reachable_state
from eal.errors import InputError

__all__ = ["LatticeEnvironment"]


class LatticeEnvironment(ABC):
    """An :class:`eal.envs.Environment` on a state lattice (the house and AI2-THOR).

    Subclasses set ``_lattice``, ``_camera`` and ``_state`` (a reachable state) and
    implement :meth:`_show`, :meth:`ground_truth`, :meth:`close` and :attr:`class_names`.
    """

    _lattice: Lattice
    _camera: Camera
    _state: int
    _frame: np.ndarray | None = None
    _rng: np.random.Generator

    @property
    def lattice(self) -> Lattice:
        return self._lattice

    @property
    def camera(self) -> Camera:
        return self._camera

    @property
    def state(self) -> int:
        return self._state

    @property
    @abstractmethod
    def class_names(self) -> list[str]:
        """The labelled classes; ground-truth class ids index this list."""

    @abstractmethod
    def _show(self, state: int) -> np.ndarray:
        """Places the simulator at the reachable ``state`` and returns its uint8 RGB frame
        ``(H, W, 3)``."""

    @abstractmethod
    def ground_truth(self) -> GroundTruth:
        """The labelled objects of the current frame."""

    @abstractmethod
    def close(self) -> None:
        """Releases the simulator (idempotent)."""

    def reset(self, seed: int | None = None) -> Observation:
        """Teleports to a uniformly drawn reachable state (``seed`` makes it repeatable)."""
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        return self.teleport(random_reachable_state(self._lattice, self._rng))

    def step(self, action: int) -> StepResult:
        """Takes ``action`` (0..7); an illegal one leaves the state (and frame) as it is."""
        if isinstance(action, bool) or not isinstance(action, int | np.integer) \
                or not 0 <= action < 8:
            raise InputError(f"action: expected an action id 0..7, got {action!r}")
        nxt = self._lattice.step(self._state, int(action))
        legal = nxt != self._state
        self._state = nxt
        if legal or self._frame is None:
            self._frame = self._show(nxt)
        return StepResult(Observation(self._frame, self._state),
                          {"legal": legal, "action": int(action)})

    def teleport(self, state: int | tuple[int, int, int, int]) -> Observation:
        """Moves to ``state`` (flat or ``(i, j, yaw, pitch)``); it must be reachable."""
        index = self._lattice.index(state)
        if not self._lattice.is_reachable(index):
            raise InputError(f"teleport: state {self._lattice.state(index)} is not reachable")
        self._frame = self._show(index)
        self._state = index
        return Observation(self._frame, self._state)

    def __enter__(self):
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
