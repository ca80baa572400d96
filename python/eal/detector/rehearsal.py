"""Rehearsal: each retrain also sees a sample of the initial detector's own pretraining
frames, so that the classes the new house's annotations do not show stay in the training set.

The sample is drawn from the pretraining YOLO dataset (rendered once and cached, the one
pretraining itself uses: the suite's pretraining houses for ``house`` and ``thor``, the
dataset's ``pretrain.json`` split for ``replay``), seeded by the detector's seed and the
number of annotated frames: the same round of the same run draws the same frames, a resumed
run included. The retrain's data is a YOLO ``data.yaml`` whose ``train`` is a list of image
files (ultralytics finds each label by the ``images`` -> ``labels`` folder convention).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from eal.detector.dataset import dataset_images, extra_frame_count, write_image_listing

__all__ = ["with_rehearsal", "write_rehearsal_dataset"]


def write_rehearsal_dataset(out: Path, annotations: Path, pretraining: Path, ratio: float,
                            seed: int, class_names: Sequence[str]) -> tuple[Path, int]:
    """A ``data.yaml`` in ``out`` training on every image of the ``annotations`` dataset and a
    seeded sample of the ``pretraining`` one's (:func:`eal.detector.dataset.extra_frame_count`).

    Args:
        annotations, pretraining: ``data.yaml`` files of YOLO datasets eal wrote.
        seed: with the number of annotated frames, seeds the sample.

    Returns:
        The new ``data.yaml`` and the number of pretraining frames in it.
    """
    annotated = dataset_images(annotations)
    pool = dataset_images(pretraining)
    k = extra_frame_count(ratio, len(annotated), len(pool))
    rng = np.random.default_rng([int(seed), len(annotated), 0x4E4EA5])
    chosen = [pool[i] for i in sorted(rng.choice(len(pool), size=k, replace=False))] if k else []
    return write_image_listing(out, [*annotated, *chosen], class_names), k


def with_rehearsal(detector, data_yaml: Path, tag: str) -> Path:
    """The retrain's training set ``data_yaml`` with a seeded sample of the pretraining set
    (:meth:`eal.detector.Detector.pretraining_yaml`), ``retrain_rehearsal`` per annotated
    frame, written under the detector's work folder; the progress line says how many.

    Args:
        detector: the :class:`eal.detector.Detector` being retrained (its configuration,
            classes, work folder, progress and pretraining set).
    """
    data, k = write_rehearsal_dataset(detector.workdir / "rehearsal" / tag, data_yaml,
                                      detector.pretraining_yaml(),
                                      detector.config.retrain_rehearsal, detector.config.seed,
                                      detector.class_names)
    if detector.progress is not None:
        detector.progress(f"  {tag}: rehearsal adds {k} pretraining frames")
    return data
