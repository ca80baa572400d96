"""What a run saves as it goes, and how ``--resume`` reads it back: the oracle's answers
(saved before use, checked when read), the per-round checkpoints (states, predictions,
annotated frames, the generator, the collector's state) and the per-round weights. The
round driver (:mod:`eal.loop.rounds`) calls these; :class:`eal.RunDir` names the files."""

from __future__ import annotations

import io
import itertools
import json
import zipfile
from collections.abc import Callable
from pathlib import Path

import numpy as np

from eal.detections import Detections, flatten
from eal.envs.protocol import GroundTruth
from eal.errors import InputError
from eal.files import atomic_write_bytes, read_json, write_json
from eal.machine import machine_info
from eal.run_dir import RunDir

__all__ = ["OracleAnswers", "intact_checkpoints", "load_predictions", "load_round_weights",
           "save_checkpoint", "save_round_weights"]


class OracleAnswers:
    """The oracle's labels of frames: each answer is saved (atomically) as soon as it is
    given and never asked for again, also across an interruption; a saved answer that is
    unreadable or not about its frame is asked for again (and said).

    Args:
        run_dir: the run folder (``oracle/``).
        oracle: labels frames by buffer id.
        frame_record: how a frame is named besides its id (an answer must match it).
        n_classes: the detector's classes (saved class ids must be below).
        progress: where to say that an answer is asked again.
    """

    def __init__(self, run_dir: RunDir, oracle: Callable[[list[int]], list[GroundTruth]],
                 frame_record: Callable[[int], dict], n_classes: int,
                 progress: Callable[[str], None]) -> None:
        self.run_dir, self.oracle, self.frame_record = run_dir, oracle, frame_record
        self.n_classes, self.progress = n_classes, progress

    def __call__(self, frames: list[int]) -> list[GroundTruth]:
        answers: dict[int, GroundTruth] = {}
        for f in frames:
            path = self.run_dir.oracle_answer(f)
            if path.exists():
                answer, problem = self._saved(f, path)
                if answer is not None:
                    answers[f] = answer
                else:
                    self.progress(f"oracle: the saved answer for frame {f} is not usable "
                                  f"({problem}); asking again")
        missing = [f for f in frames if f not in answers]
        if missing:
            for f, gt in zip(missing, self.oracle(missing), strict=True):
                write_json(self.run_dir.oracle_answer(f),
                           {"frame": f, **self.frame_record(f), "boxes": gt.boxes,
                            "classes": gt.classes})
                answers[f] = gt
        return [answers[f] for f in frames]

    def _saved(self, frame: int, path: Path) -> tuple[GroundTruth | None, str]:
        """A saved answer, checked: readable, about this frame (its id and its record, e.g.
        the state), finite boxes with x0 <= x1 and y0 <= y1, known classes."""
        try:
            saved = read_json(path)
            if not isinstance(saved, dict) or saved.get("frame") != frame:
                return None, "it is about another frame"
            record = json.loads(json.dumps(self.frame_record(frame)))
            if any(saved.get(k) != v for k, v in record.items()):
                return None, "it was given for another view of this frame id"
            boxes = np.asarray(saved["boxes"], np.float32).reshape(-1, 4)
            classes = np.asarray(saved["classes"], np.int64).reshape(-1)
        except (OSError, ValueError, TypeError, KeyError) as err:
            return None, f"unreadable: {err}"
        if len(boxes) != len(classes):
            return None, f"{len(boxes)} boxes for {len(classes)} classes"
        if not np.isfinite(boxes).all() or (boxes[:, 2:] < boxes[:, :2]).any():
            return None, "a box is not finite or has a negative size"
        if len(classes) and (classes.min() < 0 or classes.max() >= self.n_classes):
            return None, "a class id is outside the detector's classes"
        return GroundTruth(boxes, classes), ""


