"""The YOLO dataset writer: frames and labels as ultralytics reads them."""

from __future__ import annotations

import json
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from eal.envs.protocol import GroundTruth
from eal.errors import InputError

__all__ = [
    "IMAGE_SUFFIXES",
    "PretrainingSet",
    "absent_classes",
    "dataset_class_counts",
    "dataset_class_tally",
    "dataset_images",
    "extra_frame_count",
    "label_file",
    "write_image_listing",
    "write_yolo_dataset",
]


@dataclass(frozen=True)
class PretrainingSet:
    """A detector's pretraining set as :meth:`eal.Detector.pretrain` takes it.

    Attributes:
        key: names the data (part of the cached detector's key): another key is another
            detector, never stale weights.
        write: writes the set as a YOLO dataset into the given folder and returns its
            ``data.yaml``; called only when a training needs it (and by rehearsal).
    """

    key: str
    write: Callable[[Path], Path]

    def __call__(self, root: Path) -> Path:
        return self.write(root)


def write_yolo_dataset(root: Path, frames: Sequence[np.ndarray], truths: Sequence[GroundTruth],
                       class_names: Sequence[str], names: Sequence[str] | None = None) -> Path:
    """Writes frames and labels as a YOLO dataset (``images/``, ``labels/``, ``data.yaml``).

    Returns the path of ``data.yaml``. Existing files of the same names are replaced.
    """
    import cv2

    if len(frames) != len(truths):
        raise InputError(f"dataset: {len(frames)} frames for {len(truths)} label sets")
    images, labels = root / "images", root / "labels"
    images.mkdir(parents=True, exist_ok=True)
    labels.mkdir(parents=True, exist_ok=True)
    names = [f"{k:06d}" for k in range(len(frames))] if names is None else list(names)
    for name, rgb, truth in zip(names, frames, truths, strict=True):
        h, w = rgb.shape[:2]
        cv2.imwrite(str(images / f"{name}.png"), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
        lines = []
        for (x0, y0, x1, y1), c in zip(truth.boxes, truth.classes, strict=True):
            lines.append(f"{int(c)} {(x0 + x1) / 2 / w:.6f} {(y0 + y1) / 2 / h:.6f} "
                         f"{(x1 - x0) / w:.6f} {(y1 - y0) / h:.6f}")
        (labels / f"{name}.txt").write_text("\n".join(lines) + ("\n" if lines else ""))
    data = root / "data.yaml"
    entries = "".join(f"  {k}: {json.dumps(n)}\n" for k, n in enumerate(class_names))
    # The path as a JSON string, which YAML reads as a double-quoted scalar: a '#', ':' or
    # quote in a folder name must not end or change it.
    data.write_text(f"path: {json.dumps(str(root.resolve()))}\ntrain: images\nval: images\n"
                    f"names:\n{entries}")
    return data


IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg")
"""The image files a YOLO dataset eal wrote can hold."""


def dataset_images(data_yaml: Path) -> list[Path]:
    """The training images of a YOLO dataset eal wrote: the files of ``images/`` beside its
    ``data.yaml`` in name order (:func:`write_yolo_dataset`), or the images its ``train.txt``
    lists, in its order (:func:`write_image_listing`). Links are not followed.

    Raises:
        InputError: neither an images folder nor a listing beside ``data_yaml``.
    """
    root = Path(data_yaml).parent
    folder, listing = root / "images", root / "train.txt"
    if folder.is_dir():
        return sorted(p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES
                      and not p.is_symlink())
    if listing.is_file() and not listing.is_symlink():
        return [Path(line.strip()) for line in listing.read_text().splitlines()
                if line.strip()]
    raise InputError(f"dataset: {str(data_yaml)!r} has neither an images folder nor a "
                     "train.txt beside it")


def extra_frame_count(ratio: float, annotated: int, available: int) -> int:
    """How many frames besides the annotations (rehearsal's pretraining frames, pseudo-labelled
    views) a retrain on ``annotated`` frames mixes in: ``ratio`` per annotated frame, rounded,
    at most ``available``."""
    return int(min(available, round(float(ratio) * int(annotated))))


def label_file(image: Path) -> Path:
    """An image's label file, as ultralytics finds it: ``images/x.png`` ->
    ``labels/x.txt``."""
    image = Path(image)
    return image.parent.parent / "labels" / f"{image.stem}.txt"


def write_image_listing(out: Path, images: Sequence[Path], class_names: Sequence[str]) -> Path:
    """A ``data.yaml`` in ``out`` whose training set is ``images`` (absolute paths in
    ``out/train.txt``; each image's labels where :func:`label_file` says): one training set
    made of several datasets' frames without copying them. Returns the ``data.yaml``."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "train.txt").write_text("".join(f"{Path(p).resolve()}\n" for p in images))
    entries = "".join(f"  {k}: {json.dumps(n)}\n" for k, n in enumerate(class_names))
    data = out / "data.yaml"
    data.write_text(f"path: {json.dumps(str(out.resolve()))}\ntrain: train.txt\n"
                    f"val: train.txt\nnames:\n{entries}")
    return data


def _label_files(data_yaml: Path) -> list[Path]:
    """The label files of a YOLO dataset eal wrote: ``labels/*.txt`` beside its
    ``data.yaml``, or, for a listing (:func:`write_image_listing`), each listed image's
    (:func:`label_file`; an image without one has no boxes). Links are not followed."""
    folder = Path(data_yaml).parent / "labels"
    if folder.is_dir():
        return [p for p in sorted(folder.glob("*.txt")) if not p.is_symlink()]
    labels = [label_file(image) for image in dataset_images(data_yaml)]
    return [p for p in labels if p.is_file() and not p.is_symlink()]


def _label_classes(label: Path, classes: int) -> list[int]:
    """The class of each box of one YOLO label file, in file order.

    Raises:
        InputError: a line whose first field is not a class in ``0..classes-1``.
    """
    out = []
    for n, line in enumerate(label.read_text().splitlines(), start=1):
        if not line.strip():
            continue
        token = line.split()[0]
        if not token.isdigit() or int(token) >= classes:
            raise InputError(f"dataset: {str(label)!r} line {n}: {token!r} is not a class "
                             f"in 0-{classes - 1}")
        out.append(int(token))
    return out


def dataset_class_tally(data_yaml: Path, classes: int) -> tuple[np.ndarray, np.ndarray]:
    """Both tallies of a YOLO dataset eal wrote, from one reading of its training labels (a
    ``labels/`` folder, or those of the images a ``train.txt`` lists): how many boxes of each
    class they hold, and on how many frames each class has a box (a frame counts once however
    many boxes of the class it holds). Two int64 arrays ``(classes,)``: ``(boxes, frames)``.

    Raises:
        InputError: a folder with neither labels nor a listing, or a label line that is not
            a class in range.
    """
    boxes = np.zeros(int(classes), np.int64)
    frames = np.zeros(int(classes), np.int64)
    for label in _label_files(data_yaml):
        found = _label_classes(label, classes)
        np.add.at(boxes, found, 1)
        frames[sorted(set(found))] += 1
    return boxes, frames


def dataset_class_counts(data_yaml: Path, classes: int) -> np.ndarray:
    """How many boxes of each class the training labels of a YOLO dataset eal wrote hold:
    int64 ``(classes,)``, the first of :func:`dataset_class_tally`.

    Raises:
        InputError: as :func:`dataset_class_tally`.
    """
    return dataset_class_tally(data_yaml, classes)[0]


def absent_classes(data_yaml: Path, classes: int) -> list[int]:
    """The classes (indices in ``0..classes-1``, increasing) that no training label of the
    dataset shows (:func:`dataset_class_counts`): those the adaptation's
    ``retrain_ignore_absent_classes``, ``retrain_distill_absent_classes`` and
    ``retrain_restore_absent_classes`` act on."""
    return np.flatnonzero(dataset_class_counts(data_yaml, classes) == 0).tolist()
