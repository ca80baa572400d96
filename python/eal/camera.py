"""The pinhole camera of a frame: its size in pixels, fields of view and focal lengths, and
the full-frame region (the overlap regions, :mod:`eal.overlap`, are rectangles of it)."""

from __future__ import annotations

import math
from dataclasses import dataclass

from eal.errors import InputError

__all__ = ["Camera", "Region"]


Region = tuple[float, float, float, float]


@dataclass(frozen=True)
class Camera:
    """A pinhole camera: image size in pixels and fields of view in degrees."""

    width: int = 640
    height: int = 640
    hfov_deg: float = 90.0
    vfov_deg: float = 90.0

    def __post_init__(self) -> None:
        if self.width <= 0 or self.height <= 0:
            raise InputError(
                f"camera: image size must be positive, got {self.width} x {self.height}"
            )
        for name, fov in (("hfov_deg", self.hfov_deg), ("vfov_deg", self.vfov_deg)):
            if not 0.0 < fov < 180.0:
                raise InputError(f"camera: {name} must be in (0, 180), got {fov}")

    @property
    def fx(self) -> float:
        """Horizontal focal length in pixels."""
        return self.width / 2.0 / math.tan(math.radians(self.hfov_deg) / 2.0)

    @property
    def fy(self) -> float:
        """Vertical focal length in pixels."""
        return self.height / 2.0 / math.tan(math.radians(self.vfov_deg) / 2.0)

    @property
    def full(self) -> Region:
        return (0.0, 0.0, float(self.width), float(self.height))
