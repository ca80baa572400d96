"""What a run saves as it goes, and how ``--resume`` reads it back: the oracle's answers (saved
before use, checked when read), the per-round checkpoints (states, predictions, annotated
frames, the generator, the subclass's own state) and the per-round weights."""

from __future__ import annotations

import io
import itertools
import json
import zipfile
from pathlib import Path

import numpy as np

from eal.detections import Detections, flatten
from eal.envs.protocol import GroundTruth
from eal.errors import InputError
from eal.store import atomic_write_bytes, read_json, round_weights, write_json

__all__ = ["Checkpoints"]


class Checkpoints:
    """The persistence half of :class:`eal.loop.ActiveLearningRounds` (a mixin: it reads and
    writes the round driver's ``out``, ``buffer``, ``annotated``, ``detector``, ``rng``,
    ``class_ap``, ``metrics`` and ``oracle``)."""

    def _answers(self, frames: list[int]) -> list[GroundTruth]:
        """The oracle's labels of ``frames``: each answer is saved (atomically) as soon as it
        is given and never asked for again, also across an interruption."""
        folder = self.out / "oracle"
        answers: dict[int, GroundTruth] = {}
        for f in frames:
            path = folder / f"frame_{f:06d}.json"
            if path.exists():
                answer, problem = self._saved_answer(f, path)
                if answer is not None:
                    answers[f] = answer
                else:
                    self.progress(f"oracle: the saved answer for frame {f} is not usable "
                                  f"({problem}); asking again")
        missing = [f for f in frames if f not in answers]
        if missing:
            for f, gt in zip(missing, self.oracle(missing), strict=True):
                write_json(folder / f"frame_{f:06d}.json",
                           {"frame": f, **self._frame_record(f), "boxes": gt.boxes,
                            "classes": gt.classes})
                answers[f] = gt
        return [answers[f] for f in frames]

    def _saved_answer(self, frame: int, path: Path) -> tuple[GroundTruth | None, str]:
        """A saved oracle answer, checked: readable, about this frame (its id and its
        record, e.g. the state), finite boxes with x0 <= x1 and y0 <= y1, known classes."""
        try:
            saved = read_json(path)
            if not isinstance(saved, dict) or saved.get("frame") != frame:
                return None, "it is about another frame"
            record = json.loads(json.dumps(self._frame_record(frame)))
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
        if len(classes) and (classes.min() < 0 or classes.max() >= len(self.detector.class_names)):
            return None, "a class id is outside the detector's classes"
        return GroundTruth(boxes, classes), ""

    def _checkpoint(self, r: int) -> None:
        """Everything a resumed run needs, at the end of round ``r``: the buffer's states and
        predictions (frames are re-created from their references), the annotated frames, the
        generator's state and the subclass's own state (weights: ``_save_weights``)."""
        boxes, classes, scores, offsets = flatten(self.buffer.predictions)
        probs = [p.probs for p in self.buffer.predictions]
        n_classes = len(self.detector.class_names)
        buf = io.BytesIO()
        np.savez_compressed(buf, boxes=boxes, classes=classes, scores=scores, offsets=offsets,
                            probs=np.concatenate([p if p is not None else
                                                  np.zeros((0, n_classes), np.float32)
                                                  for p in probs]).reshape(-1, n_classes)
                            if probs else np.zeros((0, n_classes), np.float32))
        atomic_write_bytes(self.out / "state" / f"predictions_{r:02d}.npz", buf.getvalue())
        write_json(self.out / "state" / f"round_{r:02d}.json", {
            "round": r, "buffer_states": self.buffer.states, "annotated": sorted(self.annotated),
            "rng": self.rng.bit_generator.state, "class_ap": self.class_ap,
            "metrics": self.metrics, **self._checkpoint_extra(),
        })

    def _load_predictions(self, r: int) -> list[Detections] | None:
        """Round ``r``'s saved predictions, checked (arrays, dtypes, shapes, offsets, finite
        boxes, known classes); None when missing or damaged (said): the caller predicts
        again."""
        path = self.out / "state" / f"predictions_{r:02d}.npz"
        if not path.exists():
            return None
        n_classes = len(self.detector.class_names)
        try:
            with np.load(path, allow_pickle=False) as data:
                arrays = {k: np.asarray(data[k]) for k in ("boxes", "classes", "scores",
                                                           "probs", "offsets")}
        except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile) as err:
            self.progress(f"resume: saved predictions of round {r} unreadable ({err}); "
                          f"predicting again")
            return None
        boxes, classes, scores = arrays["boxes"], arrays["classes"], arrays["scores"]
        probs, offsets = arrays["probs"], arrays["offsets"]
        n = len(boxes)
        ok = (boxes.dtype.kind == "f" and boxes.shape == (n, 4) and np.isfinite(boxes).all()
              and classes.dtype.kind in "iu" and classes.shape == (n,)
              and (n == 0 or (classes.min() >= 0 and classes.max() < n_classes))
              and scores.dtype.kind == "f" and scores.shape == (n,)
              and probs.dtype.kind == "f" and probs.shape == (n, n_classes)
              and offsets.dtype.kind in "iu" and offsets.shape == (len(self.buffer) + 1,)
              and offsets[0] == 0 and offsets[-1] == n and (np.diff(offsets) >= 0).all())
        if not ok:
            self.progress(f"resume: saved predictions of round {r} do not fit the buffer; "
                          f"predicting again")
            return None
        return [Detections(boxes[a:b], classes[a:b], scores[a:b], probs[a:b])
                for a, b in itertools.pairwise(offsets.tolist())]

    def _checkpoints(self) -> list[tuple[int, dict]]:
        """The intact round checkpoints, newest first: a damaged one (unreadable, of another
        round than its name, or whose weights are missing) is skipped, and said."""
        found = []
        for path in (self.out / "state").glob("round_*.json"):
            number = path.stem.removeprefix("round_")
            if number.isdigit():
                found.append((int(number), path))  # numerically: round_100 after round_99
        intact = []
        for r, path in sorted(found, reverse=True):
            try:
                state = read_json(path)
                problem = None
                if not isinstance(state, dict) or state.get("round") != r:
                    problem = "it names another round"
                elif not {"buffer_states", "annotated", "rng", "class_ap",
                          "metrics"} <= state.keys():
                    problem = "fields are missing"
                elif r > 0 and not round_weights(self.out, r).is_file():
                    problem = "its weights are missing"
                else:
                    problem = self._state_problem(state, r)
            except (OSError, ValueError) as err:
                problem = f"unreadable: {err}"
            if problem is None:
                intact.append((r, state))
            else:
                self.progress(f"resume: the checkpoint of round {r} is damaged ({problem}); "
                              f"falling back to an earlier round")
        return intact

    def _restore(self) -> int | None:
        """The last intact finished round, with the loop's state as it was then (None: no
        round)."""
        usable = next(((r, state) for r, state in self._checkpoints()
                       if r == 0 or self._load_round_weights(r)), None)
        if usable is None:
            return None
        r, state = usable
        self._restore_buffer(state)
        saved_predictions = self._load_predictions(r)
        if saved_predictions is not None:
            self.buffer.predictions = saved_predictions
        elif len(self.buffer):
            self.buffer.predictions = self.detector.predict(self.buffer.frames)
        self.annotated = dict(zip(state["annotated"],
                                  self._answers([int(f) for f in state["annotated"]]),
                                  strict=True))
        self.class_ap = np.asarray(state["class_ap"], np.float64)
        self.metrics = state["metrics"]
        self._restore_extra(state)  # may draw from self.rng (the random score): restore it after
        self.rng.bit_generator.state = state["rng"]
        return r

    def _state_problem(self, state: dict, r: int) -> str | None:
        """What is wrong with a round checkpoint's contents (None: nothing): the types, sizes
        and ranges every loop's restore relies on, then the subclass's own
        (:meth:`_extra_problem`)."""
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
        if not (isinstance(class_ap, list) and len(class_ap) == len(self.detector.class_names)
                and all(isinstance(v, int | float) and not isinstance(v, bool)
                        and np.isfinite(v) for v in class_ap)):
            return "its per-class AP is not a number per class"
        metrics = state["metrics"]
        if not (isinstance(metrics, list) and len(metrics) == r + 1 and all(
                isinstance(m, dict) and m.get("round") == k for k, m in enumerate(metrics))):
            return f"its metrics are not rounds 0 to {r}"
        return self._extra_problem(state)

    def _extra_problem(self, state: dict) -> str | None:
        """What is wrong with the subclass's part of a checkpoint (None: nothing)."""
        return None

    def _load_round_weights(self, r: int) -> bool:
        """Loads round ``r``'s saved weights; False (and said) when they are not usable."""
        try:
            self.detector.load(round_weights(self.out, r))
        except InputError as err:
            self.progress(f"resume: the weights of round {r} are not usable ({err}); falling "
                          f"back to an earlier round")
            return False
        return True

    def _save_weights(self, r: int) -> None:
        """The round's weights: the detector the loop goes on with (adapted), the retrain's
        own when adaptation changed them, and a card saying how they were made
        (``weights/round_NN.json``)."""
        if self.detector.weights is None:
            return
        dest = round_weights(self.out, r)
        atomic_write_bytes(dest, Path(self.detector.weights).read_bytes())
        retrained = getattr(self.detector, "retrained_weights", None) if r > 0 else None
        kept = None
        if retrained is not None and Path(retrained) != Path(self.detector.weights):
            kept = round_weights(self.out, r, retrained=True)
            atomic_write_bytes(kept, Path(retrained).read_bytes())
        cfg = self.config.detector
        write_json(dest.with_suffix(".json"), {
            "format": "eal-round-weights/1", "round": r, "weights": dest.name,
            "retrained_weights": kept.name if kept is not None else None,
            "annotated_frames": len(self.annotated),
            "adaptation": None if r == 0 else {
                "from": "the initial weights", "epochs": cfg.retrain_epochs,
                "lr": cfg.retrain_lr, "warmup_epochs": cfg.retrain_warmup_epochs,
                "nominal_batch": cfg.retrain_nominal_batch, "freeze": cfg.retrain_freeze,
                "interpolation_alpha": cfg.retrain_interpolation,
                "rehearsal_ratio": cfg.retrain_rehearsal},
        })
