"""The fixed, versioned benchmark suite of the embedded simulator, and its evaluation sets.

Mirroring the paper (§IV-A): 64 pretraining houses and 10 adaptation houses; object classes
are kept when present in enough houses of the suite (the paper: 20 of its scenes). Changing
any of this changes results, so it is versioned: a new layout gets a new ``SUITE_VERSION``.
"""

from __future__ import annotations

import hashlib
import io
import itertools
import json
import os
from collections.abc import Callable
from dataclasses import dataclass
from functools import cache
from pathlib import Path

import numpy as np

from eal.envs.house.generator import CLASS_NAMES, generate_house
from eal.envs.protocol import GroundTruth
from eal.errors import InputError
from eal.files import atomic_write_bytes

__all__ = [
    "ADAPTATION_HOUSES",
    "EVAL_SEED",
    "PRETRAINING_HOUSES",
    "SUITE_VERSION",
    "EvalSet",
    "house_fingerprint",
    "make_eval_set",
    "static_eval_set",
    "suite_class_names",
    "suite_classes",
    "suite_env",
]

SUITE_VERSION = "house-suite-v1"
PRETRAINING_HOUSES = tuple(range(64))
"""House seeds of the pretraining houses."""
ADAPTATION_HOUSES = tuple(range(1000, 1010))
"""House seeds of the adaptation houses (where runs adapt and are evaluated)."""
MIN_HOUSES_PER_CLASS = 20
EVAL_SEED = 0
"""Seeds every static held-out set: a house's set is the same for every run seed and method
(paper §IV-C), so that runs on one house are scored on the same frames."""


@cache
def suite_classes() -> tuple[int, ...]:
    """Class ids present in at least ``MIN_HOUSES_PER_CLASS`` houses of the suite."""
    counts = np.zeros(len(CLASS_NAMES), int)
    for seed in PRETRAINING_HOUSES + ADAPTATION_HOUSES:
        for c in generate_house(seed).class_ids:
            counts[c] += 1
    return tuple(int(c) for c in np.nonzero(counts >= MIN_HOUSES_PER_CLASS)[0])


@cache
def house_fingerprint(house_seed: int) -> str:
    """:meth:`House.fingerprint` of a suite house: what a cache of its frames is keyed by."""
    return generate_house(int(house_seed)).fingerprint()


@dataclass(frozen=True)
class EvalSet:
    """A held-out labelled set of one house: ``frames`` uint8 ``(N, H, W, 3)``, ``states``
    int64 ``(N,)``, and per frame its :class:`GroundTruth`."""

    house_seed: int
    frames: np.ndarray
    states: np.ndarray
    labels: list[GroundTruth]

    def __len__(self) -> int:
        return len(self.states)


def _atomic_savez(path: Path, **arrays: np.ndarray) -> None:
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)
    atomic_write_bytes(path, buf.getvalue())