def save_checkpoint(run_dir: RunDir, r: int, predictions: list[Detections], n_classes: int,
                    state: dict) -> None:
    """Round ``r``'s checkpoint: the buffer's predictions (``state/predictions_NN.npz``) and
    ``state`` (buffer states, annotated frames, generator, class AP, metrics, the
    collector's part) as JSON."""
    boxes, classes, scores, offsets = flatten(predictions)
    probs = [p.probs for p in predictions]
    buf = io.BytesIO()
    np.savez_compressed(buf, boxes=boxes, classes=classes, scores=scores, offsets=offsets,
                        probs=np.concatenate([p if p is not None else
                                              np.zeros((0, n_classes), np.float32)
                                              for p in probs]).reshape(-1, n_classes)
                        if probs else np.zeros((0, n_classes), np.float32))
    atomic_write_bytes(run_dir.predictions(r), buf.getvalue())
    write_json(run_dir.checkpoint(r), {"round": r, **state})


def load_predictions(run_dir: RunDir, r: int, n_frames: int, n_classes: int,
                     progress: Callable[[str], None]) -> list[Detections] | None:
    """Round ``r``'s saved predictions, checked (arrays, dtypes, shapes, offsets, finite
    boxes, known classes); None when missing or damaged (said): the caller predicts again."""
    path = run_dir.predictions(r)
    if not path.exists():
        return None
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {k: np.asarray(data[k]) for k in ("boxes", "classes", "scores", "probs",
                                                       "offsets")}
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile) as err:
        progress(f"resume: saved predictions of round {r} unreadable ({err}); predicting "
                 f"again")
        return None
    boxes, classes, scores = arrays["boxes"], arrays["classes"], arrays["scores"]
    probs, offsets = arrays["probs"], arrays["offsets"]
    n = len(boxes)
    ok = (boxes.dtype.kind == "f" and boxes.shape == (n, 4) and np.isfinite(boxes).all()
          and classes.dtype.kind in "iu" and classes.shape == (n,)
          and (n == 0 or (classes.min() >= 0 and classes.max() < n_classes))
          and scores.dtype.kind == "f" and scores.shape == (n,)
          and probs.dtype.kind == "f" and probs.shape == (n, n_classes)
          and offsets.dtype.kind in "iu" and offsets.shape == (n_frames + 1,)
          and offsets[0] == 0 and offsets[-1] == n and (np.diff(offsets) >= 0).all())
    if not ok:
        progress(f"resume: saved predictions of round {r} do not fit the buffer; predicting "
                 f"again")
        return None
    return [Detections(boxes[a:b], classes[a:b], scores[a:b], probs[a:b])
            for a, b in itertools.pairwise(offsets.tolist())]


def _state_problem(state: dict, r: int, n_classes: int) -> str | None:
    """What is wrong with a checkpoint's shared contents (None: nothing): the types, sizes
    and ranges every restore relies on."""
    def ints(value) -> bool:
        return isinstance(value, list) and all(
            isinstance(v, int) and not isinstance(v, bool) for v in value)

    buffer_states = state["buffer_states"]
    if not isinstance(buffer_states, list):
        return "its buffer is not a list"
    annotated = state["annotated"]
    if not ints(annotated) or len(set(annotated)) != len(annotated) or any(
            not 0 <= f < len(buffer_states) for f in annotated):
        return "its annotated frames are not distinct frames of its buffer"
    try:
        np.random.PCG64().state = state["rng"]  # a throwaway generator checks it
    except (TypeError, ValueError, KeyError) as err:
        return f"its generator state is not one ({err})"
    class_ap = state["class_ap"]
    if not (isinstance(class_ap, list) and len(class_ap) == n_classes
            and all(isinstance(v, int | float) and not isinstance(v, bool)
                    and np.isfinite(v) for v in class_ap)):
        return "its per-class AP is not a number per class"
    metrics = state["metrics"]
    if not (isinstance(metrics, list) and len(metrics) == r + 1 and all(
            isinstance(m, dict) and m.get("round") == k for k, m in enumerate(metrics))):
        return f"its metrics are not rounds 0 to {r}"
    return None


