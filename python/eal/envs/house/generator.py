"""Procedural houses, ProcTHOR-like, deterministic from a house seed.

A house is a rectangle split recursively (binary space partition) into 2 to 6 rooms, each
wall of a split pierced by a doorway; every room gets a floor texture, a wall colour,
furniture along its walls, and small objects on the furniture and the floor. The 2-D floor
plan gives the agent's 25 cm lattice: a cell is reachable when a disc of the agent's radius
around its centre touches no wall or furniture and the cell is connected to the rest.
"""

from __future__ import annotations

import hashlib
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from eal.envs.house.catalog import CLASSES, FLOOR_CLASSES, FURNITURE, Furniture, Geom

__all__ = ["GRID", "House", "PlacedObject", "Room", "generate_house"]

GRID = 0.25
"""Lattice cell size in metres."""
WALL_T = 0.1
WALL_H = 2.5
AGENT_RADIUS = 0.18
DOOR_W = 1.0

CLASS_NAMES = list(CLASSES)
# Some classes are rarer than others across houses (ProcTHOR-like class frequencies).
_CLASS_WEIGHT = np.array([1.0 if k % 4 else 0.55 for k in range(len(CLASS_NAMES))])


@dataclass(frozen=True)
class Room:
    """An axis-aligned room ``x0, y0, x1, y1`` in metres, with its look."""

    rect: tuple[float, float, float, float]
    floor_rgb: tuple[tuple[float, float, float], tuple[float, float, float]]
    floor_pattern: str
    wall_rgb: tuple[float, float, float]


@dataclass(frozen=True)
class PlacedObject:
    """A small object instance: class id, pose (x, y, z, yaw in degrees) and geoms."""

    class_id: int
    pos: tuple[float, float, float]
    yaw_deg: float
    geoms: list[Geom]


@dataclass
class House:
    """Everything needed to build the MuJoCo scene and the agent's lattice."""

    seed: int
    size: tuple[float, float]
    rooms: list[Room]
    walls: list[tuple[float, float, float, float]]  # x0, y0, x1, y1 footprints
    furniture: list[tuple[Furniture, tuple[float, float], float]]  # piece, centre, yaw deg
    objects: list[PlacedObject]
    lights: list[tuple[tuple[float, float, float], tuple[float, float, float]]]
    ambient: float
    reachable: np.ndarray = field(repr=False)

    @property
    def class_ids(self) -> set[int]:
        return {o.class_id for o in self.objects}

    def fingerprint(self) -> str:
        """A short hash of the whole layout (rooms, walls, furniture, objects, lights, the
        reachable grid): caches of frames rendered in this house are keyed by it, so that a
        change to the generator can never serve frames of the old house."""
        digest = hashlib.sha256(repr(self).encode())
        digest.update(repr(self.reachable.shape).encode())
        digest.update(np.ascontiguousarray(self.reachable, dtype=bool).tobytes())
        return digest.hexdigest()[:16]


def _between(rng: np.random.Generator, lo: float, hi: float) -> float | None:
    """A uniform draw in ``[lo, hi]``, or None when the interval is empty."""
    return None if hi < lo else float(rng.uniform(lo, hi))


def _door(rng: np.random.Generator, lo: float, hi: float) -> float:
    """A doorway centre on a wall from ``lo`` to ``hi``, away from its ends when it fits."""
    at = _between(rng, lo + 0.4 + DOOR_W / 2, hi - 0.4 - DOOR_W / 2)
    return (lo + hi) / 2 if at is None else at


def _split(rng: np.random.Generator, n_rooms: int, width: float, depth: float):
    """BSP of the house rectangle: rooms, and interior walls with one doorway each."""
    rects = [(0.0, 0.0, width, depth)]
    walls: list[tuple[tuple[float, float, float, float], float]] = []  # segment, door centre
    while len(rects) < n_rooms:
        areas = [(r[2] - r[0]) * (r[3] - r[1]) for r in rects]
        x0, y0, x1, y1 = rects.pop(int(np.argmax(areas)))
        vertical = (x1 - x0) >= (y1 - y0)
        if vertical:
            cut = x0 + (x1 - x0) * rng.uniform(0.38, 0.62)
            cut = round(cut / GRID) * GRID
            door = _door(rng, y0, y1)
            walls.append(((cut, y0, cut, y1), door))
            rects += [(x0, y0, cut, y1), (cut, y0, x1, y1)]
        else:
            cut = y0 + (y1 - y0) * rng.uniform(0.38, 0.62)
            cut = round(cut / GRID) * GRID
            door = _door(rng, x0, x1)
            walls.append(((x0, cut, x1, cut), door))
            rects += [(x0, y0, x1, cut), (x0, cut, x1, y1)]
    return rects, walls