def make_eval_set(
    env_factory: Callable[[], object],
    house_seed: int,
    n_frames: int = 1000,
    *,
    image_size: int,
    seed: int = 0,
    cache_dir: str | os.PathLike | None = None,
    max_tries_per_frame: int = 200,
    progress: Callable[[int, int], None] | None = None,
    suite: str = SUITE_VERSION,
    fingerprint: str | None = None,
) -> EvalSet:
    """N labelled frames where a queried class is visible (paper §IV-C), cached on disk.

    Queries cycle through the house's classes (so every class is queried at least once when
    ``n_frames`` allows); each query draws random reachable states, seeded, until one shows
    the queried class in its ground truth.

    Args:
        env_factory: builds the house's environment (called once, only on a cache miss).
        house_seed, n_frames, seed: what the set is; together with ``image_size`` (the
            side of the frames ``env_factory``'s environment renders) and the house's
            :func:`house_fingerprint` they name the cache file, so that a generator change
            or another frame size is a cache miss, never a stale set.
        cache_dir: where the set is cached (``None``: not cached).
        progress: called as ``progress(done, total)``.
        suite, fingerprint: the suite's version and the house's layout fingerprint in the
            cache key (default: the embedded suite's, :func:`house_fingerprint`); another
            backend passes its own (its houses' ids are not the embedded suite's seeds).
    """
    if n_frames < 1:
        raise InputError(f"eval set: n_frames must be >= 1, got {n_frames}")
    path = None
    if cache_dir is not None:
        layout = house_fingerprint(house_seed) if fingerprint is None else fingerprint
        key = json.dumps([suite, house_seed, layout, n_frames, seed, int(image_size)],
                         sort_keys=True)
        name = f"eval-{house_seed}-{hashlib.sha256(key.encode()).hexdigest()[:12]}.npz"
        path = Path(cache_dir) / name
        if path.exists():
            return _load(path, house_seed, int(image_size))
    env = env_factory()
    try:
        rng = np.random.default_rng([seed, house_seed])
        present = sorted(set(env.object_classes().tolist()) - {-1})
        states = env.lattice.reachable_states()
        frames, chosen, labels = [], [], []
        for k in range(n_frames):
            query = present[k % len(present)]
            for _ in range(max_tries_per_frame):
                obs = env.teleport(int(states[rng.integers(len(states))]))
                gt = env.ground_truth()
                if query in gt.classes:
                    break
            # When the class is never visible enough, the last frame stands (still labelled).
            frames.append(obs.rgb)
            chosen.append(obs.state)
            labels.append(gt)
            if progress is not None:
                progress(k + 1, n_frames)
    finally:
        env.close()
    out = EvalSet(house_seed, np.stack(frames), np.asarray(chosen, np.int64), labels)
    if out.frames.shape[1:3] != (image_size, image_size):
        raise InputError(f"eval set: image_size is {image_size} but the environment renders "
                         f"{out.frames.shape[2]} x {out.frames.shape[1]} frames")
    if path is not None:
        counts = np.array([len(g) for g in labels], np.int64)
        _atomic_savez(path, frames=out.frames, states=out.states, counts=counts,
                      boxes=np.concatenate([g.boxes for g in labels]).reshape(-1, 4),
                      classes=np.concatenate([g.classes for g in labels]))
    return out


def _load(path: Path, house_seed: int, image_size: int) -> EvalSet:
    try:
        with np.load(path) as data:
            frames, states, counts = data["frames"], data["states"], data["counts"]
            boxes, classes = data["boxes"], data["classes"]
    except Exception as err:
        raise InputError(f"eval set cache {str(path)!r} is unreadable ({err}); delete it") from err
    if frames.shape[1:3] != (image_size, image_size):
        raise InputError(f"eval set cache {str(path)!r} holds {frames.shape[2]} x "
                         f"{frames.shape[1]} frames, not {image_size} x {image_size}; delete it")
    offsets = np.concatenate([[0], np.cumsum(counts)])
    labels = [GroundTruth(boxes[a:b], classes[a:b]) for a, b in itertools.pairwise(offsets)]
    return EvalSet(house_seed, frames, states, labels)


def suite_env(house_seed: int, **kwargs: object):
    """The :class:`~eal.envs.house.HouseEnv` of a suite house, labelling the suite's classes."""
    from eal.envs.house import HouseEnv

    return HouseEnv(house_seed, labelled_classes=suite_classes(), **kwargs)


def suite_class_names() -> list[str]:
    """Names of the suite's classes, in label-id order."""
    return [CLASS_NAMES[c] for c in suite_classes()]


def static_eval_set(house_seed: int, n_frames: int, image_size: int,
                    progress: Callable[[int, int], None] | None = None) -> EvalSet:
    """The static held-out set of a suite house: ``n_frames`` labelled frames of
    ``image_size`` px drawn with :data:`EVAL_SEED`, cached under ``$EAL_CACHE/evalsets``.
    It depends on the house, the frame size and the set's size only: never on a run's seed,
    score or agent."""
    from eal.detector import cache_dir

    return make_eval_set(lambda: suite_env(house_seed, image_size=image_size), house_seed,
                         n_frames, image_size=image_size, seed=EVAL_SEED,
                         cache_dir=cache_dir() / "evalsets", progress=progress)
