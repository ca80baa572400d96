"""Pseudo-labels of the initial detector on the new house's unannotated frames.

A retrain on a round's annotations forgets the held-out classes no annotated frame shows:
nothing in its training set says they exist. The robot has seen more of the house than it
had annotated, and the initial detector still knows those classes. With
``retrain_pseudo_labels`` the retrain also trains on some of the buffer's unannotated frames
labelled by the initial detector (every box it gives at ``retrain_pseudo_label_conf`` or
more, all classes: a frame labelled with some classes only would teach "no object here" of
the others), chosen among the frames where it sees a class the annotations miss, so that
those classes stay in the training set with the house's own appearance. The frames are a
sample seeded by the detector's seed and the number of annotated frames, as rehearsal's.

Many of those boxes are its confident mistakes of classes the house has none of. With
``retrain_pseudo_label_missed = "distill"`` the frames keep only its boxes of the classes
the annotations show; the missed ones stay absent from the training set, so the absent-class
distillation gives them the initial detector's probabilities as targets on these frames too
(rather than the "no object here" a frame labelled with some classes only would teach).

The same predictions tell which of the classes the annotations miss the house has at all
(:func:`classes_found`): ``retrain_distill_min_frames`` distils only those. A retrain makes
them once (:class:`InitialPredictions`), for both.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from eal.detections import Detections
from eal.detector.dataset import (
    absent_classes,
    dataset_images,
    extra_frame_count,
    write_image_listing,
    write_yolo_dataset,
)
from eal.envs.protocol import GroundTruth
from eal.errors import EalError, InputError

__all__ = [
    "InitialPredictions",
    "classes_found",
    "classes_on_frames",
    "confident_boxes",
    "labels_without",
    "predict_with",
    "pseudo_label_frames",
    "with_pseudo_labels",
    "write_pseudo_label_dataset",
]


def confident_boxes(prediction: Detections, conf: float) -> GroundTruth:
    """The boxes of ``prediction`` whose confidence is at least ``conf``, as labels."""
    # Detections holds float32 (N, 4) boxes and int64 classes, and the mask keeps both.
    kept = _at_least(prediction, conf)
    return GroundTruth(kept.boxes, kept.classes)


def labels_without(labels: GroundTruth, classes: Sequence[int]) -> GroundTruth:
    """``labels`` less the boxes of ``classes`` (class indices)."""
    keep = ~np.isin(labels.classes, np.asarray(list(classes), np.int64))
    return GroundTruth(labels.boxes[keep], labels.classes[keep])


def pseudo_label_frames(predictions: Sequence[Detections], missed: Sequence[int], count: int,
                        conf: float, seed: int) -> list[int]:
    """Which frames to pseudo-label: ``count`` of those whose ``predictions`` hold a box of a
    ``missed`` class at confidence ``conf`` or more, a sample seeded by ``seed`` (all of them
    when fewer), in increasing order.

    Args:
        predictions: the initial detector's predictions, one per unannotated frame.
        missed: class indices no annotated frame shows.
        count: how many frames at most (>= 0).
        conf: the confidence a box needs, in ``(0, 1)``.
        seed: seeds the sample (an int, or a sequence of ints as numpy takes it).

    Raises:
        InputError: ``count`` negative or ``conf`` outside ``(0, 1)``.
    """
    if count < 0:
        raise InputError(f"pseudo-labels: count must be >= 0, got {count}")
    if not 0.0 < conf < 1.0:
        raise InputError(f"pseudo-labels: confidence must be in (0, 1), got {conf}")
    wanted = np.asarray(sorted(set(int(c) for c in missed)), np.int64)
    eligible = [k for k, p in enumerate(predictions)
                if np.isin(confident_boxes(p, conf).classes, wanted).any()]
    if len(eligible) <= count:
        return eligible
    rng = np.random.default_rng(seed)
    return sorted(int(eligible[i]) for i in rng.choice(len(eligible), size=count, replace=False))


def write_pseudo_label_dataset(out: Path, training: Path, frames: Sequence[np.ndarray],
                               labels: Sequence[GroundTruth],
                               class_names: Sequence[str]) -> Path:
    """A ``data.yaml`` in ``out`` training on every image of the ``training`` dataset and on
    ``frames`` with their pseudo-``labels`` (written as a YOLO dataset in ``out/frames``).

    Args:
        training: the retrain's ``data.yaml`` so far (the annotations, with any rehearsal).
        frames: uint8 ``(H, W, 3)`` RGB frames; ``labels``: one per frame, in its pixels.
    """
    out = Path(out)
    written = write_yolo_dataset(out / "frames", frames, labels, class_names,
                                 names=[f"pseudo{k:05d}" for k in range(len(frames))])
    images = [*dataset_images(training), *dataset_images(written)]
    return write_image_listing(out, images, class_names)


class InitialPredictions:
    """The initial detector's predictions on a retrain's unannotated frames, made once, the
    first time a use asks, at ``lowest_conf`` (the lowest confidence any use will ask), and
    given to each use at its own confidence: pseudo-labels (:func:`with_pseudo_labels`) and
    :func:`classes_found` both read them, and a pass over the buffer costs about an epoch of
    a 40-frame retrain. The boxes at or above a confidence are the same whether NMS ran at
    it or at a lower one (a box suppresses only boxes of lower confidence) unless a frame
    reaches NMS's cap of boxes.

    Args:
        detector: the :class:`eal.detector.Detector` being retrained (left as it is).
        initial: its initial weights, read (:func:`eal.detector.weights.read_weights`).
        frames: uint8 ``(H, W, 3)`` RGB frames of the house no annotation labels.
        lowest_conf: the confidence the predictions are made at, in ``[0, 1)``.
    """

    def __init__(self, detector, initial, frames: Sequence[np.ndarray],
                 lowest_conf: float) -> None:
        self.detector, self.initial, self.frames = detector, initial, frames
        self.lowest_conf = float(lowest_conf)
        self._made: list[Detections] | None = None

    def at(self, conf: float) -> list[Detections]:
        """The predictions, one per frame, with the boxes of confidence ``conf`` or more."""
        if conf < self.lowest_conf:
            raise EalError(f"initial predictions: made at confidence {self.lowest_conf}, "
                           f"asked at {conf}")
        if self._made is None:
            self._made = predict_with(self.detector, self.initial, self.frames,
                                      self.lowest_conf)
        if conf == self.lowest_conf:
            return self._made
        return [_at_least(p, conf) for p in self._made]


def _at_least(prediction: Detections, conf: float) -> Detections:
    """The boxes of ``prediction`` (and their probability rows) of confidence ``conf`` or more."""
    keep = np.asarray(prediction.scores) >= conf
    probs = None if prediction.probs is None else prediction.probs[keep]
    return Detections(prediction.boxes[keep], prediction.classes[keep],
                      prediction.scores[keep], probs)


def with_pseudo_labels(detector, data_yaml: Path, annotations: Path,
                       unlabelled: Sequence[np.ndarray], tag: str,
                       predictions: InitialPredictions) -> Path:
    """The retrain's training set ``data_yaml`` with some of ``unlabelled`` labelled by the
    initial detector: up to ``retrain_pseudo_labels`` per annotated frame of
    ``annotations``, among the frames where it sees a class those miss
    (:func:`pseudo_label_frames`, seeded by the detector's seed and the number of annotated
    frames), written under the detector's work folder; with
    ``retrain_pseudo_label_missed = "distill"`` without its boxes of those classes.

    Args:
        detector: the :class:`eal.detector.Detector` being retrained (its configuration,
            classes, work folder and progress).
        predictions: the initial detector's on ``unlabelled``, asked at
            ``retrain_pseudo_label_conf`` only when a frame is wanted and a class missed.

    Returns:
        The new ``data.yaml``.
    """
    cfg = detector.config
    conf = cfg.retrain_pseudo_label_conf
    annotated = len(dataset_images(annotations))
    count = extra_frame_count(cfg.retrain_pseudo_labels, annotated, len(unlabelled))
    missed = absent_classes(annotations, len(detector.class_names))
    boxes = predictions.at(conf) if count and missed else []
    chosen = pseudo_label_frames(boxes, missed, count, conf,
                                 seed=[cfg.seed, annotated, 0x95E0D0])
    labels = [confident_boxes(boxes[k], conf) for k in chosen]
    if cfg.retrain_pseudo_label_missed == "distill":
        labels = [labels_without(lb, missed) for lb in labels]
    # No frame qualifies: the training set stays the one given (no empty dataset written).
    data = write_pseudo_label_dataset(
        detector.workdir / "pseudo-labels" / tag, data_yaml, [unlabelled[k] for k in chosen],
        labels, detector.class_names) if chosen else data_yaml
    if detector.progress is not None:
        detector.progress(f"  {tag}: pseudo-labels of the initial detector on {len(chosen)} "
                          f"of {len(unlabelled)} unannotated frames ({len(missed)} classes "
                          f"no annotation shows)")
    return data


def classes_on_frames(predictions: Sequence[Detections], classes: Sequence[int],
                      min_frames: int) -> list[int]:
    """The ``classes`` that at least ``min_frames`` of ``predictions`` hold a box of (a frame
    counts once however many boxes of the class it has), in increasing order.

    Args:
        predictions: one per frame (their boxes already at the wanted confidence).
        classes: class indices to look for.
        min_frames: how many frames a class needs, >= 1.

    Raises:
        InputError: ``min_frames`` below 1.
    """
    if min_frames < 1:
        raise InputError(f"classes on frames: min_frames must be >= 1, got {min_frames}")
    wanted = sorted(set(int(c) for c in classes))
    frames = dict.fromkeys(wanted, 0)
    for p in predictions:
        for c in set(np.asarray(p.classes, np.int64).tolist()) & frames.keys():
            frames[c] += 1
    return [c for c in wanted if frames[c] >= min_frames]


def classes_found(predictions: InitialPredictions, classes: Sequence[int],
                  min_frames: int) -> list[int]:
    """Which of ``classes`` the initial detector finds in the house: those it predicts, at
    the detector's confidence ``conf``, on at least ``min_frames`` of the unannotated frames
    of ``predictions`` (:func:`classes_on_frames`); none when there are no frames."""
    if not len(predictions.frames) or not len(classes):
        return []
    return classes_on_frames(predictions.at(predictions.detector.config.conf), classes,
                             min_frames)


def predict_with(detector, weights, frames: Sequence[np.ndarray],
                 conf: float) -> list[Detections]:
    """``detector.predict`` of ``frames`` at ``conf`` by the network of ``weights`` (read
    weights, e.g. the initial ones) instead of its current model, which is left as it is."""
    from eal.detector.config import torch_device
    from eal.detector.ultralytics_glue import inference_network
    from eal.detector.weights import load_network

    net = inference_network(load_network(weights, detector.class_names)
                            .to(torch_device(detector.config.device)).eval())

    def forward(x):
        raw = net(x)
        return raw[0] if isinstance(raw, list | tuple) else raw

    return detector.predict(frames, conf=conf, forward=forward)
