"""Labelled frames into a replay dataset: a COCO file or a Label Studio JSON export read as
the dataset's held-out or pretraining set, and ``eal label`` (frames chosen for a person to
label in Label Studio, optionally pre-labelled by OWLv2, and the corrected file read back).

Label files are untrusted: images are looked up inside the label file's own folder only,
class names are matched exactly (after ``class_map``) and every unknown name is listed.
"""

from __future__ import annotations

import hashlib
import json
import math
import shutil
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from eal.errors import InputError
from eal.files import read_json, write_json

__all__ = ["LabelledImage", "copy_labelled_set", "export_for_labelling", "import_labelling",
           "label_names", "read_label_file"]


@dataclass(frozen=True)
class LabelledImage:
    """One labelled image of a label file: its path (inside the file's folder), its size
    ``(W, H)`` when the file says it, and ``(class name, [x0, y0, x1, y1] pixels)`` boxes."""

    path: Path
    size: tuple[int, int] | None
    boxes: tuple[tuple[str, tuple[float, float, float, float]], ...]


def _inside(folder: Path, ref: object, where: str) -> Path:
    """The image a label file names, found inside ``folder`` (its own path, its name, or the
    name Label Studio's upload prefix ``<hash>-`` hides)."""
    if not isinstance(ref, str) or not ref:
        raise InputError(f"labels: {where}: expected an image path, got {ref!r}")
    root = folder.resolve()
    name = ref.split("?d=")[-1].replace("\\", "/")
    base = name.rsplit("/", 1)[-1]
    candidates = [name.lstrip("/"), base, f"images/{base}"]
    if "-" in base:
        candidates += [base.split("-", 1)[1], f"images/{base.split('-', 1)[1]}"]
    for rel in candidates:
        path = (folder / rel).resolve()
        if path.is_relative_to(root) and path.is_file():
            return path
    raise InputError(f"labels: {where}: image {ref!r} is not in {str(folder)!r}")


def read_label_file(path: Path, class_map: dict[str, str] | None = None
                    ) -> list[LabelledImage]:
    """The labelled images of a COCO file (``images``, ``annotations`` with ``bbox = [x, y,
    w, h]``, ``categories``) or a Label Studio JSON export (a list of tasks; the last
    annotation not cancelled counts; boxes in percent of the image).

    Raises:
        InputError: the file is neither, or is malformed (naming where).
    """
    path = Path(path)
    try:
        data = read_json(path)
    except (OSError, ValueError) as err:
        raise InputError(f"labels: cannot read {str(path)!r}: {err}") from err
    rename = class_map or {}
    folder = path.parent
    out: list[LabelledImage] = []
    try:
        if isinstance(data, dict) and "images" in data and "annotations" in data:
            names = {c["id"]: c["name"] for c in data.get("categories", [])}
            per_image: dict[object, list] = {img["id"]: [] for img in data["images"]}
            for a in data["annotations"]:
                if a.get("image_id") not in per_image:
                    raise InputError(f"labels: {str(path)!r}: annotation {a.get('id')} names "
                                     f"image {a.get('image_id')!r}, which the file lacks")
                x, y, w, h = (float(v) for v in a["bbox"])
                name = names.get(a.get("category_id"), f"category {a.get('category_id')}")
                per_image[a["image_id"]].append((rename.get(name, name), (x, y, x + w, y + h)))
            for img in data["images"]:
                size = (int(img["width"]), int(img["height"])) if "width" in img else None
                out.append(LabelledImage(_inside(folder, img["file_name"], f"image {img['id']}"),
                                         size, tuple(per_image[img["id"]])))
        elif isinstance(data, list):
            for k, task in enumerate(data):
                done = [a for a in task.get("annotations", []) if not a.get("was_cancelled")]
                ref = task.get("data", {}).get("image")
                image = _inside(folder, ref, f"task {task.get('id', k)}")
                boxes, size = [], None
                for r in (done[-1].get("result", []) if done else []):
                    if r.get("type") != "rectanglelabels":
                        continue
                    w, h = int(r["original_width"]), int(r["original_height"])
                    size, v = (w, h), r["value"]
                    x0, y0 = float(v["x"]) * w / 100, float(v["y"]) * h / 100
                    name = (v.get("rectanglelabels") or [None])[0]
                    boxes.append((rename.get(name, name), (x0, y0, x0 + float(v["width"]) * w
                                                           / 100, y0 + float(v["height"]) * h
                                                           / 100)))
                if done:
                    out.append(LabelledImage(image, size, tuple(boxes)))
        else:
            raise InputError(f"labels: {str(path)!r} is neither a COCO file nor a Label Studio "
                             f"JSON export")
    except InputError:
        raise
    except (AttributeError, KeyError, TypeError, ValueError) as err:
        raise InputError(f"labels: {str(path)!r} is malformed ({type(err).__name__}: {err}); "
                         f"expected a COCO file or a Label Studio JSON export") from err
    return out


