"""The YOLO dataset writer: frames and labels as ultralytics reads them."""

from __future__ import annotations

import json
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from eal.envs.protocol import GroundTruth
from eal.errors import InputError

__all__ = ["PretrainingSet", "dataset_class_counts", "write_yolo_dataset"]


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


def dataset_class_counts(data_yaml: Path, classes: int) -> np.ndarray:
    """How many boxes of each class the labels of a YOLO dataset eal wrote hold
    (``labels/*.txt`` beside its ``data.yaml``): int64 ``(classes,)``.

    Raises:
        InputError: no labels folder, or a label line that is not a class in range.
    """
    folder = Path(data_yaml).parent / "labels"
    if not folder.is_dir():
        raise InputError(f"dataset: {str(data_yaml)!r} has no labels folder beside it")
    counts = np.zeros(int(classes), np.int64)
    for label in sorted(folder.glob("*.txt")):
        if label.is_symlink():
            continue
        for n, line in enumerate(label.read_text().splitlines(), start=1):
            if not line.strip():
                continue
            token = line.split()[0]
            if not token.isdigit() or int(token) >= classes:
                raise InputError(f"dataset: {str(label)!r} line {n}: {token!r} is not a class "
                                 f"in 0-{classes - 1}")
            counts[int(token)] += 1
    return counts
