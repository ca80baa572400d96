"""The round driver of Algorithm 1: collection (by its collector), two-stage selection,
the oracle, retraining from the initial weights, prediction refresh, evaluation, records and
checkpoints. One function runs one round (:meth:`ActiveLearningRounds.run_round`)."""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np

from eal.box_encoder import make_encoder
from eal.config import RunConfig
from eal.detector import Detector, resolve_device, torch_device, write_yolo_dataset
from eal.envs.protocol import GroundTruth
from eal.evaluation import annotated_split, class_entropy, f1_score
from eal.files import write_csv, write_json
from eal.frames import FrameSubset
from eal.loop.buffer import CollectionBuffer
from eal.loop.checkpoints import (
    OracleAnswers,
    intact_checkpoints,
    load_predictions,
    load_round_weights,
    save_checkpoint,
    save_round_weights,
)
from eal.loop.collector import Collector, Shared
from eal.run_dir import RunDir
from eal.scoring import score
from eal.selection import FrameObjects, select

__all__ = ["ActiveLearningRounds"]


def _class_groups(ap50: np.ndarray, annotated: np.ndarray) -> dict[str, float | int]:
    """The round's mAP50 over the held-out classes the annotations so far show and over the
    others (NaN for an empty group), and how many the annotations miss: a detector retrained
    from its initial weights forgets what it is not shown (docs/results-cpu.md)."""
    shown, unshown = annotated_split(ap50, annotated.tolist())
    ap50 = np.asarray(ap50, np.float64)
    return {"unannotated_classes": len(unshown),
            "map50_annotated_classes": float(ap50[shown].mean()) if shown else float("nan"),
            "map50_unannotated_classes": (float(ap50[unshown].mean()) if unshown
                                          else float("nan"))}