def label_names(path: Path, class_map: dict[str, str] | None = None) -> list[str]:
    """The class names of a label file, in order: a COCO file's categories first, then the
    names its boxes use."""
    data = read_json(Path(path)) if Path(path).is_file() else None
    names: list[str] = []
    rename = class_map or {}
    if isinstance(data, dict) and isinstance(data.get("categories"), list):
        names += [rename.get(c.get("name"), c.get("name")) for c in data["categories"]
                  if isinstance(c, dict) and isinstance(c.get("name"), str)]
    for image in read_label_file(Path(path), class_map):
        names += [n for n, _ in image.boxes if isinstance(n, str)]
    return list(dict.fromkeys(names))


def _checked(images: list[LabelledImage], names: Sequence[str], path: Path,
             what: str = "labels") -> None:
    """Every class name the images' boxes use that ``names`` lacks, listed in one error."""
    unknown = sorted({str(n) for im in images for n, _ in im.boxes if n not in names})
    if unknown:
        raise InputError(f"{what}: {str(path)!r} names class(es) the dataset does not know: "
                         f"{unknown}; the dataset's classes are {list(names)} (rename with "
                         f"--class-map OLD=NEW)")


def _label_json(image: LabelledImage, size: tuple[int, int], where: str) -> list[dict]:
    w, h = size
    out = []
    for name, box in image.boxes:
        x0, y0, x1, y1 = (min(max(v, 0.0), lim) for v, lim in zip(box, (w, h, w, h),
                                                                   strict=True))
        if not all(math.isfinite(v) for v in box) or x1 <= x0 or y1 <= y0:
            raise InputError(f"labels: {where}: box {list(box)} of {name!r} is empty, "
                             f"outside the {w}x{h} image or not finite")
        out.append({"class": name, "box": [round(v, 2) for v in (x0, y0, x1, y1)]})
    return out


def copy_labelled_set(path: Path, root: Path, subdir: str, names: Sequence[str],
                      class_map: dict[str, str] | None, what: str) -> dict:
    """Copies a label file's images into ``root/subdir`` and returns the dataset's labelled
    set (``{"frames": [...], "labels": [...]}``) for ``heldout.json`` or ``pretrain.json``."""
    from eal.envs.replay.dataset import image_size

    images = read_label_file(Path(path), class_map)
    if not images:
        raise InputError(f"labels: {str(path)!r} holds no labelled images for the {what} set")
    _checked(images, names, Path(path))
    frames, labels = [], []
    (root / subdir).mkdir(parents=True, exist_ok=True)
    for k, image in enumerate(images):
        size = image_size(image.path)
        if size is None:
            raise InputError(f"labels: {str(image.path)!r} is not a PNG or JPEG image")
        rel = f"{subdir}/{k:04d}{image.path.suffix.lower()}"
        shutil.copyfile(image.path, root / rel)
        frames.append(rel)
        labels.append(_label_json(image, size, f"{image.path.name}"))
    return {"frames": frames, "labels": labels}


def export_for_labelling(dataset: str | Path, out: str | Path, *, count: int = 200,
                         seed: int = 0, trajectories: Sequence[int] | None = None,
                         owl_weights: str | Path | None = None) -> Path:
    """``eal label DIR --export OUT``: ``count`` frames spread over the chosen trajectories
    (every ``n``-th frame from a seeded offset), written for Label Studio (``tasks.json``,
    ``label_config.xml``, ``coco.json``, ``images/``; OWLv2 pre-labels when its weights are
    given, else empty) with ``selection.json`` naming each frame's dataset path.

    Returns:
        The folder. Correct the labels, save the export as ``OUT/corrected.json``, then run
        :func:`import_labelling`.
    """
    from eal.envs.protocol import GroundTruth
    from eal.envs.replay.validation import load_replay
    from eal.oracle import OwlOracle
    from eal.review import export_review

    data = load_replay(dataset, require_heldout=False)
    out = Path(out)
    if out.exists() and any(out.iterdir()):
        raise InputError(f"label: {str(out)!r} exists and is not empty")
    chosen = list(range(len(data.trajectories))) if trajectories is None else list(trajectories)
    bad = [t for t in chosen if not 0 <= t < len(data.trajectories)]
    if bad or not chosen:
        raise InputError(f"label: trajectories {bad or chosen} are not among the dataset's "
                         f"0..{len(data.trajectories) - 1}")
    pool = [(t, k) for t in chosen for k in range(len(data.trajectories[t]))]
    if isinstance(count, bool) or not isinstance(count, int) or count < 1:
        raise InputError(f"label: count must be a positive integer, got {count!r}")
    if count > len(pool):
        raise InputError(f"label: {count} frames asked, the chosen trajectories hold "
                         f"{len(pool)}")
    stride = len(pool) / count
    offset = float(np.random.default_rng(seed).random()) * stride
    picks = [pool[min(int(offset + i * stride), len(pool) - 1)] for i in range(count)]
    paths = [data.trajectories[t].frames[k] for t, k in picks]
    images = [data.read_frame(p) for p in paths]
    if owl_weights is not None:
        proposals = OwlOracle(owl_weights, data.class_names)(images)
    else:
        proposals = [GroundTruth(np.zeros((0, 4), np.float32), np.zeros(0, np.int64))
                     for _ in images]
    export_review(out, list(range(count)), images, proposals, data.class_names)
    root = data.root.resolve()
    write_json(out / "selection.json", {
        "dataset": str(root), "frames": [Path(p).resolve().relative_to(root).as_posix()
                                         for p in paths],
        "trajectories": [data.trajectories[t].name for t, _ in picks]})
    return out


