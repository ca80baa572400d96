"""The ProcTHOR suite: the paper's houses in AI2-THOR, read from a local ProcTHOR file.

As in the paper (§IV-A): only houses with at least 2 rooms and between 12 and 40 object types
are used (:func:`eligible`); the file's first 64 of those pretrain the initial detector and its
last 10 are the adaptation houses (``house`` = 0 to 9 picks one); the labelled classes are the
pickupable object types present in at least 20 of those houses; every adaptation house has a
static held-out set drawn with :data:`eal.envs.suite.EVAL_SEED` (frames where a queried class
is visible, every class queried). A file with fewer than 74 such houses is split the same way,
smaller: its last ``min(10, N - 1)`` adapt, the first of the others pretrain, and a class
must appear in ``min(20, houses in the suite)`` houses.

The paper counts "object classes represented" in a house without saying which; eal counts
every object type the house JSON places (furniture included, the objects on receptacles too),
which the JSON alone tells: the labelled classes are only known once AI2-THOR has loaded the
houses, and with them the upper bound of 40 would rarely bind.

AI2-THOR is started through ``ai2thor.controller.Controller``; ``EAL_THOR_PLATFORM`` (e.g.
``CloudRendering``, for a machine without a display) and ``EAL_THOR_EXECUTABLE`` (a local
Unity build) reach it (docs/thor.md).
"""

from __future__ import annotations

import collections
import gzip
import hashlib
import json
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from functools import cache
from pathlib import Path
from typing import Any

from eal.envs.suite import EVAL_SEED, EvalSet, make_eval_set
from eal.envs.thor import (
    ThorEnv,
    controller_class,
    house_lines,
    load_houses,
    parse_house,
    pickupable_types,
    start_controller,
)
from eal.errors import EalError, InputError
from eal.files import read_json, write_json

__all__ = ["ADAPTATION", "MIN_HOUSES_PER_CLASS", "MIN_ROOMS", "OBJECT_TYPES", "PRETRAINING",
           "THOR_SUITE_VERSION", "ProcthorSuite", "controller_options", "eligible",
           "house_object_types"]

THOR_SUITE_VERSION = "procthor-suite-v2"
PRETRAINING = 64
"""Houses at the start of the file that pretrain the initial detector (paper: 64)."""
ADAPTATION = 10
"""Houses at the end of the file where runs adapt (paper: 10)."""
MIN_HOUSES_PER_CLASS = 20
"""A class is labelled when present in at least this many of the suite's houses (paper: 20)."""
MIN_ROOMS = 2
"""A suite house has at least this many rooms (paper: 2)."""
OBJECT_TYPES = (12, 40)
"""A suite house places between this many object types, both included (paper: 12 and 40)."""


def house_object_types(house: dict[str, Any]) -> set[str]:
    """The object types a ProcTHOR house JSON places: the part of each object's ``id`` before
    its first ``|`` (``"Mug|2|3"`` is a Mug), over ``objects`` and, recursively, their
    ``children`` (what stands on a receptacle)."""
    types: set[str] = set()
    todo = list(house.get("objects") or [])
    while todo:
        obj = todo.pop()
        if not isinstance(obj, dict):
            continue
        name = str(obj.get("objectType") or str(obj.get("id", "")).split("|")[0])
        if name:
            types.add(name)
        todo += list(obj.get("children") or [])
    return types


def eligible(house: dict[str, Any]) -> bool:
    """Whether a house may be in the suite: at least :data:`MIN_ROOMS` rooms and between the
    bounds of :data:`OBJECT_TYPES` object types (:func:`house_object_types`)."""
    low, high = OBJECT_TYPES
    return (len(house.get("rooms") or []) >= MIN_ROOMS
            and low <= len(house_object_types(house)) <= high)


def controller_options() -> dict[str, Any]:
    """``Controller`` arguments from the environment: ``EAL_THOR_PLATFORM`` names an
    ``ai2thor.platform`` class (``CloudRendering``: no display needed), and
    ``EAL_THOR_EXECUTABLE`` a local Unity build (``local_executable_path``)."""
    options: dict[str, Any] = {}
    platform = os.environ.get("EAL_THOR_PLATFORM")
    if platform:
        try:
            import ai2thor.platform as platforms

            options["platform"] = getattr(platforms, platform)
        except (ImportError, AttributeError) as err:
            raise EalError(f"thor: EAL_THOR_PLATFORM={platform!r} is not an ai2thor.platform "
                           f"class (CloudRendering, Linux64, OSXIntel64)") from err
    executable = os.environ.get("EAL_THOR_EXECUTABLE")
    if executable:
        if not Path(executable).is_file():
            raise InputError(f"thor: EAL_THOR_EXECUTABLE {executable!r} does not exist")
        options["local_executable_path"] = executable
    return options


def _line_hash(line: str) -> str:
    return hashlib.sha256(line.strip().encode()).hexdigest()[:16]