def intact_checkpoints(run_dir: RunDir, n_classes: int,
                       collector_problem: Callable[[dict], str | None],
                       progress: Callable[[str], None]) -> list[tuple[int, dict]]:
    """The intact round checkpoints, newest first: a damaged one (unreadable, of another
    round than its name, with missing weights, or contents the shared checks or the
    collector's ``collector_problem`` refuse) is skipped, and said."""
    intact = []
    for r in run_dir.checkpoint_rounds():
        try:
            state = read_json(run_dir.checkpoint(r))
            problem = None
            if not isinstance(state, dict) or state.get("round") != r:
                problem = "it names another round"
            elif not {"buffer_states", "annotated", "rng", "class_ap",
                      "metrics"} <= state.keys():
                problem = "fields are missing"
            elif r > 0 and not run_dir.weights(r).is_file():
                problem = "its weights are missing"
            else:
                problem = _state_problem(state, r, n_classes) or collector_problem(state)
        except (OSError, ValueError) as err:
            problem = f"unreadable: {err}"
        if problem is None:
            intact.append((r, state))
        else:
            progress(f"resume: the checkpoint of round {r} is damaged ({problem}); falling "
                     f"back to an earlier round")
    return intact


def load_round_weights(run_dir: RunDir, r: int, detector,
                       progress: Callable[[str], None]) -> bool:
    """Loads round ``r``'s saved weights into ``detector``; False (and said) when they are
    not usable."""
    try:
        detector.load(run_dir.weights(r))
    except InputError as err:
        progress(f"resume: the weights of round {r} are not usable ({err}); falling back to "
                 f"an earlier round")
        return False
    return True


def save_round_weights(run_dir: RunDir, r: int, detector, detector_config,
                       annotated_frames: int, device: str) -> None:
    """The round's weights: the detector the loop goes on with (adapted), the retrain's
    own when adaptation changed them, and a card saying how they were made from
    ``detector_config`` (a :class:`eal.detector.DetectorConfig`; ``weights/round_NN.json``)
    and on which machine (``device``: the one the detector runs on, resolved): a CPU
    retrain is reproducible on one machine at one torch thread count, and a resumed run may
    go on with another, so each round says its own."""
    if detector.weights is None:
        return
    dest = run_dir.weights(r)
    atomic_write_bytes(dest, Path(detector.weights).read_bytes())
    retrained = getattr(detector, "retrained_weights", None) if r > 0 else None
    kept = None
    if retrained is not None and Path(retrained) != Path(detector.weights):
        kept = run_dir.weights(r, retrained=True)
        atomic_write_bytes(kept, Path(retrained).read_bytes())
    cfg = detector_config
    write_json(run_dir.weights_card(r), {
        "format": "eal-round-weights/1", "round": r, "weights": dest.name,
        "retrained_weights": kept.name if kept is not None else None,
        "annotated_frames": annotated_frames,
        "machine": machine_info(device),
        "adaptation": None if r == 0 else {
            "from": "the initial weights", "epochs": cfg.retrain_epochs,
            "lr": cfg.retrain_lr, "warmup_epochs": cfg.retrain_warmup_epochs,
            "nominal_batch": cfg.retrain_nominal_batch, "freeze": cfg.retrain_freeze,
            "interpolation_alpha": cfg.retrain_interpolation,
            "rehearsal_ratio": cfg.retrain_rehearsal,
            "ignore_absent_classes": cfg.retrain_ignore_absent_classes,
            "restore_absent_classes": cfg.retrain_restore_absent_classes,
            "distill_absent_classes": cfg.retrain_distill_absent_classes,
            "distill_min_frames": cfg.retrain_distill_min_frames,
            "distill_background_only": cfg.retrain_distill_background_only,
            "distilled_classes": getattr(detector, "distilled_classes", None),
            "pseudo_label_ratio": cfg.retrain_pseudo_labels,
            "pseudo_label_conf": cfg.retrain_pseudo_label_conf,
            "pseudo_label_missed": cfg.retrain_pseudo_label_missed},
    })
