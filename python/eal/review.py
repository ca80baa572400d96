"""A person's review of an oracle's proposals (paper §V): a batch exported for Label Studio
(tasks with pre-annotations, its labelling configuration) and as COCO, the corrected file
read back, what the person changed logged, and :class:`ReviewOracle`, which pauses the run
for each batch (:class:`ReviewPending`) and continues with the corrections."""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable, Sequence
from pathlib import Path
from xml.sax.saxutils import quoteattr

import numpy as np

from eal.envs.protocol import GroundTruth
from eal.errors import EalError, InputError
from eal.evaluation import iou_matrix
from eal.files import write_json

__all__ = ["ReviewOracle", "ReviewPending", "correction_log", "export_review", "import_review"]


class ReviewPending(EalError):
    """Proposals wait for a person's corrections; ``folder`` holds the exported batch."""

    def __init__(self, folder: Path, frames: int) -> None:
        self.folder = folder
        super().__init__(
            f"{frames} frame(s) await review in {folder}: import tasks.json into Label Studio "
            f"(labelling config: label_config.xml) or edit coco.json, save the corrected "
            f"annotations as {folder / 'corrected.json'} (a Label Studio JSON export or COCO), "
            f"then continue with `eal run --resume <run directory>`")


def export_review(folder: str | Path, frames: Sequence[int], images: Sequence[np.ndarray],
                  proposals: Sequence[GroundTruth], class_names: Sequence[str]) -> Path:
    """Writes a batch for a person to correct: ``images/``, ``tasks.json`` (Label Studio
    tasks, the proposals as pre-annotations), ``label_config.xml`` and ``coco.json``.

    Args:
        frames: the buffer's frame ids (task ids and COCO image ids).
        images: their uint8 RGB frames; proposals: their proposed labels.

    Returns:
        The folder.
    """
    import cv2

    folder = Path(folder)
    (folder / "images").mkdir(parents=True, exist_ok=True)
    if not (len(frames) == len(images) == len(proposals)):
        raise InputError(f"review: {len(frames)} frames, {len(images)} images, "
                         f"{len(proposals)} proposal sets")
    tasks, coco_images, coco_annotations = [], [], []
    for f, rgb, gt in zip(frames, images, proposals, strict=True):
        name = f"images/frame{int(f):06d}.png"
        cv2.imwrite(str(folder / name), cv2.cvtColor(np.asarray(rgb), cv2.COLOR_RGB2BGR))
        h, w = rgb.shape[:2]
        results = []
        for k, (box, c) in enumerate(zip(gt.boxes, gt.classes, strict=True)):
            x0, y0, x1, y1 = (float(v) for v in box)
            results.append({
                "id": f"f{int(f)}_{k}", "type": "rectanglelabels", "from_name": "label",
                "to_name": "image", "original_width": w, "original_height": h,
                "image_rotation": 0,
                "value": {"x": 100 * x0 / w, "y": 100 * y0 / h, "width": 100 * (x1 - x0) / w,
                          "height": 100 * (y1 - y0) / h, "rotation": 0,
                          "rectanglelabels": [class_names[int(c)]]}})
            coco_annotations.append({
                "id": len(coco_annotations) + 1, "image_id": int(f), "category_id": int(c),
                "bbox": [x0, y0, x1 - x0, y1 - y0], "area": (x1 - x0) * (y1 - y0),
                "iscrowd": 0})
        tasks.append({"id": int(f), "data": {"image": name, "frame": int(f)},
                      "predictions": [{"model_version": "owlv2", "result": results}]})
        coco_images.append({"id": int(f), "file_name": name, "width": w, "height": h})
    write_json(folder / "tasks.json", tasks)
    write_json(folder / "coco.json", {
        "images": coco_images, "annotations": coco_annotations,
        "categories": [{"id": k, "name": n} for k, n in enumerate(class_names)]})
    # Class names are data: escaped, a name like 'a"b<c' stays one label of valid XML.
    labels = "".join(f'    <Label value={quoteattr(str(n))}/>\n' for n in class_names)
    (folder / "label_config.xml").write_text(
        '<View>\n  <Image name="image" value="$image"/>\n'
        f'  <RectangleLabels name="label" toName="image">\n{labels}  </RectangleLabels>\n'
        '</View>\n')
    return folder