def _wall_boxes(width, depth, interior):
    """Wall footprints as boxes ``x0, y0, x1, y1`` (outer walls and doorway-split segments)."""
    t = WALL_T / 2
    boxes = [(-t, -t, width + t, t), (-t, depth - t, width + t, depth + t),
             (-t, -t, t, depth + t), (width - t, -t, width + t, depth + t)]
    for (x0, y0, x1, y1), door in interior:
        if x0 == x1:  # vertical wall at x = x0, door centred at y = door
            boxes += [(x0 - t, y0, x0 + t, door - DOOR_W / 2),
                      (x0 - t, door + DOOR_W / 2, x0 + t, y1)]
        else:
            boxes += [(x0, y0 - t, door - DOOR_W / 2, y0 + t),
                      (door + DOOR_W / 2, y0 - t, x1, y0 + t)]
    return boxes


def _footprint(centre, half, yaw_deg):
    """Axis-aligned bounds of a rotated rectangle (yaw is a multiple of 90 degrees here)."""
    hx, hy = half if round(yaw_deg / 90) % 2 == 0 else half[::-1]
    return (centre[0] - hx, centre[1] - hy, centre[0] + hx, centre[1] + hy)


def _overlaps(a, b, margin=0.0):
    return not (a[2] + margin <= b[0] or b[2] + margin <= a[0] or a[3] + margin <= b[1]
                or b[3] + margin <= a[1])


def _place_furniture(rng, rooms, walls_interior):
    doors = []
    for (x0, y0, x1, _), door in walls_interior:
        doors.append((x0, door) if x0 == x1 else (door, y0))
    keep_clear = [(dx - 0.9, dy - 0.9, dx + 0.9, dy + 0.9) for dx, dy in doors]
    placed = []
    kinds = list(FURNITURE)
    for room in rooms:
        rx0, ry0, rx1, ry1 = room.rect
        n = int(rng.integers(2, 5))
        for _ in range(n):
            piece = FURNITURE[kinds[int(rng.integers(len(kinds)))]](rng)
            for _attempt in range(20):
                side = int(rng.integers(4))  # against which wall (0: -y, 1: +x, 2: +y, 3: -x)
                yaw = 90.0 * side
                hx, hy = piece.half if side % 2 == 0 else piece.half[::-1]
                gap = WALL_T / 2 + 0.02
                along_x = _between(rng, rx0 + hx + gap, rx1 - hx - gap)
                along_y = _between(rng, ry0 + hy + gap, ry1 - hy - gap)
                if (along_x if side % 2 == 0 else along_y) is None:
                    continue
                if side == 0:
                    c = (along_x, ry0 + hy + gap)
                elif side == 2:
                    c = (along_x, ry1 - hy - gap)
                elif side == 1:
                    c = (rx1 - hx - gap, along_y)
                else:
                    c = (rx0 + hx + gap, along_y)
                # Pieces face into the room: their +y side (backs, headboards) to the wall.
                fp = _footprint(c, piece.half, yaw)
                if fp[0] < rx0 or fp[2] > rx1 or fp[1] < ry0 or fp[3] > ry1:
                    continue
                if any(_overlaps(fp, _footprint(q[1], q[0].half, q[2]), 0.5) for q in placed):
                    continue
                if any(_overlaps(fp, k) for k in keep_clear):
                    continue
                placed.append((piece, c, (yaw + 180.0) % 360.0))
                break
    return placed


def _rotate(x, y, yaw_deg):
    a = np.radians(yaw_deg)
    return x * np.cos(a) - y * np.sin(a), x * np.sin(a) + y * np.cos(a)


def _place_objects(rng, rooms, furniture, class_ids):
    objects: list[PlacedObject] = []
    occupied: list[tuple[float, float, float, float]] = []
    surface_classes = [c for c in class_ids if CLASS_NAMES[c] not in FLOOR_CLASSES]
    floor_classes = [c for c in class_ids if CLASS_NAMES[c] in FLOOR_CLASSES]
    # Every class of the house gets at least one instance, then extra ones at random
    # (about 4 per class, so that most views show objects, as in ProcTHOR's dense houses).
    extra = rng.choice(class_ids, size=3 * len(class_ids))
    wanted = list(class_ids) + [int(c) for c in extra]
    rng.shuffle(wanted)
    for cid in wanted:
        geoms = CLASSES[CLASS_NAMES[cid]](rng)
        radius = max(max(abs(g.pos[0]), abs(g.pos[1])) + max(g.size[:2] if len(g.size) > 1
                                                             else g.size) for g in geoms)
        on_floor = cid in floor_classes or (not furniture) or rng.random() < 0.15
        if cid in surface_classes and furniture:
            on_floor = on_floor and rng.random() < 0.3
        for _attempt in range(30):
            if on_floor:
                room = rooms[int(rng.integers(len(rooms)))]
                x0, y0, x1, y1 = room.rect
                m = WALL_T / 2 + radius + 0.05
                if x1 - x0 <= 2 * m or y1 - y0 <= 2 * m:
                    continue  # the room is too small for this object
                # Floor objects stay near walls, as people leave them.
                if rng.random() < 0.5:
                    x = rng.choice([x0 + m, x1 - m])
                    y = rng.uniform(y0 + m, y1 - m)
                else:
                    x = rng.uniform(x0 + m, x1 - m)
                    y = rng.choice([y0 + m, y1 - m])
                z = 0.0
            else:
                piece, (cx, cy), yaw = furniture[int(rng.integers(len(furniture)))]
                if not piece.surfaces:
                    continue
                sz, shx, shy = piece.surfaces[int(rng.integers(len(piece.surfaces)))]
                if shx <= radius or shy <= radius:
                    continue
                lx, ly = _between(rng, -shx + radius, shx - radius), _between(
                    rng, -shy + radius, shy - radius)
                if lx is None or ly is None:
                    continue
                dx, dy = _rotate(lx, ly, yaw)
                x, y, z = cx + dx, cy + dy, sz
            box = (x - radius, y - radius, x + radius, y + radius)
            if any(_overlaps(box, o, 0.01) and abs(z - oz) < 0.05 for o, oz in occupied):
                continue
            occupied.append((box, z))
            objects.append(PlacedObject(cid, (float(x), float(y), float(z)),
                                        float(rng.uniform(0, 360)), geoms))
            break
    return objects