class ActiveLearningRounds:
    """R rounds of Algorithm 1: the collector's frames, two-stage selection of A frames, the
    oracle's answers (saved before use), retraining from the initial weights, prediction
    refresh, evaluation, records and per-round checkpoints.

    Args:
        config: the run's configuration.
        detector: a detector with its initial weights loaded.
        eval_set: the held-out set: uint8 frames ``(N, H, W, 3)`` and their labels.
        collector: how frames are collected (:class:`eal.loop.collector.Collector`).
        run_dir: the run folder (a :class:`eal.RunDir` or a path).
        oracle: makes the oracle from the run's buffer (``oracle(buffer)`` -> a callable
            labelling frame ids); default: the collector's ground truth.
        progress: called with a line of text at each phase.
    """

    def __init__(self, config: RunConfig, detector: Detector,
                 eval_set: tuple[np.ndarray, list[GroundTruth]], collector: Collector,
                 run_dir: RunDir | str, *,
                 oracle: Callable[[CollectionBuffer], Callable[[list[int]], list[GroundTruth]]]
                 | None = None,
                 progress: Callable[[str], None] = print) -> None:
        self.config = config
        self.detector = detector
        self.eval_frames, self.eval_truths = eval_set
        self.collector = collector
        self.run_dir = run_dir if isinstance(run_dir, RunDir) else RunDir(run_dir)
        self.progress = progress
        self.rng = np.random.default_rng([config.seed, 0xEA1])
        self.buffer = collector.make_buffer(self.run_dir)
        self.annotated: dict[int, GroundTruth] = {}
        self.truth_cache: dict[int, GroundTruth] = {}
        self.metrics: list[dict] = []
        self.class_ap = np.zeros(len(detector.class_names))
        # The encoder runs where the detector does (a CUDA device falls back to the CPU there),
        # and each round's weights card names that device.
        self.device = resolve_device(config.detector.device)[0]
        self.encoder = make_encoder(config.resnet_weights, detector.detection_model,
                                    config.detector.model, device=torch_device(self.device))
        self.shared = Shared(config, detector, self.buffer, self.annotated, self.rng,
                             self._scores, progress)
        collector.bind(self.shared)
        labeller = oracle(self.buffer) if oracle is not None else collector.ground_truth
        self.answers = OracleAnswers(self.run_dir, labeller, collector.frame_record,
                                     len(detector.class_names), progress)

    @property
    def method(self) -> str:
        """``score / agent`` (what :func:`eal.method_of` gives for the run's config)."""
        return f"{self.config.score} / {self.collector.agent_name}"

    @property
    def where(self) -> str:
        return self.collector.where

    # ------------------------------------------------------------------ helpers

    def _truths(self, frames: list[int]) -> list[GroundTruth]:
        """Ground truth of buffer frames, for the Oracle score only (never for agents)."""
        missing = [f for f in frames if f not in self.truth_cache]
        if missing:
            for f, t in zip(missing, self.collector.ground_truth(missing), strict=True):
                self.truth_cache[f] = t
        return [self.truth_cache[f] for f in frames]

    def _scores(self, frames: list[int]) -> np.ndarray:
        """The configured score of the given buffer frames (discrepancy sees the whole
        buffer, since neighbours may be annotated frames)."""
        ctx = self.collector.scoring_context()
        if self.config.score == "oracle":
            ctx.truths = self._truths(list(range(len(self.buffer))))
        ctx.class_ap = self.class_ap
        values = score(self.config.score, ctx)
        return values[np.asarray(frames, np.int64)] if frames else np.zeros(0)

    def _objects(self, frames: list[int]) -> dict[int, FrameObjects]:
        preds = [self.buffer.predictions[f] for f in frames]
        feats = self.encoder.encode([self.buffer.frames[f] for f in frames],
                                    [p.boxes for p in preds])
        return {f: FrameObjects(p.classes, p.scores, x)
                for f, p, x in zip(frames, preds, feats, strict=True)}

    def _evaluate(self) -> tuple[float, np.ndarray]:
        m = self.detector.evaluate(list(self.eval_frames), self.eval_truths)
        self.class_ap = np.nan_to_num(m.ap50, nan=0.0)
        return m.map50, m.ap50

    # ------------------------------------------------------------------ the run

    def run(self, resume: bool = False) -> list[dict]:
        """Runs every round; with ``resume``, continues from the last finished round saved in
        the run directory (a partial round is redone, with the oracle's saved answers)."""
        restored = self._restore() if resume else None
        if restored is None:
            self.collector.begin()
            t0 = time.perf_counter()
            map50, ap50 = self._evaluate()
            self._record(0, map50, ap50, [], float("nan"),
                         {"evaluate": time.perf_counter() - t0}, float("nan"))
            self.progress(f"round 0: mAP50 {map50:.4f} (initial model)")
            self._end_round(0)
            first = 1
        else:
            self.progress(f"resuming after round {restored}")
            self._write_records()
            first = restored + 1
        for r in range(first, self.config.rounds + 1):
            self.run_round(r)
        return self.metrics

    def run_round(self, r: int) -> dict:
        """Round ``r``: collect, select, annotate, retrain, refresh, evaluate, record and
        checkpoint. Returns the round's metrics row."""
        cfg = self.config
        times: dict[str, float] = {}
        t = time.perf_counter()
        self.collector.collect(r)
        times["collect"] = time.perf_counter() - t

        t = time.perf_counter()
        candidates = self.shared.unannotated()
        scores = self._scores(candidates)
        selection = select(candidates, scores, list(self.annotated), self._objects,
                           cfg.annotations, pool_factor=cfg.pool_factor,
                           seed=int(self.rng.integers(2**63)))
        chosen = [int(f) for f in selection.selected]
        times["select"] = time.perf_counter() - t

        t = time.perf_counter()
        labels = self.answers(chosen)
        times["annotate"] = time.perf_counter() - t
        f1 = f1_score([self.buffer.predictions[f] for f in chosen], labels)
        for f, gt in zip(chosen, labels, strict=True):
            self.annotated[f] = gt
        self._write_selection(r, selection, chosen, labels, scores, candidates)

        t = time.perf_counter()
        data = self._write_annotations()
        self.progress(f"round {r}: retraining on {len(self.annotated)} annotated frames")
        self.detector.retrain(data, f"round{r:02d}", unlabelled=FrameSubset(
            self.buffer.frames, self.shared.unannotated()))
        times["retrain"] = time.perf_counter() - t

        t = time.perf_counter()
        self.buffer.predictions = self.detector.predict(self.buffer.frames)
        self.collector.after_retrain()
        times["refresh"] = time.perf_counter() - t

        t = time.perf_counter()
        map50, ap50 = self._evaluate()
        times["evaluate"] = time.perf_counter() - t
        self._record(r, map50, ap50, labels, f1, times,
                     float(np.mean(scores > 0)) if len(scores) else float("nan"))
        self._end_round(r)
        row = self.metrics[-1]
        forgotten = (f"; the {row['unannotated_classes']} held-out classes no "
                     f"annotation shows: {row['map50_unannotated_classes']:.3f}"
                     if row["unannotated_classes"] else "")
        self.progress(f"round {r}: mAP50 {map50:.4f} (annotated classes "
                      f"{row['map50_annotated_classes']:.3f}{forgotten}), "
                      f"{len(chosen)} frames annotated, F1 on them {f1:.3f}")
        return row

    # ------------------------------------------------------------------ checkpoints

    def _end_round(self, r: int) -> None:
        """The round's weights, then everything a resumed run needs."""
        save_round_weights(self.run_dir, r, self.detector, self.config.detector,
                           len(self.annotated), self.device)
        save_checkpoint(self.run_dir, r, self.buffer.predictions,
                        len(self.detector.class_names), {
                            "buffer_states": self.buffer.states,
                            "annotated": sorted(self.annotated),
                            "rng": self.rng.bit_generator.state, "class_ap": self.class_ap,
                            "metrics": self.metrics, **self.collector.state()})

    def _restore(self) -> int | None:
        """The last intact finished round, with the run's state as it was then (None: no
        round)."""
        progress, n_classes = self.progress, len(self.detector.class_names)
        usable = next(((r, state) for r, state in intact_checkpoints(
            self.run_dir, n_classes, self.collector.state_problem, progress)
            if r == 0 or load_round_weights(self.run_dir, r, self.detector, progress)), None)
        if usable is None:
            return None
        r, state = usable
        self.collector.restore_buffer(state)
        saved = load_predictions(self.run_dir, r, len(self.buffer), n_classes, progress)
        if saved is not None:
            self.buffer.predictions = saved
        elif len(self.buffer):
            self.buffer.predictions = self.detector.predict(self.buffer.frames)
        self.annotated.clear()  # the collector holds this very dict
        self.annotated.update(zip(state["annotated"],
                                  self.answers([int(f) for f in state["annotated"]]),
                                  strict=True))
        self.class_ap = np.asarray(state["class_ap"], np.float64)
        self.metrics = state["metrics"]
        self.collector.restore(state)  # may draw from self.rng (the random score): restore after
        self.rng.bit_generator.state = state["rng"]
        return r

    # ------------------------------------------------------------------ records

    def _record(self, r: int, map50: float, ap50: np.ndarray, labels: list[GroundTruth],
                f1: float, times: dict[str, float], nonzero: float) -> None:
        """One row of metrics; ``nonzero`` is the fraction of this round's candidates whose
        score was above 0 (a score that is 0 almost everywhere leaves stage 1 to ties)."""
        all_classes = np.concatenate([g.classes for g in self.annotated.values()]) \
            if self.annotated else np.zeros(0, np.int64)
        row = {
            "round": r, "map50": map50, "steps": self.collector.steps_done(r),
            "buffer_frames": len(self.buffer), "annotated_frames": len(self.annotated),
            "object_annotations": sum(len(g) for g in labels),
            "object_annotations_total": len(all_classes),
            "class_entropy_bits": class_entropy(all_classes), "f1_annot": f1,
            "score_nonzero_fraction": nonzero,
            **_class_groups(ap50, all_classes),
            **{f"time_{k}_s": v for k, v in times.items()},
        }
        self.metrics.append({**row, "ap50": ap50.tolist()})
        self._write_records()

    def _write_records(self) -> None:
        write_json(self.run_dir.metrics_json, {"class_names": self.detector.class_names,
                                               "rounds": self.metrics})
        write_csv(self.run_dir.metrics_csv, [{k: v for k, v in m.items() if k != "ap50"}
                                             for m in self.metrics])
        self.collector.write_records(self.run_dir)

    def _write_selection(self, r, selection, chosen, labels, scores, candidates) -> None:
        write_json(self.run_dir.selection(r), {
            "round": r,
            "selected": [{"frame": f, **self.collector.frame_record(f), "objects": len(g)}
                         for f, g in zip(chosen, labels, strict=True)],
            "pool": [{"frame": int(f), "score": float(s), "cluster": int(c)}
                     for f, s, c in zip(selection.pool, selection.pool_scores,
                                        selection.clusters, strict=True)],
            "candidates": len(candidates), "score_method": self.config.score,
            "feature_encoder": self.encoder.source,
        })

    def _write_annotations(self):
        frames = sorted(self.annotated)
        return write_yolo_dataset(self.run_dir.annotations,
                                  [self.buffer.frames[f] for f in frames],
                                  [self.annotated[f] for f in frames], self.detector.class_names,
                                  names=[f"frame{f:06d}" for f in frames])
