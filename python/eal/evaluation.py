"""Detection metrics: AP50 / mAP50, F1, and the annotated-data characteristics of Table I.

AP is the area under the precision envelope (all-point interpolation, as in PASCAL VOC 2010+
and COCO's per-threshold AP before its 101-point sampling), at an IoU threshold of 0.5 with
greedy matching by descending confidence per class.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np

from eal.detections import Detections
from eal.envs.protocol import GroundTruth
from eal.errors import InputError

__all__ = [
    "DetectionMetrics",
    "annotated_split",
    "average_precision",
    "class_entropy",
    "evaluate",
    "f1_score",
    "iou_matrix",
    "match",
]


def iou_matrix(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """IoU of float ``(N, 4)`` and ``(M, 4)`` boxes ``x0, y0, x1, y1``: float64 ``(N, M)``."""
    a = np.asarray(a, np.float64).reshape(-1, 4)
    b = np.asarray(b, np.float64).reshape(-1, 4)
    lt = np.maximum(a[:, None, :2], b[None, :, :2])
    rb = np.minimum(a[:, None, 2:], b[None, :, 2:])
    inter = np.prod(np.clip(rb - lt, 0, None), axis=2)
    area_a = np.prod(np.clip(a[:, 2:] - a[:, :2], 0, None), axis=1)
    area_b = np.prod(np.clip(b[:, 2:] - b[:, :2], 0, None), axis=1)
    union = area_a[:, None] + area_b[None, :] - inter
    return np.divide(inter, union, out=np.zeros_like(inter), where=union > 0)


def match(pred: Detections, truth: GroundTruth, iou_threshold: float = 0.5) -> np.ndarray:
    """Per prediction, whether it is a true positive: bool ``(N,)``.

    Predictions are taken by descending score; each claims the unclaimed ground-truth box of
    its class with the highest IoU, if that IoU reaches the threshold.
    """
    tp = np.zeros(len(pred), bool)
    if len(pred) == 0 or len(truth) == 0:
        return tp
    ious = iou_matrix(pred.boxes, truth.boxes)
    same = pred.classes[:, None] == truth.classes[None, :]
    ious = np.where(same, ious, -1.0)
    claimed = np.zeros(len(truth), bool)
    for k in np.argsort(-pred.scores, kind="stable"):
        candidates = np.where(claimed, -1.0, ious[k])
        best = int(np.argmax(candidates))
        if candidates[best] >= iou_threshold:
            tp[k] = True
            claimed[best] = True
    return tp


def average_precision(scores: np.ndarray, tp: np.ndarray, n_truth: int) -> float:
    """AP from the scores and true-positive flags of every prediction of one class.

    Returns NaN when there is no ground truth of the class (it is left out of the mean).
    """
    if n_truth == 0:
        return float("nan")
    if len(scores) == 0:
        return 0.0
    order = np.argsort(-np.asarray(scores), kind="stable")
    hits = np.asarray(tp, bool)[order]
    cum_tp = np.cumsum(hits)
    precision = cum_tp / np.arange(1, len(hits) + 1)
    recall = cum_tp / n_truth
    # Precision envelope, then the area under the step function of recall.
    envelope = np.maximum.accumulate(precision[::-1])[::-1]
    recall_prev = np.concatenate([[0.0], recall[:-1]])
    return float(np.sum((recall - recall_prev) * envelope))


@dataclass(frozen=True)
class DetectionMetrics:
    """``map50``: mean AP50 over the classes with ground truth; ``ap50``: float64 ``(C,)``
    (NaN where a class has no ground truth); ``n_truth``: int64 ``(C,)``."""

    map50: float
    ap50: np.ndarray
    n_truth: np.ndarray


def _check(predictions: Sequence[Detections], truths: Sequence[GroundTruth]) -> None:
    if len(predictions) != len(truths):
        raise InputError(f"evaluation: {len(predictions)} predictions for {len(truths)} frames")


def evaluate(predictions: Sequence[Detections], truths: Sequence[GroundTruth], n_classes: int,
             iou_threshold: float = 0.5) -> DetectionMetrics:
    """mAP50 and per-class AP50 of predictions against ground truth, frame by frame."""
    _check(predictions, truths)
    scores: list[list[np.ndarray]] = [[] for _ in range(n_classes)]
    hits: list[list[np.ndarray]] = [[] for _ in range(n_classes)]
    n_truth = np.zeros(n_classes, np.int64)
    for pred, truth in zip(predictions, truths, strict=True):
        if len(truth) and (truth.classes.min() < 0 or truth.classes.max() >= n_classes):
            raise InputError(f"evaluation: a ground-truth class is outside 0..{n_classes - 1}")
        n_truth += np.bincount(truth.classes, minlength=n_classes)[:n_classes]
        tp = match(pred, truth, iou_threshold)
        for c in np.unique(pred.classes):
            if 0 <= c < n_classes:
                sel = pred.classes == c
                scores[c].append(pred.scores[sel])
                hits[c].append(tp[sel])
    ap = np.array([average_precision(np.concatenate(scores[c]) if scores[c] else np.zeros(0),
                                     np.concatenate(hits[c]) if hits[c] else np.zeros(0, bool),
                                     int(n_truth[c])) for c in range(n_classes)])
    present = n_truth > 0
    return DetectionMetrics(float(np.mean(ap[present])) if present.any() else float("nan"),
                            ap, n_truth)


def f1_score(predictions: Sequence[Detections], truths: Sequence[GroundTruth],
             iou_threshold: float = 0.5) -> float:
    """F1 of the predictions (at their own confidence threshold) over a set of frames.

    Frames with neither predictions nor objects are perfect (F1 = 1 when the whole set is).
    """
    _check(predictions, truths)
    tp = fp = n_truth = 0
    for pred, truth in zip(predictions, truths, strict=True):
        hits = match(pred, truth, iou_threshold)
        tp += int(hits.sum())
        fp += int((~hits).sum())
        n_truth += len(truth)
    if tp + fp == 0 and n_truth == 0:
        return 1.0
    precision = tp / (tp + fp) if tp + fp else 0.0
    recall = tp / n_truth if n_truth else 0.0
    return 0.0 if precision + recall == 0 else 2 * precision * recall / (precision + recall)


def class_entropy(classes: np.ndarray) -> float:
    """Entropy in bits of the class distribution of a set of labelled objects (Table I)."""
    classes = np.asarray(classes, np.int64).reshape(-1)
    if len(classes) == 0:
        return 0.0
    p = np.bincount(classes - classes.min()).astype(float)
    p = p[p > 0] / len(classes)
    return float(-(p * np.log2(p)).sum())


def annotated_split(ap50: np.ndarray, annotated: Iterable[int]) -> tuple[list[int], list[int]]:
    """The held-out set's classes (those with a finite AP50 in the float ``(C,)`` vector
    ``ap50``; NaN marks a class absent from the set) split into those some annotation shows
    (ids in ``annotated``) and the others, each ascending. Retrained from its initial weights,
    a detector gains on the first group and forgets the second."""
    ap50 = np.asarray(ap50, np.float64).reshape(-1)
    shown = {int(c) for c in annotated}
    present = np.flatnonzero(np.isfinite(ap50)).tolist()
    return [c for c in present if c in shown], [c for c in present if c not in shown]