def import_review(path: str | Path, frames: Sequence[int], class_names: Sequence[str],
                  sizes: Sequence[tuple[int, int]],
                  class_map: dict[str, str] | None = None) -> list[GroundTruth]:
    """The corrected labels of ``frames`` from a Label Studio JSON export (a list of tasks
    with ``annotations``; the last one not cancelled counts) or a COCO file (boxes
    ``[x, y, w, h]``; categories matched by name, after ``class_map`` renames them).
    ``sizes`` are the frames' ``(W, H)``.

    Raises :class:`eal.InputError` naming a frame without corrections, an unknown class or a
    malformed box.
    """
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError) as err:
        raise InputError(f"review: cannot read {str(path)!r}: {err}") from err
    index = {n: k for k, n in enumerate(class_names)}
    boxes: dict[int, list[list[float]]] = {int(f): [] for f in frames}
    classes: dict[int, list[int]] = {int(f): [] for f in frames}
    size_of = {int(f): s for f, s in zip(frames, sizes, strict=True)}
    seen: set[int] = set()

    rename = class_map or {}

    def add(frame: int, box: list[float], name: object, where: str) -> None:
        if isinstance(name, str):
            name = rename.get(name, name)
        if name not in index:
            raise InputError(f"review: {where}: unknown class {name!r}")
        w, h = size_of[frame]
        x0, y0, x1, y1 = (min(max(v, 0.0), lim) for v, lim in zip(box, (w, h, w, h),
                                                                    strict=True))
        if not (np.all(np.isfinite(box)) and x1 > x0 and y1 > y0):
            raise InputError(f"review: {where}: box {box} is empty or not finite")
        boxes[frame].append([x0, y0, x1, y1])
        classes[frame].append(index[name])

    try:
        if isinstance(data, dict) and "images" in data and "annotations" in data:
            names = {c["id"]: c["name"] for c in data.get("categories", [])}
            image_frame = {}
            for img in data["images"]:
                frame = int(img.get("id", -1))
                if frame in boxes:
                    image_frame[img["id"]] = frame
                    seen.add(frame)
            for a in data["annotations"]:
                frame = image_frame.get(a.get("image_id"))
                if frame is None:
                    continue
                x, y, w, h = (float(v) for v in a["bbox"])
                add(frame, [x, y, x + w, y + h], names.get(a.get("category_id")),
                    f"annotation {a.get('id')}")
        elif isinstance(data, list):
            for task in data:
                frame = int(task.get("data", {}).get("frame", task.get("id", -1)))
                if frame not in boxes:
                    continue
                done = [a for a in task.get("annotations", []) if not a.get("was_cancelled")]
                if not done:
                    continue
                seen.add(frame)
                for r in done[-1].get("result", []):
                    if r.get("type") != "rectanglelabels":
                        continue
                    v = r["value"]
                    w, h = size_of[frame]
                    x0, y0 = v["x"] * w / 100, v["y"] * h / 100
                    labels = v.get("rectanglelabels") or [None]
                    add(frame, [x0, y0, x0 + v["width"] * w / 100, y0 + v["height"] * h / 100],
                        labels[0], f"frame {frame}")
        else:
            raise InputError(f"review: {str(path)!r} is neither a Label Studio export nor COCO")
    except InputError:
        raise
    except (AttributeError, KeyError, TypeError, ValueError) as err:
        raise InputError(f"review: {str(path)!r} is malformed ({type(err).__name__}: {err}); "
                         f"expected a Label Studio JSON export or a COCO file") from err
    missing = [f for f in boxes if f not in seen]
    if missing:
        raise InputError(f"review: {str(path)!r} has no corrections for frame(s) {missing}")
    return [GroundTruth(np.asarray(boxes[int(f)], np.float32).reshape(-1, 4),
                        np.asarray(classes[int(f)], np.int64)) for f in frames]


