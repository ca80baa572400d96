"""The 8 actions of the state lattice, with their fixed ids."""

from __future__ import annotations

from enum import IntEnum

__all__ = ["Action"]


class Action(IntEnum):
    """Action ids shared by the lattice, the planner, the environments and the overlap regions.

    Moves go one grid cell along the heading (Back: +180°, Left: -90°, Right: +90°); rotations
    change yaw by one step (wrapping); LookUp/LookDown change pitch by one step (no wrap).
    """

    MOVE_AHEAD = 0
    MOVE_BACK = 1
    MOVE_LEFT = 2
    MOVE_RIGHT = 3
    ROTATE_LEFT = 4
    ROTATE_RIGHT = 5
    LOOK_UP = 6
    LOOK_DOWN = 7

    @property
    def inverse(self) -> Action:
        """The action that undoes this one."""
        return Action(self ^ 1)
