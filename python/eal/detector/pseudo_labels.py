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
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from eal.detections import Detections
from eal.detector.dataset import dataset_images, write_image_listing, write_yolo_dataset
from eal.envs.protocol import GroundTruth
from eal.errors import InputError

__all__ = ["confident_boxes", "pseudo_label_frames", "write_pseudo_label_dataset"]


def confident_boxes(prediction: Detections, conf: float) -> GroundTruth:
    """The boxes of ``prediction`` whose confidence is at least ``conf``, as labels."""
    keep = np.asarray(prediction.scores) >= conf
    return GroundTruth(np.asarray(prediction.boxes, np.float32)[keep].reshape(-1, 4),
                       np.asarray(prediction.classes, np.int64)[keep])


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
