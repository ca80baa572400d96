"""Two-stage selection (PPAL, with the paper's change; docs/design.md §4).

Stage 1 keeps the ``pool_factor * A`` highest-scoring unannotated candidates; ties are
broken in a seeded random order (without a seed: the earlier candidate in the given order).
Breaking them by collection order would fill the pool with a run's earliest frames whenever
few frames score above zero, as Prediction Discrepancy's do with a weak detector. Stage 2
clusters them together with the annotated frames, which are fixed medoids, by k-medoids on
``1 - CCMS``; the ``A`` free medoids are the frames to annotate next, so that no selected
frame is close to a previous annotation.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from eal._eal import ccms, kmedoids
from eal.checks import check_choice, check_count, check_path
from eal.errors import InputError

__all__ = ["FrameObjects", "Selection", "check_settings", "select", "stage_one"]


def check_settings(*, score: str, pool_factor: int, resnet_weights: str | None) -> None:
    """A configuration's ``[selection]`` section (``score``, ``pool_factor``,
    ``resnet_weights``), by the settings' flat names.

    Raises:
        InputError: an unknown score, a pool factor out of ``1..1000``, CCMS feature weights
            that are not a file.
    """
    from eal.scoring import SCORES  # the scores' names: stage one ranks by one of them

    check_choice("score", score, SCORES)
    check_count("pool_factor", pool_factor, 1, 1_000)
    check_path("resnet_weights", resnet_weights, "file")


@dataclass(frozen=True)
class FrameObjects:
    """The predicted objects of one frame as CCMS sees them.

    Attributes:
        classes: int64 ``(n,)``; scores: float32 ``(n,)``; features: float32 ``(n, D)``.
    """

    classes: np.ndarray
    scores: np.ndarray
    features: np.ndarray


@dataclass(frozen=True)
class Selection:
    """What one selection chose, and what the run records about it.

    Attributes:
        selected: int64 ``(A',)`` frame ids to annotate, ``A' = min(A, available)``.
        pool: int64 ``(K,)`` the stage-1 candidates, best score first.
        pool_scores: float64 ``(K,)`` their scores.
        clusters: int64 ``(K,)`` per pool candidate, the frame id of its medoid (an annotated
            frame's id when the candidate falls into that frame's cluster).
    """

    selected: np.ndarray
    pool: np.ndarray
    pool_scores: np.ndarray
    clusters: np.ndarray


def _stack(frames: Sequence[FrameObjects]) -> tuple[np.ndarray, ...]:
    dims = {f.features.shape[1] for f in frames if len(f.features)}
    if len(dims) > 1:
        raise InputError(f"selection: feature dimensions differ between frames: {sorted(dims)}")
    dim = dims.pop() if dims else 1
    classes = np.concatenate([np.asarray(f.classes, np.int64).reshape(-1) for f in frames])
    scores = np.concatenate([np.asarray(f.scores, np.float32).reshape(-1) for f in frames])
    features = np.concatenate(
        [np.asarray(f.features, np.float32).reshape(-1, dim) for f in frames]
    )
    offsets = np.zeros(len(frames) + 1, np.int64)
    np.cumsum([len(np.asarray(f.classes).reshape(-1)) for f in frames], out=offsets[1:])
    return classes, scores, features, offsets


def stage_one(candidates: Sequence[int], scores: np.ndarray, annotated: Sequence[int],
              budget: int, pool_factor: int = 3, *,
              seed: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The ``pool_factor * budget`` best-scoring unannotated candidates, as int64 frame ids
    and their float64 scores, best first.

    Ties are broken by a random order drawn from ``seed`` (the same seed, the same pool), or
    with ``seed=None`` by the order of ``candidates``."""
    scores = np.asarray(scores, dtype=np.float64).reshape(-1)
    if len(scores) != len(candidates):
        raise InputError(f"selection: {len(scores)} scores for {len(candidates)} candidates")
    if not np.all(np.isfinite(scores)):
        raise InputError("selection: scores must be finite")
    annotated_set = {int(a) for a in annotated}
    keep = [k for k, c in enumerate(candidates) if int(c) not in annotated_set]
    ids = np.asarray([int(candidates[k]) for k in keep], np.int64)
    if len(set(ids.tolist())) != len(ids):
        raise InputError("selection: candidate frame ids must be distinct")
    kept_scores = scores[keep]
    if seed is None:
        tie_rank = np.arange(len(ids))
    else:
        tie_rank = np.random.default_rng([int(seed), 0x7E5]).permutation(len(ids))
    order = np.lexsort((tie_rank, -kept_scores))[: pool_factor * budget]
    return ids[order], kept_scores[order]


def select(
    candidates: Sequence[int],
    scores: Sequence[float] | np.ndarray,
    annotated: Sequence[int],
    objects: Mapping[int, FrameObjects] | Callable[[list[int]], Mapping[int, FrameObjects]],
    budget: int,
    *,
    pool_factor: int = 3,
    min_score: float = 0.05,
    seed: int | None = None,
) -> Selection:
    """Selects up to ``budget`` frames to annotate.

    Args:
        candidates: frame ids of the collection buffer (annotated ones are skipped).
        scores: float ``(len(candidates),)``, the score method's value of each candidate.
        annotated: frame ids already in the annotation buffer.
        objects: the predicted objects of the pool's and the annotated frames: a mapping
            by frame id, or a function computing them for a list of frame ids (called once,
            with only the frames that stage 2 clusters).
        budget: ``A``, the annotations of this round.
        pool_factor: stage 1 keeps ``pool_factor * A`` candidates (paper: 3).
        seed: seeds stage 1's tie order and k-medoids (``None``: ties by the candidates'
            order).
    """
    if isinstance(budget, bool) or int(budget) != budget or budget < 1:
        raise InputError(f"selection: budget must be a positive int, got {budget!r}")
    if pool_factor < 1:
        raise InputError(f"selection: pool_factor must be >= 1, got {pool_factor}")
    pool, pool_scores = stage_one(candidates, scores, annotated, budget, pool_factor,
                                  seed=seed)
    if len(pool) <= budget:
        return Selection(pool.copy(), pool, pool_scores, pool.copy())
    fixed = sorted({int(a) for a in annotated})
    points = [*fixed, *pool.tolist()]
    if callable(objects):
        objects = objects(points)
    missing = [p for p in points if p not in objects]
    if missing:
        raise InputError(f"selection: no objects given for frames {missing[:5]}")
    similarity = ccms(*_stack([objects[p] for p in points]), min_score=min_score)
    medoids, labels = kmedoids(similarity, budget, fixed=np.arange(len(fixed)), seed=seed)
    point_ids = np.asarray(points, np.int64)
    return Selection(
        selected=point_ids[medoids],
        pool=pool,
        pool_scores=pool_scores,
        clusters=point_ids[labels[len(fixed):]],
    )
