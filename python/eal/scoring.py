"""Scoring methods: the agent's feedback signal and the selection's ranking (paper §III, §IV-B).

Each method maps the collection buffer to one float per frame:

- ``discrepancy``: Prediction Discrepancy, the mean over visited neighbours (ours).
- ``count``: the number of predicted objects.
- ``entropy``: the sum over predicted boxes of the entropy of their class distribution.
- ``random``: uniform noise from the run's seeded generator.
- ``oracle``: the sum over ground-truth objects of ``1 - AP50`` of their class at the last
  evaluation (it reads the labels, so it is an upper reference, not a usable method).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from eal._eal import Lattice
from eal.camera import Camera
from eal.detections import Detections
from eal.envs.protocol import GroundTruth
from eal.errors import InputError
from eal.prediction_discrepancy import frame_discrepancy, pairs_discrepancy

__all__ = ["SCORES", "ScoringContext", "score"]


@dataclass
class ScoringContext:
    """What a scoring method may read.

    Attributes:
        lattice, camera: of the environment.
        states: int ``(M,)`` flat state of each buffer frame.
        predictions: the current model's predictions of each frame.
        rng: the run's generator for ``random``.
        truths: ground truth of each frame (``oracle`` only; ``None`` otherwise).
        class_ap: float ``(C,)`` AP50 per class at the last evaluation (``oracle`` only).
        overlaps: for ``discrepancy`` on recorded trajectories: int64 ``(P, 2)`` pairs of
            frames and their float64 ``(P, 4)`` overlap regions in each (homography); ``None``
            pairs lattice neighbours with the regions of the action between them.
    """

    lattice: Lattice | None
    camera: Camera
    states: Sequence[int]
    predictions: Sequence[Detections]
    rng: np.random.Generator
    truths: Sequence[GroundTruth] | None = None
    class_ap: np.ndarray | None = None
    discrepancy_kwargs: dict = field(default_factory=dict)
    overlaps: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None


def discrepancy(ctx: ScoringContext) -> np.ndarray:
    if ctx.overlaps is not None:
        pairs, regions_a, regions_b = ctx.overlaps
        return pairs_discrepancy(pairs, regions_a, regions_b, ctx.predictions, ctx.camera,
                                 **ctx.discrepancy_kwargs).frames
    if ctx.lattice is None:
        raise InputError("discrepancy: needs a lattice or the frames' overlaps")
    return frame_discrepancy(ctx.lattice, ctx.states, ctx.predictions, ctx.camera,
                             **ctx.discrepancy_kwargs).frames


def count(ctx: ScoringContext) -> np.ndarray:
    return np.array([len(p) for p in ctx.predictions], np.float64)


def entropy(ctx: ScoringContext) -> np.ndarray:
    out = np.zeros(len(ctx.predictions))
    for k, p in enumerate(ctx.predictions):
        if len(p) == 0:
            continue
        if p.probs is None:
            raise InputError("entropy: the predictions carry no class-probability vectors")
        probs = np.clip(p.probs.astype(np.float64), 0.0, None)
        totals = probs.sum(axis=1, keepdims=True)
        probs = np.divide(probs, totals, out=np.zeros_like(probs), where=totals > 0)
        logs = np.log(probs, out=np.zeros_like(probs), where=probs > 0)
        out[k] = float(-(probs * logs).sum())
    return out


def random(ctx: ScoringContext) -> np.ndarray:
    return ctx.rng.random(len(ctx.predictions))


def oracle(ctx: ScoringContext) -> np.ndarray:
    if ctx.truths is None or ctx.class_ap is None:
        raise InputError("oracle: needs the frames' ground truth and the last per-class AP")
    gap = 1.0 - np.nan_to_num(np.asarray(ctx.class_ap, np.float64), nan=0.0)
    return np.array([float(gap[t.classes].sum()) if len(t) else 0.0 for t in ctx.truths])


SCORES: dict[str, Callable[[ScoringContext], np.ndarray]] = {
    "discrepancy": discrepancy,
    "count": count,
    "entropy": entropy,
    "random": random,
    "oracle": oracle,
}
"""The scoring methods by name."""


def score(name: str, ctx: ScoringContext) -> np.ndarray:
    """float64 ``(M,)``: the named method's score of every buffer frame."""
    try:
        method = SCORES[name]
    except KeyError:
        raise InputError(f"score: unknown method {name!r}; choose from {sorted(SCORES)}") from None
    values = np.asarray(method(ctx), np.float64)
    if values.shape != (len(ctx.predictions),):
        raise InputError(f"score {name}: returned shape {values.shape}")
    return values