def correction_log(proposals: GroundTruth, corrected: GroundTruth,
                   class_names: Sequence[str], match_iou: float = 0.5) -> dict:
    """What a person changed in one image: proposals and corrections are matched greedily
    by IoU (at least ``match_iou``, classes ignored, best pairs first); a matched pair with
    another class was *relabelled*, one with IoU below 0.9 *moved*; unmatched corrections
    were *added*, unmatched proposals *removed*."""
    overlap = iou_matrix(proposals.boxes, corrected.boxes)
    pairs = sorted(((float(overlap[i, j]), i, j) for i in range(len(proposals))
                    for j in range(len(corrected))), reverse=True)
    used_p, used_c, matched = set(), set(), []
    for value, i, j in pairs:
        if value < match_iou:
            break
        if i in used_p or j in used_c:
            continue
        used_p.add(i)
        used_c.add(j)
        matched.append((i, j, value))
    name = [str(n) for n in class_names]
    relabelled = [{"from": name[int(proposals.classes[i])], "to": name[int(corrected.classes[j])]}
                  for i, j, _ in matched if proposals.classes[i] != corrected.classes[j]]
    return {
        "proposed": len(proposals), "corrected": len(corrected),
        "kept": sum(1 for i, j, v in matched
                    if proposals.classes[i] == corrected.classes[j] and v >= 0.9),
        "moved": sum(1 for i, j, v in matched
                     if proposals.classes[i] == corrected.classes[j] and v < 0.9),
        "relabelled": relabelled,
        "added": [name[int(corrected.classes[j])] for j in range(len(corrected))
                  if j not in used_c],
        "removed": [name[int(proposals.classes[i])] for i in range(len(proposals))
                    if i not in used_p],
    }


class ReviewOracle:
    """Foundation-model proposals corrected by a person, batch by batch.

    Args:
        propose: proposals for frames (an :class:`OwlOracle`).
        images: the uint8 RGB frame of a buffer frame id.
        class_names: the classes.
        folder: where batches are exported (``<folder>/<batch>/``) and the log is kept
            (``<folder>/corrections.jsonl``).
        review: False accepts the proposals as they are (the log then shows no change).
    """

    def __init__(self, propose: Callable[[Sequence[np.ndarray]], list[GroundTruth]],
                 images: Callable[[int], np.ndarray], class_names: Sequence[str],
                 folder: str | Path, review: bool = True) -> None:
        self.propose, self.images = propose, images
        self.class_names = list(class_names)
        self.folder, self.review = Path(folder), review

    def batch_folder(self, frames: Sequence[int]) -> Path:
        key = hashlib.sha256(",".join(map(str, frames)).encode()).hexdigest()[:10]
        return self.folder / f"batch-{key}"

    def __call__(self, frames: list[int]) -> list[GroundTruth]:
        batch = self.batch_folder(frames)
        images = [self.images(f) for f in frames]
        proposals_file = batch / "proposals.json"
        if proposals_file.exists():  # proposed already (before an interruption): reuse them
            saved = json.loads(proposals_file.read_text())
            proposals = [GroundTruth(np.asarray(s["boxes"], np.float32).reshape(-1, 4),
                                     np.asarray(s["classes"], np.int64)) for s in saved]
        else:
            proposals = self.propose(images)
            write_json(proposals_file, [{"frame": f, "boxes": p.boxes, "classes": p.classes}
                                        for f, p in zip(frames, proposals, strict=True)])
        if not self.review:
            corrected = proposals
        else:
            if not (batch / "corrected.json").exists():
                export_review(batch, frames, images, proposals, self.class_names)
                raise ReviewPending(batch, len(frames))
            sizes = [(im.shape[1], im.shape[0]) for im in images]
            corrected = import_review(batch / "corrected.json", frames, self.class_names, sizes)
        log = [{"frame": f, **correction_log(p, c, self.class_names)}
               for f, p, c in zip(frames, proposals, corrected, strict=True)]
        write_json(batch / "corrections.json", log)
        with (self.folder / "corrections.jsonl").open("a") as fh:
            for row in log:
                fh.write(json.dumps(row) + "\n")
        return corrected
