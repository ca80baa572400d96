"""``eal record``: films a replay dataset in a MuJoCo house of the embedded suite, with a robot
that moves like the paper's Spot (waypoints, random rotations, sitting and crouching)."""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from eal.envs.protocol import GroundTruth
from eal.envs.replay.dataset import CAMERA_HEIGHTS, REPLAY_FORMAT, ReplayDataset
from eal.envs.replay.validation import load_replay
from eal.errors import InputError, PlanningError

__all__ = ["record_house_dataset"]


def _labels_json(gt: GroundTruth, names: Sequence[str]) -> list[dict]:
    return [{"class": names[int(c)], "box": [round(float(v), 2) for v in b]}
            for b, c in zip(gt.boxes, gt.classes, strict=True)]


def _write_frame(root: Path, rel: str, rgb: np.ndarray) -> str:
    import cv2

    path = root / rel
    path.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(path), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)):
        raise InputError(f"record: cannot write {str(path)!r}")
    return rel


class _Pilot:
    """A Spot-like robot in a house: walks between random waypoints along the house's
    free cells, with random rotations, sitting and crouching injected (paper §V-A)."""

    def __init__(self, env, rng: np.random.Generator, cell_m: float, yaw_deg: float) -> None:
        self.env, self.rng = env, rng
        self.cell_m, self.yaw_deg = cell_m, yaw_deg
        lattice = env.lattice
        self.free = np.asarray(lattice.reachable)
        self.grid = 0.25  # the house's cell size
        cells = np.argwhere(self.free)
        i, j = cells[rng.integers(len(cells))]
        self.x, self.y = (j + 0.5) * self.grid, (i + 0.5) * self.grid
        self.yaw = float(rng.integers(round(360 / yaw_deg))) * yaw_deg
        self.height = "stand"
        self.route: list[tuple[float, float]] = []

    def _is_free(self, x: float, y: float) -> bool:
        i, j = int(y // self.grid), int(x // self.grid)
        return 0 <= i < self.free.shape[0] and 0 <= j < self.free.shape[1] \
            and bool(self.free[i, j])

    def _new_route(self) -> None:
        lattice = self.env.lattice
        here = (int(self.y // self.grid), int(self.x // self.grid))
        cells = np.argwhere(self.free)
        goal = cells[self.rng.integers(len(cells))]
        try:
            start = lattice.index((*here, 0, 0))
            actions = lattice.shortest_path(start, lattice.index((int(goal[0]), int(goal[1]),
                                                                  0, 0)))
        except (PlanningError, InputError):  # another component of the house: a new goal later
            actions = []
        self.route = []
        state = start if actions else 0
        for a in actions:  # the cells the shortest path crosses, in order
            state = lattice.step(state, a)
            i, j, _, _ = lattice.state(state)
            cell = ((j + 0.5) * self.grid, (i + 0.5) * self.grid)
            if not self.route or self.route[-1] != cell:
                self.route.append(cell)

    def act(self) -> str:
        """Takes one action and returns its name."""
        roll = self.rng.random()
        if roll < 0.04:
            return self._set_height("sit" if self.height != "sit" else "stand")
        if roll < 0.08:
            return self._set_height("crouch" if self.height != "crouch" else "stand")
        if roll < 0.16:
            return self._turn(1 if self.rng.random() < 0.5 else -1)
        if roll < 0.20:  # a sidestep or a step back, where there is room
            name = ("left", "right", "backward")[int(self.rng.integers(3))]
            if self._translate(name):
                return name
        while self.route and math.dist(self.route[0], (self.x, self.y)) < self.cell_m:
            self.route.pop(0)
        if not self.route:
            self._new_route()
            if not self.route:
                return self._turn(1)
        tx, ty = self.route[0]
        # Heading: degrees clockwise from +y, as the house camera takes it.
        want = math.degrees(math.atan2(tx - self.x, ty - self.y)) % 360
        error = (want - self.yaw + 180) % 360 - 180
        if abs(error) > self.yaw_deg / 2:
            return self._turn(1 if error > 0 else -1)
        if not self._translate("forward"):
            self.route = []
            return self._turn(1)
        return "forward"

    def _translate(self, name: str) -> bool:
        """Moves one cell forward, backward, left or right of the heading, if that is free."""
        offset = {"forward": 0.0, "right": 90.0, "backward": 180.0, "left": 270.0}[name]
        h = math.radians(self.yaw + offset)
        nx, ny = self.x + self.cell_m * math.sin(h), self.y + self.cell_m * math.cos(h)
        if not self._is_free(nx, ny):
            return False
        self.x, self.y = nx, ny
        return True

    def _turn(self, direction: int) -> str:
        self.yaw = (self.yaw + direction * self.yaw_deg) % 360
        return "rotate_cw" if direction > 0 else "rotate_ccw"

    def _set_height(self, height: str) -> str:
        self.height = height
        return height

    def film(self) -> tuple[np.ndarray, GroundTruth]:
        return self.env.view(self.x, self.y, self.yaw, 15.0, CAMERA_HEIGHTS[self.height])

    def pose(self) -> dict:
        return {"x": round(self.x, 4), "y": round(self.y, 4), "yaw_deg": round(self.yaw, 3),
                "height": self.height}


def record_house_dataset(out: str | Path, *, house: int = 1000, trajectories: int = 50,
                         steps: int = 200, heldout: int = 200, pretrain: int = 100,
                         image_size: int = 640, seed: int = 0, cell_m: float = 0.15,
                         yaw_deg: float = 10.0, progress: bool = True) -> ReplayDataset:
    """Films a replay dataset in a house of the embedded suite (paper's budget by default:
    50 trajectories of 200 steps, 200 held-out frames, 100 pretraining frames).

    The robot walks between random waypoints (seeded by ``seed``) with random rotations,
    sitting and crouching; every step's frame is labelled from the simulator's segmentation.
    The pretraining frames come from the suite's pretraining houses (the paper's "objects
    arranged in different configurations" of the same scene), the held-out frames from
    random poses in ``house``. Returns the dataset, loaded back and validated.
    """
    from tqdm.auto import tqdm

    from eal.envs.suite import PRETRAINING_HOUSES, suite_class_names, suite_env

    out = Path(out)
    if (out / "dataset.json").exists():
        raise InputError(f"record: {str(out)!r} already holds a dataset")
    for name, value, low in (("trajectories", trajectories, 1), ("steps", steps, 2),
                             ("heldout", heldout, 1), ("pretrain", pretrain, 0),
                             ("house", house, 0), ("seed", seed, 0),
                             ("image_size", image_size, 32)):
        if isinstance(value, bool) or not isinstance(value, int) or value < low:
            raise InputError(f"record: {name} must be an int >= {low}, got {value!r}")
    names = suite_class_names()
    rng = np.random.default_rng([seed, house])
    files = []
    with suite_env(house, image_size=image_size) as env:
        for t in tqdm(range(trajectories), desc="recording trajectories", disable=not progress):
            pilot = _Pilot(env, rng, cell_m, yaw_deg)
            record: dict[str, list] = {"frames": [], "poses": [], "actions": [], "labels": []}
            for k in range(steps):
                action = None if k == 0 else pilot.act()
                rgb, gt = pilot.film()
                record["frames"].append(_write_frame(out, f"images/t{t:03d}/{k:04d}.png", rgb))
                record["poses"].append(pilot.pose())
                record["actions"].append(action)
                record["labels"].append(_labels_json(gt, names))
            rel = f"trajectories/{t:03d}.json"
            (out / "trajectories").mkdir(parents=True, exist_ok=True)
            (out / rel).write_text(json.dumps(record))
            files.append(rel)
        held: dict[str, list] = {"frames": [], "labels": []}
        for k in range(heldout):
            pilot = _Pilot(env, rng, cell_m, yaw_deg)
            pilot.height = ("sit", "crouch", "stand")[int(rng.integers(3))]
            rgb, gt = pilot.film()
            held["frames"].append(_write_frame(out, f"images/heldout/{k:04d}.png", rgb))
            held["labels"].append(_labels_json(gt, names))
        (out / "heldout.json").write_text(json.dumps(held))
    pre: dict[str, list] = {"frames": [], "labels": []}
    # About 10 frames per pretraining house, as many houses as that takes (at most 64).
    houses = PRETRAINING_HOUSES[:max(1, min(len(PRETRAINING_HOUSES), pretrain // 10))]
    per_house = np.array_split(np.arange(pretrain), len(houses))
    for house_seed, ks in zip(houses, per_house, strict=True):
        if not len(ks):
            continue
        with suite_env(house_seed, image_size=image_size) as env:
            for k in ks:
                pilot = _Pilot(env, rng, cell_m, yaw_deg)
                rgb, gt = pilot.film()
                pre["frames"].append(_write_frame(out, f"images/pretrain/{k:04d}.png", rgb))
                pre["labels"].append(_labels_json(gt, names))
    (out / "pretrain.json").write_text(json.dumps(pre))
    meta = {"format": REPLAY_FORMAT, "class_names": names,
            "lattice": {"cell_m": cell_m, "yaw_deg": yaw_deg,
                        "heights": ["sit", "crouch", "stand"]},
            "camera": {"width": image_size, "height": image_size, "hfov_deg": 90.0},
            "trajectories": files, "heldout": "heldout.json",
            "pretrain": "pretrain.json" if pretrain else None,
            "source": {"simulator": "eal MuJoCo house", "house": house, "seed": seed}}
    (out / "dataset.json").write_text(json.dumps(meta, indent=1))
    return load_replay(out)