def _reachable(size, wall_boxes, furniture, objects):
    width, depth = size
    h, w = round(depth / GRID), round(width / GRID)
    ys = (np.arange(h) + 0.5) * GRID
    xs = (np.arange(w) + 0.5) * GRID
    cy, cx = np.meshgrid(ys, xs, indexing="ij")
    free = np.ones((h, w), bool)
    obstacles = list(wall_boxes)
    obstacles += [_footprint(c, p.half, yaw) for p, c, yaw in furniture]
    for o in objects:
        if o.pos[2] == 0.0:
            obstacles.append((o.pos[0] - 0.1, o.pos[1] - 0.1, o.pos[0] + 0.1, o.pos[1] + 0.1))
    for x0, y0, x1, y1 in obstacles:
        # Distance from each cell centre to the box, against the agent's radius.
        dx = np.maximum(np.maximum(x0 - cx, cx - x1), 0.0)
        dy = np.maximum(np.maximum(y0 - cy, cy - y1), 0.0)
        free &= dx * dx + dy * dy > AGENT_RADIUS**2
    # Keep the largest 4-connected component.
    label = -np.ones((h, w), int)
    best, best_size = -1, 0
    for start in zip(*np.nonzero(free), strict=True):
        if label[start] >= 0:
            continue
        comp = int(start[0] * w + start[1])
        queue, count = deque([start]), 0
        label[start] = comp
        while queue:
            i, j = queue.popleft()
            count += 1
            for ni, nj in ((i + 1, j), (i - 1, j), (i, j + 1), (i, j - 1)):
                if 0 <= ni < h and 0 <= nj < w and free[ni, nj] and label[ni, nj] < 0:
                    label[ni, nj] = comp
                    queue.append((ni, nj))
        if count > best_size:
            best, best_size = comp, count
    return label == best


def generate_house(seed: int) -> House:
    """The house of ``seed`` (any non-negative int): the same seed always gives the same house,
    drawing its 12 to 24 classes from the whole catalogue."""
    rng = np.random.default_rng([seed, 0x4EA1])
    pool = np.arange(len(CLASS_NAMES))
    n_rooms = int(rng.integers(2, 7))
    area = n_rooms * rng.uniform(10.0, 18.0)
    aspect = rng.uniform(0.75, 1.35)
    width = round(np.sqrt(area * aspect) / GRID) * GRID
    depth = round(np.sqrt(area / aspect) / GRID) * GRID
    rects, interior = _split(rng, n_rooms, width, depth)
    patterns = ["checker", "gradient", "flat"]
    rooms = []
    for rect in rects:
        base = rng.uniform(0.25, 0.85, 3)
        rooms.append(Room(
            rect=tuple(map(float, rect)),
            floor_rgb=(tuple(map(float, base)),
                       tuple(map(float, np.clip(base * rng.uniform(0.6, 0.9), 0, 1)))),
            floor_pattern=patterns[int(rng.integers(len(patterns)))],
            wall_rgb=tuple(map(float, rng.uniform(0.55, 0.95, 3))),
        ))
    wall_boxes = _wall_boxes(width, depth, interior)
    furniture = _place_furniture(rng, rooms, interior)
    weights = _CLASS_WEIGHT[pool] / _CLASS_WEIGHT[pool].sum()
    k = int(rng.integers(min(12, len(pool)), min(24, len(pool)) + 1))
    class_ids = sorted(int(c) for c in rng.choice(pool, size=k, replace=False, p=weights))
    objects = _place_objects(rng, rooms, furniture, class_ids)
    lights = []
    for room in rooms:
        x0, y0, x1, y1 = room.rect
        warm = rng.uniform(0.75, 1.0)
        lights.append((((x0 + x1) / 2, (y0 + y1) / 2, WALL_H - 0.2),
                       (float(warm), float(warm * rng.uniform(0.85, 1.0)),
                        float(warm * rng.uniform(0.7, 1.0)))))
    reachable = _reachable((width, depth), wall_boxes, furniture, objects)
    return House(seed=seed, size=(float(width), float(depth)), rooms=rooms, walls=wall_boxes,
                 furniture=furniture, objects=objects, lights=lights,
                 ambient=float(rng.uniform(0.25, 0.45)), reachable=reachable)