def import_labelling(dataset: str | Path, batch: str | Path, *, labels: str | Path | None = None,
                     as_set: str = "heldout",
                     class_map: dict[str, str] | None = None) -> dict:
    """``eal label DIR --import BATCH --as heldout|pretrain``: the corrected labels of an
    :func:`export_for_labelling` batch (``BATCH/corrected.json`` unless ``labels`` names the
    file) written as the dataset's held-out or pretraining set. The trajectories those
    frames come from are set aside (``dataset.json``: ``set_aside``), so that no frame a run
    evaluates on, or pretrained on, is also a frame it may select.

    Returns:
        The new ``dataset.json`` table.
    """
    from eal.envs.replay.validation import load_replay
    from eal.review import import_review

    if as_set not in ("heldout", "pretrain"):
        raise InputError(f"label: --as must be heldout or pretrain, got {as_set!r}")
    data = load_replay(dataset, require_heldout=False)
    batch = Path(batch)
    labels = Path(labels) if labels is not None else batch / "corrected.json"
    try:
        selection = read_json(batch / "selection.json")
        frames = [str(f) for f in selection["frames"]]
        names = [str(t) for t in selection["trajectories"]]
    except (OSError, ValueError, KeyError, TypeError) as err:
        raise InputError(f"label: {str(batch)!r} is not an `eal label --export` folder "
                         f"(selection.json: {err})") from err
    if labels.is_file():
        _checked(read_label_file(labels, class_map), data.class_names, labels, "label")
    size = (data.camera.width, data.camera.height)
    corrected = import_review(labels, list(range(len(frames))), data.class_names,
                              [size] * len(frames), class_map)
    root = data.root
    for rel in frames:
        if not (root / rel).resolve().is_relative_to(root.resolve()) \
                or not (root / rel).is_file():
            raise InputError(f"label: selection.json names {rel!r}, not a frame of "
                             f"{str(root)!r}")
    labelled = {"frames": frames, "labels": [
        [{"class": data.class_names[int(c)], "box": [round(float(v), 2) for v in b]}
         for b, c in zip(gt.boxes, gt.classes, strict=True)] for gt in corrected]}
    meta = read_json(root / "dataset.json")
    aside = set(names)
    keep = [r for r in meta["trajectories"] if Path(r).stem not in aside]
    if not keep:
        raise InputError("label: the labelled frames come from every trajectory; setting "
                         "them aside would leave none to replay (export from some with "
                         "--trajectories)")
    meta.setdefault("set_aside", {})[as_set] = sorted(
        r for r in meta["trajectories"] if Path(r).stem in aside)
    meta["trajectories"] = keep
    # The set is written under a name of its own first and dataset.json (atomically) names
    # it after: an interruption between the two leaves the dataset as it was, never a new
    # labelled set beside trajectories not yet set aside for it.
    previous = meta.get(as_set)
    digest = hashlib.sha256(json.dumps(labelled, sort_keys=True).encode()).hexdigest()[:12]
    meta[as_set] = f"{as_set}-{digest}.json"
    write_json(root / meta[as_set], labelled)
    write_json(root / "dataset.json", meta)
    if isinstance(previous, str) and previous != meta[as_set]:
        old = root / previous
        if old.is_file() and not old.is_symlink() and old.parent.resolve() == root.resolve():
            old.unlink()
    load_replay(root, require_heldout=as_set == "heldout")
    return meta
