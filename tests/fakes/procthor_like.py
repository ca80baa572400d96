"""Tiny ProcTHOR-like house files for the fake ``ai2thor`` (the JSON fields it reads:
``rooms[].floorPolygon``, ``objects[].id/position``, ``metadata.agent.position``).

Each house passes the suite's filter as a ProcTHOR house would: two rooms (the floor split in
two, with the same reachable cells as one room) and 13 object types, seven of them
``children`` of the table (the fake controller neither draws nor walks around children)."""

from __future__ import annotations

import gzip
import json
from pathlib import Path

import numpy as np

TYPES = ("Apple", "Book", "Bowl", "Mug", "Vase")
ON_THE_TABLE = ("Plate", "Pan", "Laptop", "Pillow", "CellPhone", "Box", "Candle")


def make_house(seed: int, width: float = 3.0, depth: float = 3.5) -> dict:
    rng = np.random.default_rng(seed)
    objects = []
    for k in range(7):
        kind = TYPES[k % len(TYPES)] if k < 6 else "Table"
        objects.append({"id": f"{kind}|{seed}|{k}",
                        "position": {"x": float(rng.uniform(0.4, width - 0.4)),
                                     "y": float(rng.uniform(0.3, 1.1)),
                                     "z": float(rng.uniform(0.4, depth - 0.4))},
                        "size": 0.35 if kind != "Table" else 0.3})
    objects[-1]["children"] = [{"id": f"{kind}|{seed}|on-table-{k}"}
                               for k, kind in enumerate(ON_THE_TABLE)]
    return {"id": f"fake-{seed}", "rooms": rooms(width, depth), "objects": objects,
            "metadata": {"agent": {"position": {"x": 0.25, "z": 0.25}}}}


def _rectangle(x0: float, x1: float, depth: float) -> list[dict]:
    return [{"x": x0, "y": 0.0, "z": 0.0}, {"x": x1, "y": 0.0, "z": 0.0},
            {"x": x1, "y": 0.0, "z": depth}, {"x": x0, "y": 0.0, "z": depth}]


def rooms(width: float, depth: float, grid: float = 0.25) -> list[dict]:
    """Two rooms side by side. The fake's reachable points of a room lie strictly inside its
    bounding box, so the first room reaches one grid step past the split: the union of the
    two is the one room's set of points, with no gap between them."""
    split = round(width / 2 / grid) * grid
    return [{"id": "room|0", "floorPolygon": _rectangle(0.0, split + grid, depth)},
            {"id": "room|1", "floorPolygon": _rectangle(split, width, depth)}]


def write_houses(path: Path, n: int, seed: int = 0) -> Path:
    path = Path(path)
    opener = gzip.open if path.suffix == ".gz" else open
    with opener(path, "wt") as fh:
        for k in range(n):
            fh.write(json.dumps(make_house(seed * 1000 + k)) + "\n")
    return path