Scan = tuple[int, tuple[int, ...], dict[int, str], dict[int, str]]


@cache
def _scan(path: str, size: int, mtime_ns: int) -> Scan:
    """:func:`_read_scan` once per process, and once per file version on disk: the result is
    kept under ``$EAL_CACHE/thor`` keyed by the file's path, size and time (an edit rescans),
    because judging every house means parsing every line (ProcTHOR-10k: 10,000 houses), and
    every run of a sweep opens the suite in a process of its own."""
    from eal.detector import cache_dir

    key = hashlib.sha256(f"{path}:{size}:{mtime_ns}:{THOR_SUITE_VERSION}".encode()).hexdigest()
    cached = cache_dir() / "thor" / f"scan-{key[:16]}.json.gz"
    try:
        with gzip.open(cached, "rt") as fh:
            data = json.load(fh)
        return (int(data["n"]), tuple(int(k) for k in data["chosen"]),
                {int(k): v for k, v in data["fingerprints"].items()},
                {int(k): v for k, v in data["tail"].items()})
    except (OSError, EOFError, ValueError, KeyError, TypeError):
        pass  # absent or unreadable: scan the file
    n, chosen, fingerprints, tail = _read_scan(path)
    cached.parent.mkdir(parents=True, exist_ok=True)
    partial = cached.with_name(cached.name + f".{os.getpid()}.tmp")
    with gzip.open(partial, "wt") as fh:
        json.dump({"n": n, "chosen": list(chosen), "fingerprints": fingerprints,
                   "tail": tail}, fh)
    os.replace(partial, cached)
    return n, chosen, fingerprints, tail


def _read_scan(path: str) -> Scan:
    """In one pass: the file's number of houses, the lines of its :func:`eligible` houses,
    the layout fingerprint of the first PRETRAINING and last ADAPTATION of those, and the
    text of the last ones. Every line is parsed to judge it; the adaptation houses sit at the
    end of the file, and keeping their text spares a second pass each time one is opened."""
    fingerprints: dict[int, str] = {}
    chosen: list[int] = []
    last: collections.deque[tuple[int, str]] = collections.deque(maxlen=ADAPTATION)
    n = 0
    for index, line in house_lines(path):
        n = index + 1
        if not line.strip():
            raise InputError(f"thor: line {index} of {path!r} is empty")
        if not eligible(parse_house(line, index, path)):
            continue
        chosen.append(index)
        if len(chosen) <= PRETRAINING:
            fingerprints[index] = _line_hash(line)
        last.append((index, line))
    fingerprints.update((k, _line_hash(line)) for k, line in last)
    return n, tuple(chosen), fingerprints, dict(last)


