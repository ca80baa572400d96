"""Object classes and furniture of the procedural houses, built from MuJoCo primitives.

Every builder draws its intra-class variation (size, proportions, colour) from the generator
it is given and returns geoms in the object's own frame: origin at the centre of its base,
z up. Some classes are deliberately alike (apple / orange / tomato, mug / cup, bottle /
wine bottle, remote / phone) or small, so that a detector has failure cases to find.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

__all__ = ["CLASSES", "FURNITURE", "Geom"]


@dataclass(frozen=True)
class Geom:
    """One MuJoCo geom: ``kind`` in box / sphere / cylinder / capsule / ellipsoid; ``size`` as
    MJCF half-sizes; ``pos`` in the parent frame; ``euler`` in degrees (xyz)."""

    kind: str
    size: tuple[float, ...]
    pos: tuple[float, float, float]
    rgba: tuple[float, float, float, float]
    euler: tuple[float, float, float] = (0.0, 0.0, 0.0)


Rng = np.random.Generator


def _jitter(rng: Rng, rgb: tuple[float, float, float], amount: float = 0.08) -> tuple:
    c = np.clip(np.asarray(rgb) + rng.uniform(-amount, amount, 3), 0.0, 1.0)
    return (*map(float, c), 1.0)


def _pick(rng: Rng, palette: list[tuple[float, float, float]], amount: float = 0.06) -> tuple:
    return _jitter(rng, palette[int(rng.integers(len(palette)))], amount)


# ------------------------------------------------------------------------- small objects


def apple(rng: Rng) -> list[Geom]:
    r = rng.uniform(0.035, 0.048)
    body = _pick(rng, [(0.75, 0.08, 0.1), (0.45, 0.75, 0.2), (0.85, 0.7, 0.15)])
    return [Geom("sphere", (r,), (0, 0, r), body),
            Geom("cylinder", (0.004, 0.012), (0, 0, 2 * r + 0.006), (0.35, 0.2, 0.08, 1))]


def orange(rng: Rng) -> list[Geom]:
    r = rng.uniform(0.038, 0.05)
    return [Geom("sphere", (r,), (0, 0, r), _pick(rng, [(0.95, 0.5, 0.05), (0.9, 0.6, 0.1)]))]


def tomato(rng: Rng) -> list[Geom]:
    r = rng.uniform(0.03, 0.042)
    return [Geom("ellipsoid", (r, r, 0.8 * r), (0, 0, 0.8 * r), _pick(rng, [(0.85, 0.12, 0.06)])),
            Geom("ellipsoid", (0.4 * r, 0.4 * r, 0.1 * r), (0, 0, 1.6 * r), (0.2, 0.55, 0.15, 1))]


def mug(rng: Rng) -> list[Geom]:
    r, h = rng.uniform(0.035, 0.045), rng.uniform(0.045, 0.055)
    c = _pick(rng, [(0.9, 0.9, 0.88), (0.2, 0.35, 0.7), (0.7, 0.2, 0.2), (0.2, 0.2, 0.2)])
    return [Geom("cylinder", (r, h), (0, 0, h), c),
            Geom("box", (0.008, 0.012, 0.6 * h), (r + 0.01, 0, h), c),
            Geom("cylinder", (0.9 * r, 0.002), (0, 0, 2 * h), (0.25, 0.15, 0.08, 1))]


def cup(rng: Rng) -> list[Geom]:
    r, h = rng.uniform(0.028, 0.036), rng.uniform(0.04, 0.06)
    c = _pick(rng, [(0.95, 0.95, 0.95), (0.6, 0.8, 0.9), (0.9, 0.8, 0.5)])
    return [Geom("cylinder", (r, h), (0, 0, h), c),
            Geom("cylinder", (1.15 * r, 0.004), (0, 0, 2 * h), c)]


def bowl(rng: Rng) -> list[Geom]:
    r, h = rng.uniform(0.07, 0.1), rng.uniform(0.03, 0.045)
    c = _pick(rng, [(0.95, 0.95, 0.9), (0.3, 0.5, 0.6), (0.8, 0.5, 0.3)])
    return [Geom("ellipsoid", (r, r, h), (0, 0, h * 0.6), c),
            Geom("cylinder", (0.85 * r, 0.003), (0, 0, 1.58 * h), (0.55, 0.5, 0.45, 1))]


def plate(rng: Rng) -> list[Geom]:
    r = rng.uniform(0.1, 0.13)
    return [Geom("cylinder", (r, 0.008), (0, 0, 0.008), _pick(rng, [(0.97, 0.97, 0.95),
                                                                  (0.85, 0.8, 0.7)]))]


def pot(rng: Rng) -> list[Geom]:
    r, h = rng.uniform(0.09, 0.12), rng.uniform(0.06, 0.08)
    c = _pick(rng, [(0.55, 0.56, 0.58), (0.2, 0.2, 0.22), (0.6, 0.2, 0.1)], 0.04)
    return [Geom("cylinder", (r, h), (0, 0, h), c),
            Geom("box", (0.03, 0.012, 0.01), (r + 0.025, 0, 1.6 * h), c),
            Geom("box", (0.03, 0.012, 0.01), (-r - 0.025, 0, 1.6 * h), c),
            Geom("ellipsoid", (r, r, 0.02), (0, 0, 2 * h), c)]


def pan(rng: Rng) -> list[Geom]:
    r = rng.uniform(0.1, 0.13)
    c = _pick(rng, [(0.15, 0.15, 0.17), (0.4, 0.4, 0.42)], 0.03)
    return [Geom("cylinder", (r, 0.02), (0, 0, 0.02), c),
            Geom("box", (0.09, 0.014, 0.008), (r + 0.09, 0, 0.03), (0.1, 0.08, 0.06, 1))]


def kettle(rng: Rng) -> list[Geom]:
    r = rng.uniform(0.07, 0.09)
    c = _pick(rng, [(0.8, 0.8, 0.82), (0.7, 0.15, 0.15), (0.15, 0.15, 0.15)])
    return [Geom("ellipsoid", (r, r, 1.1 * r), (0, 0, 1.1 * r), c),
            Geom("capsule", (0.012, 0.05), (r + 0.03, 0, 1.2 * r), c, (0, 55, 0)),
            Geom("box", (0.01, 0.015, 0.5 * r), (-r - 0.01, 0, 1.3 * r), (0.1, 0.1, 0.1, 1)),
            Geom("cylinder", (0.3 * r, 0.01), (0, 0, 2.2 * r), (0.1, 0.1, 0.1, 1))]


def bottle(rng: Rng) -> list[Geom]:
    r, h = rng.uniform(0.03, 0.04), rng.uniform(0.08, 0.11)
    c = _pick(rng, [(0.3, 0.6, 0.9), (0.4, 0.8, 0.5), (0.9, 0.9, 0.95)], 0.05)
    c = (c[0], c[1], c[2], 0.85)
    return [Geom("cylinder", (r, h), (0, 0, h), c),
            Geom("cylinder", (0.4 * r, 0.03), (0, 0, 2 * h + 0.03), c),
            Geom("cylinder", (0.45 * r, 0.008), (0, 0, 2 * h + 0.065), (0.9, 0.9, 0.9, 1))]


def wine_bottle(rng: Rng) -> list[Geom]:
    r, h = rng.uniform(0.035, 0.04), rng.uniform(0.1, 0.12)
    c = _pick(rng, [(0.1, 0.25, 0.12), (0.25, 0.08, 0.1)], 0.04)
    return [Geom("cylinder", (r, h), (0, 0, h), c),
            Geom("cylinder", (0.35 * r, 0.05), (0, 0, 2 * h + 0.05), c),
            Geom("cylinder", (0.38 * r, 0.015), (0, 0, 2 * h + 0.1), (0.6, 0.1, 0.1, 1))]


def vase(rng: Rng) -> list[Geom]:
    r = rng.uniform(0.06, 0.09)
    c = _pick(rng, [(0.2, 0.3, 0.7), (0.8, 0.7, 0.2), (0.7, 0.3, 0.5), (0.9, 0.9, 0.85)])
    return [Geom("ellipsoid", (r, r, 1.4 * r), (0, 0, 1.4 * r), c),
            Geom("cylinder", (0.45 * r, 0.4 * r), (0, 0, 3.0 * r), c),
            Geom("cylinder", (0.6 * r, 0.01), (0, 0, 3.4 * r), c)]


def book(rng: Rng) -> list[Geom]:
    w, t, h = rng.uniform(0.06, 0.09), rng.uniform(0.012, 0.025), rng.uniform(0.1, 0.13)
    c = _pick(rng, [(0.7, 0.1, 0.1), (0.1, 0.3, 0.6), (0.1, 0.5, 0.2), (0.9, 0.75, 0.2),
                    (0.3, 0.2, 0.4)])
    if rng.random() < 0.5:  # lying flat
        return [Geom("box", (w, h, t), (0, 0, t), c),
                Geom("box", (0.95 * w, 0.97 * h, 0.8 * t), (0.004, 0, t), (0.95, 0.93, 0.85, 1))]
    return [Geom("box", (t, w, h), (0, 0, h), c)]


def laptop(rng: Rng) -> list[Geom]:
    w, d = rng.uniform(0.14, 0.18), rng.uniform(0.1, 0.12)
    c = _pick(rng, [(0.65, 0.66, 0.68), (0.12, 0.12, 0.13)], 0.03)
    tilt = np.radians(rng.uniform(5, 30))  # the open screen leans back from vertical
    hinge_y, hinge_z = d, 0.016
    centre = (0.0, float(hinge_y + d * np.sin(tilt)), float(hinge_z + d * np.cos(tilt)))
    screen = (0.0, float(centre[1] - 0.005 * np.cos(tilt)), float(centre[2] + 0.005 * np.sin(tilt)))
    angle = (float(-np.degrees(tilt)), 0.0, 0.0)
    return [Geom("box", (w, d, 0.008), (0, 0, 0.008), c),
            Geom("box", (w, 0.004, d), centre, c, angle),
            Geom("box", (0.92 * w, 0.001, 0.88 * d), screen, (0.1, 0.2, 0.35, 1), angle)]


def plant(rng: Rng) -> list[Geom]:
    r = rng.uniform(0.06, 0.09)
    pot_c = _pick(rng, [(0.7, 0.35, 0.2), (0.9, 0.9, 0.9), (0.2, 0.2, 0.2)])
    leaf = _pick(rng, [(0.15, 0.5, 0.15), (0.25, 0.6, 0.2), (0.1, 0.4, 0.25)])
    geoms = [Geom("cylinder", (r, 0.8 * r), (0, 0, 0.8 * r), pot_c)]
    for _ in range(int(rng.integers(3, 6))):
        off = rng.uniform(-0.5 * r, 0.5 * r, 2)
        geoms.append(Geom("ellipsoid", (0.7 * r, 0.7 * r, 1.3 * r),
                          (float(off[0]), float(off[1]), 2.2 * r + rng.uniform(0, r)), leaf))
    return geoms


def cardboard_box(rng: Rng) -> list[Geom]:
    s = rng.uniform(0.1, 0.17, 3)
    return [Geom("box", tuple(map(float, s)), (0, 0, float(s[2])),
                 _pick(rng, [(0.65, 0.48, 0.3), (0.75, 0.6, 0.4)], 0.05)),
            Geom("box", (float(s[0]) * 0.2, float(s[1]) + 0.001, 0.01), (0, 0, 2 * float(s[2])),
                 (0.8, 0.75, 0.6, 1))]


def can(rng: Rng) -> list[Geom]:
    r, h = rng.uniform(0.03, 0.035), rng.uniform(0.055, 0.065)
    return [Geom("cylinder", (r, h), (0, 0, h),
                 _pick(rng, [(0.8, 0.1, 0.1), (0.1, 0.4, 0.8), (0.9, 0.8, 0.1), (0.2, 0.7, 0.3)])),
            Geom("cylinder", (0.95 * r, 0.004), (0, 0, 2 * h), (0.75, 0.75, 0.78, 1))]


def candle(rng: Rng) -> list[Geom]:
    r, h = rng.uniform(0.018, 0.03), rng.uniform(0.05, 0.1)
    return [Geom("cylinder", (r, h), (0, 0, h), _pick(rng, [(0.95, 0.92, 0.8), (0.8, 0.2, 0.2)])),
            Geom("ellipsoid", (0.006, 0.006, 0.014), (0, 0, 2 * h + 0.014), (1.0, 0.7, 0.2, 1))]


def remote(rng: Rng) -> list[Geom]:
    w, ln = rng.uniform(0.02, 0.028), rng.uniform(0.07, 0.1)
    return [Geom("box", (w, ln, 0.01), (0, 0, 0.01), _pick(rng, [(0.1, 0.1, 0.1), (0.3, 0.3, 0.32)],
                                                           0.03)),
            Geom("box", (0.5 * w, 0.2 * ln, 0.003), (0, 0.5 * ln, 0.021), (0.7, 0.1, 0.1, 1))]


def phone(rng: Rng) -> list[Geom]:
    w, ln = rng.uniform(0.032, 0.04), rng.uniform(0.065, 0.08)
    return [Geom("box", (w, ln, 0.005), (0, 0, 0.005), _pick(rng, [(0.1, 0.1, 0.12),
                                                                 (0.85, 0.85, 0.87)], 0.03)),
            Geom("box", (0.9 * w, 0.9 * ln, 0.001), (0, 0, 0.011), (0.05, 0.1, 0.2, 1))]


def clock(rng: Rng) -> list[Geom]:
    r = rng.uniform(0.07, 0.1)
    frame = _pick(rng, [(0.3, 0.2, 0.1), (0.1, 0.1, 0.1), (0.8, 0.7, 0.3)])
    return [Geom("cylinder", (r, 0.02), (0, 0, r), frame, (90, 0, 0)),
            Geom("cylinder", (0.85 * r, 0.002), (0, -0.021, r), (0.97, 0.97, 0.95, 1), (90, 0, 0)),
            Geom("box", (0.004, 0.001, 0.6 * r), (0, -0.024, 1.3 * r), (0.05, 0.05, 0.05, 1)),
            Geom("box", (0.5 * r, 0.001, 0.004), (0.25 * r, -0.024, r), (0.05, 0.05, 0.05, 1))]


def lamp(rng: Rng) -> list[Geom]:
    h = rng.uniform(0.18, 0.26)
    shade = _pick(rng, [(0.95, 0.9, 0.75), (0.9, 0.9, 0.9), (0.5, 0.6, 0.7)])
    return [Geom("cylinder", (0.06, 0.01), (0, 0, 0.01), (0.2, 0.2, 0.2, 1)),
            Geom("cylinder", (0.01, h / 2), (0, 0, h / 2), (0.6, 0.55, 0.4, 1)),
            Geom("cylinder", (0.09, 0.06), (0, 0, h + 0.04), shade)]


def ball(rng: Rng) -> list[Geom]:
    r = rng.uniform(0.08, 0.11)
    c = _pick(rng, [(0.9, 0.45, 0.1), (0.95, 0.95, 0.95), (0.2, 0.4, 0.9), (0.9, 0.2, 0.3)])
    return [Geom("sphere", (r,), (0, 0, r), c),
            Geom("cylinder", (1.001 * r, 0.006), (0, 0, r), (0.1, 0.1, 0.1, 1))]


def teddy(rng: Rng) -> list[Geom]:
    s = rng.uniform(0.8, 1.2)
    fur = _pick(rng, [(0.55, 0.35, 0.2), (0.85, 0.75, 0.6), (0.9, 0.9, 0.9)])
    return [Geom("ellipsoid", (0.06 * s, 0.05 * s, 0.07 * s), (0, 0, 0.07 * s), fur),
            Geom("sphere", (0.045 * s,), (0, 0, 0.175 * s), fur),
            Geom("sphere", (0.018 * s,), (0.035 * s, 0, 0.215 * s), fur),
            Geom("sphere", (0.018 * s,), (-0.035 * s, 0, 0.215 * s), fur),
            Geom("sphere", (0.012 * s,), (0, -0.04 * s, 0.17 * s), (0.1, 0.08, 0.05, 1))]


def shoe(rng: Rng) -> list[Geom]:
    ln = rng.uniform(0.12, 0.15)
    c = _pick(rng, [(0.1, 0.1, 0.1), (0.9, 0.9, 0.9), (0.6, 0.3, 0.15), (0.2, 0.3, 0.7)])
    return [Geom("box", (0.045, ln, 0.012), (0, 0, 0.012), (0.85, 0.85, 0.85, 1)),
            Geom("ellipsoid", (0.043, ln * 0.95, 0.04), (0, 0, 0.035), c),
            Geom("ellipsoid", (0.04, 0.05, 0.045), (0, -0.6 * ln, 0.06), c)]


def pillow(rng: Rng) -> list[Geom]:
    w, d = rng.uniform(0.18, 0.25), rng.uniform(0.12, 0.18)
    return [Geom("ellipsoid", (w, d, 0.06), (0, 0, 0.06),
                 _pick(rng, [(0.9, 0.85, 0.7), (0.6, 0.2, 0.3), (0.3, 0.5, 0.6)]))]


def toaster(rng: Rng) -> list[Geom]:
    c = _pick(rng, [(0.75, 0.75, 0.78), (0.7, 0.1, 0.1), (0.95, 0.95, 0.9)], 0.04)
    return [Geom("box", (0.12, 0.07, 0.08), (0, 0, 0.08), c),
            Geom("box", (0.08, 0.012, 0.002), (0, 0.025, 0.161), (0.05, 0.05, 0.05, 1)),
            Geom("box", (0.08, 0.012, 0.002), (0, -0.025, 0.161), (0.05, 0.05, 0.05, 1)),
            Geom("box", (0.01, 0.015, 0.01), (0.13, 0, 0.12), (0.1, 0.1, 0.1, 1))]


def spray_bottle(rng: Rng) -> list[Geom]:
    r, h = rng.uniform(0.03, 0.038), rng.uniform(0.08, 0.1)
    c = _pick(rng, [(0.2, 0.7, 0.9), (0.95, 0.95, 0.3), (0.9, 0.5, 0.7)])
    return [Geom("cylinder", (r, h), (0, 0, h), c),
            Geom("box", (0.018, 0.04, 0.025), (0, -0.015, 2 * h + 0.025), (0.95, 0.95, 0.95, 1)),
            Geom("box", (0.008, 0.015, 0.035), (0, 0.01, 2 * h - 0.01), (0.95, 0.95, 0.95, 1))]


def tissue_box(rng: Rng) -> list[Geom]:
    c = _pick(rng, [(0.3, 0.6, 0.8), (0.8, 0.5, 0.6), (0.5, 0.7, 0.4)])
    return [Geom("box", (0.11, 0.06, 0.05), (0, 0, 0.05), c),
            Geom("ellipsoid", (0.04, 0.03, 0.025), (0, 0, 0.1), (0.98, 0.98, 0.98, 1))]


CLASSES: dict[str, Callable[[Rng], list[Geom]]] = {
    "apple": apple, "orange": orange, "tomato": tomato, "mug": mug, "cup": cup, "bowl": bowl,
    "plate": plate, "pot": pot, "pan": pan, "kettle": kettle, "bottle": bottle,
    "wine_bottle": wine_bottle, "vase": vase, "book": book, "laptop": laptop, "plant": plant,
    "cardboard_box": cardboard_box, "can": can, "candle": candle, "remote": remote,
    "phone": phone, "clock": clock, "lamp": lamp, "ball": ball, "teddy": teddy, "shoe": shoe,
    "pillow": pillow, "toaster": toaster, "spray_bottle": spray_bottle,
    "tissue_box": tissue_box,
}
"""The object classes, in suite order (class id = position)."""

# Classes that stand on the floor rather than on furniture (others go on surfaces).
FLOOR_CLASSES = {"ball", "shoe", "plant", "cardboard_box", "teddy", "vase"}


# ------------------------------------------------------------------------------ furniture


@dataclass(frozen=True)
class Furniture:
    """A piece of furniture: its geoms, its footprint half-sizes ``(hx, hy)`` and the heights of
    the surfaces objects may stand on, each with its half-extent ``(z, hx, hy)``."""

    kind: str
    geoms: list[Geom]
    half: tuple[float, float]
    surfaces: list[tuple[float, float, float]]


def _wood(rng: Rng) -> tuple:
    return _pick(rng, [(0.55, 0.38, 0.22), (0.35, 0.22, 0.12), (0.75, 0.6, 0.42),
                       (0.9, 0.9, 0.88), (0.25, 0.25, 0.27)], 0.05)


def table(rng: Rng) -> Furniture:
    hx, hy, h = rng.uniform(0.4, 0.7), rng.uniform(0.3, 0.45), rng.uniform(0.7, 0.78)
    c = _wood(rng)
    geoms = [Geom("box", (hx, hy, 0.02), (0, 0, h - 0.02), c)]
    for sx in (-1, 1):
        for sy in (-1, 1):
            geoms.append(Geom("box", (0.025, 0.025, h / 2 - 0.02),
                              (sx * (hx - 0.05), sy * (hy - 0.05), h / 2 - 0.02), c))
    return Furniture("table", geoms, (hx, hy), [(h, hx - 0.05, hy - 0.05)])


def side_table(rng: Rng) -> Furniture:
    r, h = rng.uniform(0.2, 0.28), rng.uniform(0.45, 0.6)
    c = _wood(rng)
    return Furniture("side_table", [Geom("cylinder", (r, 0.015), (0, 0, h - 0.015), c),
                                    Geom("cylinder", (0.03, h / 2), (0, 0, h / 2), c)],
                     (r, r), [(h, 0.6 * r, 0.6 * r)])


def counter(rng: Rng) -> Furniture:
    hx, hy, h = rng.uniform(0.6, 1.1), 0.3, rng.uniform(0.88, 0.92)
    body, top = _wood(rng), _pick(rng, [(0.85, 0.85, 0.82), (0.2, 0.2, 0.22), (0.6, 0.55, 0.5)])
    return Furniture("counter", [Geom("box", (hx, hy, h / 2 - 0.02), (0, 0, h / 2 - 0.02), body),
                                 Geom("box", (hx + 0.01, hy + 0.01, 0.02), (0, 0, h - 0.02), top)],
                     (hx + 0.01, hy + 0.01), [(h, hx - 0.05, hy - 0.05)])


def shelf(rng: Rng) -> Furniture:
    hx, hy = rng.uniform(0.35, 0.6), 0.17
    levels = int(rng.integers(3, 5))
    gap = rng.uniform(0.3, 0.38)
    c = _wood(rng)
    height = levels * gap
    geoms = [Geom("box", (0.015, hy, height / 2), (sx * hx, 0, height / 2), c) for sx in (-1, 1)]
    geoms.append(Geom("box", (hx, 0.01, height / 2), (0, hy, height / 2), c))
    surfaces = []
    for k in range(levels + 1):
        z = k * gap
        geoms.append(Geom("box", (hx, hy, 0.012), (0, 0, z + 0.012), c))
        if 0 < k < levels + 1 and z + 0.024 < 1.6:
            surfaces.append((z + 0.024, hx - 0.05, hy - 0.04))
    return Furniture("shelf", geoms, (hx + 0.015, hy + 0.01), surfaces)


def bed(rng: Rng) -> Furniture:
    hx, hy = rng.uniform(0.45, 0.8), rng.uniform(0.95, 1.05)
    frame, sheet = _wood(rng), _pick(rng, [(0.9, 0.9, 0.95), (0.5, 0.6, 0.8), (0.8, 0.6, 0.6)])
    return Furniture("bed", [Geom("box", (hx, hy, 0.15), (0, 0, 0.15), frame),
                             Geom("box", (hx - 0.02, hy - 0.02, 0.1), (0, 0, 0.4), sheet),
                             Geom("box", (hx, 0.04, 0.45), (0, hy - 0.04, 0.45), frame)],
                     (hx, hy), [(0.5, hx - 0.15, hy - 0.3)])


def sofa(rng: Rng) -> Furniture:
    hx, hy = rng.uniform(0.75, 1.1), 0.42
    c = _pick(rng, [(0.3, 0.35, 0.45), (0.55, 0.3, 0.25), (0.6, 0.6, 0.55), (0.2, 0.4, 0.3)])
    return Furniture("sofa", [Geom("box", (hx, hy, 0.22), (0, 0, 0.22), c),
                              Geom("box", (hx, 0.1, 0.2), (0, hy - 0.1, 0.62), c),
                              Geom("box", (0.1, hy, 0.12), (hx - 0.1, 0, 0.56), c),
                              Geom("box", (0.1, hy, 0.12), (-hx + 0.1, 0, 0.56), c)],
                     (hx, hy), [(0.44, hx - 0.25, hy - 0.25)])


def chair(rng: Rng) -> Furniture:
    s = rng.uniform(0.2, 0.25)
    c = _wood(rng)
    geoms = [Geom("box", (s, s, 0.02), (0, 0, 0.46), c),
             Geom("box", (s, 0.02, 0.25), (0, s - 0.02, 0.73), c)]
    for sx in (-1, 1):
        for sy in (-1, 1):
            geoms.append(Geom("box", (0.02, 0.02, 0.22), (sx * (s - 0.03), sy * (s - 0.03), 0.22),
                              c))
    return Furniture("chair", geoms, (s, s), [(0.48, s - 0.06, s - 0.08)])


def desk(rng: Rng) -> Furniture:
    hx, hy, h = rng.uniform(0.5, 0.75), 0.32, 0.75
    c = _wood(rng)
    return Furniture("desk", [Geom("box", (hx, hy, 0.02), (0, 0, h - 0.02), c),
                              Geom("box", (0.02, hy, h / 2 - 0.02), (hx - 0.02, 0, h / 2 - 0.02),
                                   c),
                              Geom("box", (0.2, hy, h / 2 - 0.02), (-hx + 0.2, 0, h / 2 - 0.02),
                                   c)],
                     (hx, hy), [(h, hx - 0.05, hy - 0.05)])


FURNITURE: dict[str, Callable[[Rng], Furniture]] = {
    "table": table, "side_table": side_table, "counter": counter, "shelf": shelf, "bed": bed,
    "sofa": sofa, "chair": chair, "desk": desk,
}