@dataclass(frozen=True)
class ProcthorSuite:
    """The pretraining and adaptation houses of a ProcTHOR file (line indices).

    Attributes:
        path: the ``.jsonl.gz`` (or ``.jsonl``) file, one house JSON per line.
        n_houses: lines in the file.
        n_eligible: lines holding a house the suite may use (:func:`eligible`).
        pretraining: line indices of the pretraining houses.
        adaptation: line indices of the adaptation houses (``house`` k is ``adaptation[k]``).
        fingerprints: line index -> a hash of the house's JSON (its layout).
        tail: line index -> the JSON text of the file's last houses (the adaptation ones),
            read by the scan.
    """

    path: Path
    n_houses: int
    n_eligible: int
    pretraining: tuple[int, ...]
    adaptation: tuple[int, ...]
    fingerprints: dict[int, str]
    tail: dict[int, str]

    @classmethod
    def open(cls, path: str | os.PathLike) -> ProcthorSuite:
        """The suite of a ProcTHOR file (an :class:`eal.InputError` when it cannot be one)."""
        path = Path(path)
        if not path.is_file():
            raise InputError(f"thor: house file {str(path)!r} does not exist (a local "
                             f"ProcTHOR .jsonl.gz; docs/thor.md)")
        stat = path.stat()
        n, chosen, fingerprints, tail = _scan(str(path.resolve()), stat.st_size,
                                              stat.st_mtime_ns)
        if len(chosen) < 2:
            low, high = OBJECT_TYPES
            raise InputError(f"thor: {str(path)!r} holds {len(chosen)} usable house(s) of {n}; "
                             f"the suite needs at least 2 (one to pretrain, one to adapt) with "
                             f">= {MIN_ROOMS} rooms and {low}-{high} object types each")
        n_adapt = min(ADAPTATION, len(chosen) - 1)
        n_pre = min(PRETRAINING, len(chosen) - n_adapt)
        return cls(path, n, len(chosen), chosen[:n_pre], chosen[-n_adapt:], fingerprints, tail)

    @property
    def version(self) -> str:
        """The suite's identity: version, file layout fingerprints (a changed file is another
        suite, never a stale cache)."""
        layout = ",".join(f"{k}:{self.fingerprints[k]}"
                          for k in self.pretraining + self.adaptation)
        digest = hashlib.sha256(layout.encode()).hexdigest()[:12]
        return f"{THOR_SUITE_VERSION}:{self.n_houses}:{digest}"

    def adaptation_line(self, house: int) -> int:
        """The line of adaptation house ``house`` (0-based among the adaptation houses)."""
        if isinstance(house, bool) or not isinstance(house, int) \
                or not 0 <= house < len(self.adaptation):
            raise InputError(f"thor: house must be an adaptation house, 0 to "
                             f"{len(self.adaptation) - 1} ({str(self.path)!r} has "
                             f"{self.n_houses} houses, {self.n_eligible} usable; the last "
                             f"{len(self.adaptation)} usable ones adapt), got {house!r}")
        return self.adaptation[house]

    def houses(self, lines: Sequence[int]) -> dict[int, dict[str, Any]]:
        """The house JSON of each of ``lines``: the last houses from the scan, the others read
        from the file in one pass (which stops at the last one needed)."""
        out = {k: parse_house(self.tail[k], k, self.path) for k in lines if k in self.tail}
        rest = [k for k in lines if k not in out]
        return {**out, **(load_houses(self.path, rest) if rest else {})}

    def class_names(self, progress: Callable[[str], None] | None = None) -> list[str]:
        """The labelled classes, sorted: pickupable object types present in at least
        ``min(MIN_HOUSES_PER_CLASS, houses in the suite)`` of the suite's houses. AI2-THOR
        says which objects are pickupable, so each house is loaded once; the answer is cached
        under ``$EAL_CACHE/thor``."""
        from eal.detector import cache_dir

        cached = cache_dir() / "thor" / f"classes-{self.version.replace(':', '-')}.json"
        if cached.is_file():
            return list(read_json(cached)["class_names"])
        houses = self.pretraining + self.adaptation
        loaded = self.houses(houses)
        counts: collections.Counter[str] = collections.Counter()
        controller = start_controller(controller_class(), scene=loaded[houses[0]], width=64,
                                      height=64, **controller_options())
        try:
            for done, k in enumerate(houses):
                event = controller.reset(scene=loaded[k]) if done else controller.last_event
                counts.update(pickupable_types(event.metadata.get("objects", [])))
                if progress is not None and (done + 1) % 10 == 0:
                    progress(f"thor: classes: {done + 1}/{len(houses)} houses read")
        finally:
            controller.stop()
        need = min(MIN_HOUSES_PER_CLASS, len(houses))
        names = sorted(t for t, c in counts.items() if c >= need)
        if not names:
            raise InputError(f"thor: no pickupable object type is present in {need} of the "
                             f"suite's {len(houses)} houses in {str(self.path)!r}")
        write_json(cached, {"suite": self.version, "class_names": names,
                            "houses_per_class": dict(sorted(counts.items()))})
        return names

    def env(self, line: int, *, image_size: int, class_names: Sequence[str]) -> ThorEnv:
        """The AI2-THOR environment of the house on ``line``."""
        house = self.houses([line])[line]
        return ThorEnv(self.path, line, class_names=class_names, image_size=image_size,
                       controller_kwargs=controller_options(), house=house)

    def eval_set(self, house: int, n_frames: int, image_size: int, class_names: Sequence[str],
                 progress: Callable[[int, int], None] | None = None) -> EvalSet:
        """The static held-out set of adaptation house ``house`` (the embedded suite's
        protocol and seed), cached under ``$EAL_CACHE/evalsets``."""
        from eal.detector import cache_dir

        line = self.adaptation_line(house)
        names = json.dumps(list(class_names))
        return make_eval_set(
            lambda: self.env(line, image_size=image_size, class_names=class_names), line,
            n_frames, image_size=image_size, seed=EVAL_SEED,
            cache_dir=cache_dir() / "evalsets", progress=progress,
            suite=self.version, fingerprint=f"{self.fingerprints[line]}:{names}")

    def pretraining_dataset(self, frames_per_house: int, image_size: int,
                            class_names: Sequence[str], *, houses: int = PRETRAINING,
                            seed: int = 0, min_objects: int = 0,
                            progress: Callable[[str], None] | None = None
                            ) -> Callable[[Path], Path]:
        """The pretraining set (:func:`eal.pretraining.frames_dataset`) of the first
        ``houses`` pretraining houses, keyed by the suite and the classes."""
        from eal.pretraining import frames_dataset

        if isinstance(houses, bool) or not isinstance(houses, int) or houses < 1:
            raise InputError(f"thor: pretraining houses must be an int >= 1, got {houses!r}")
        chosen = self.pretraining[:houses]
        key = (f"{self.version}:{len(chosen)}:{frames_per_house}:{seed}:{min_objects}:"
               f"{image_size}:{','.join(class_names)}")
        return frames_dataset(
            key, chosen,
            lambda line: self.env(line, image_size=image_size, class_names=class_names),
            class_names, frames_per_house, seed, min_objects, progress)
