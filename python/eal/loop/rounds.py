"""The round driver every version of Algorithm 1 shares: collection (by the subclass),
two-stage selection, the oracle, retraining from the initial weights, prediction refresh,
evaluation and records."""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from eal.config import RunConfig
from eal.detector import Detector, resolve_device, torch_device, write_yolo_dataset
from eal.envs.protocol import GroundTruth
from eal.evaluation import annotated_split, class_entropy, f1_score
from eal.features import make_encoder
from eal.loop.buffer import CollectionBuffer
from eal.loop.checkpoints import Checkpoints
from eal.scoring import ScoringContext, score
from eal.selection import FrameObjects, select
from eal.store import write_csv, write_json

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


class ActiveLearningRounds(Checkpoints):
    """What every version of Algorithm 1 shares: R rounds of collection, two-stage selection
    of A frames, the oracle's answers (saved before use), retraining from the initial
    weights, prediction refresh, evaluation, records and per-round checkpoints.

    Subclasses say how frames are collected, scored and restored: :class:`RoundLoop` walks a
    simulator's lattice, :class:`eal.robot.ReplayLoop` picks recorded trajectories.

    Args:
        config: the run's configuration.
        detector: a detector with its initial weights loaded (``detector.pretrain``).
        eval_frames, eval_truths: the held-out set.
        out: the run directory.
        oracle: labels frames by id (default: :meth:`_ground_truth`).
        progress: called with a line of text at each phase.
    """

    def __init__(self, config: RunConfig, detector: Detector, eval_frames: np.ndarray,
                 eval_truths: list[GroundTruth], out: Path, *,
                 oracle: Callable[[list[int]], list[GroundTruth]] | None = None,
                 progress: Callable[[str], None] = print) -> None:
        self.config = config
        self.detector = detector
        self.eval_frames = eval_frames
        self.eval_truths = eval_truths
        self.out = Path(out)
        self.progress = progress
        self.rng = np.random.default_rng([config.seed, 0xEA1])
        self.buffer = CollectionBuffer()
        self.annotated: dict[int, GroundTruth] = {}
        self.truth_cache: dict[int, GroundTruth] = {}
        self.oracle = oracle or self._ground_truth
        self.metrics: list[dict] = []
        self.class_ap = np.zeros(len(detector.class_names))
        # The encoder runs where the detector does (a CUDA device falls back to the CPU there).
        device = torch_device(resolve_device(config.detector.device)[0])
        self.encoder = make_encoder(config.resnet_weights, detector.detection_model,
                                    config.detector.model, device=device)

    # ------------------------------------------------------------------ what subclasses say

    def _begin(self) -> None:
        """Before round 1 of a fresh run."""

    def _collect(self, round_index: int) -> None:
        """Adds round ``round_index``'s frames and their predictions to the buffer."""
        raise NotImplementedError

    def _scoring_context(self) -> ScoringContext:
        """What the scores see of the whole buffer (``truths`` is filled in by the base)."""
        raise NotImplementedError

    def _ground_truth(self, frames: list[int]) -> list[GroundTruth]:
        """The labels of buffer frames (the default oracle, and the Oracle score's input)."""
        raise NotImplementedError

    def _after_retrain(self) -> None:
        """After the buffer's predictions are refreshed."""

    def _frame_record(self, frame: int) -> dict:
        """How a selection manifest names a frame besides its id."""
        return {"state": self.buffer.states[frame]}

    def _steps_done(self, round_index: int) -> int:
        raise NotImplementedError

    def _checkpoint_extra(self) -> dict:
        """What a resumed run needs besides the shared state."""
        return {}

    def _restore_buffer(self, state: dict) -> None:
        """Re-creates the buffer's frames from their saved references."""
        raise NotImplementedError

    def _restore_extra(self, state: dict) -> None:
        """Restores what :meth:`_checkpoint_extra` saved (the rng is restored after)."""

    @property
    def where(self) -> str:
        """Where the run adapts, in words (the figures' titles)."""
        raise NotImplementedError

    @property
    def method(self) -> str:
        """``score / agent`` (what :func:`eal.experiments.report.method_name` names)."""
        return f"{self.config.score} / {self.config.agent}"

    def draw_map(self, plt):
        """The run's map as ``(file name, matplotlib figure)``, drawn with the given
        ``matplotlib.pyplot``; None when the loop has no map."""
        return None

    # ------------------------------------------------------------------ helpers

    def _unannotated(self) -> list[int]:
        return [f for f in range(len(self.buffer)) if f not in self.annotated]

    def _unannotated_states(self) -> np.ndarray:
        return np.asarray([self.buffer.states[f] for f in self._unannotated()], np.int64)

    def _truths(self, frames: list[int]) -> list[GroundTruth]:
        """Ground truth of buffer frames, for the Oracle score only (never for agents)."""
        missing = [f for f in frames if f not in self.truth_cache]
        if missing:
            for f, t in zip(missing, self._ground_truth(missing), strict=True):
                self.truth_cache[f] = t
        return [self.truth_cache[f] for f in frames]

    def _scores(self, frames: list[int]) -> np.ndarray:
        """The configured score of the given buffer frames (discrepancy sees the whole
        buffer, since neighbours may be annotated frames)."""
        ctx = self._scoring_context()
        if self.config.score == "oracle":
            ctx.truths = self._truths(list(range(len(self.buffer))))
        ctx.class_ap = self.class_ap
        values = score(self.config.score, ctx)
        return values[np.asarray(frames, np.int64)] if frames else np.zeros(0)

    def _feedback(self) -> np.ndarray:
        return self._scores(self._unannotated())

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
        cfg = self.config
        restored = self._restore() if resume else None
        if restored is None:
            self._begin()
            t0 = time.perf_counter()
            map50, ap50 = self._evaluate()
            self._record(0, map50, ap50, [], float("nan"),
                         {"evaluate": time.perf_counter() - t0}, float("nan"))
            self.progress(f"round 0: mAP50 {map50:.4f} (initial model)")
            self._save_weights(0)
            self._checkpoint(0)
            first = 1
        else:
            self.progress(f"resuming after round {restored}")
            self._write_records()
            first = restored + 1
        for r in range(first, cfg.rounds + 1):
            times: dict[str, float] = {}
            t = time.perf_counter()
            self._collect(r)
            times["collect"] = time.perf_counter() - t

            t = time.perf_counter()
            candidates = self._unannotated()
            scores = self._scores(candidates)
            selection = select(candidates, scores, list(self.annotated), self._objects,
                               cfg.annotations, pool_factor=cfg.pool_factor,
                               seed=int(self.rng.integers(2**63)))
            chosen = [int(f) for f in selection.selected]
            times["select"] = time.perf_counter() - t

            t = time.perf_counter()
            labels = self._answers(chosen)
            times["annotate"] = time.perf_counter() - t
            f1 = f1_score([self.buffer.predictions[f] for f in chosen], labels)
            for f, gt in zip(chosen, labels, strict=True):
                self.annotated[f] = gt
            self._write_selection(r, selection, chosen, labels, scores, candidates)

            t = time.perf_counter()
            data = self._write_annotations()
            self.progress(f"round {r}: retraining on {len(self.annotated)} annotated frames")
            self.detector.retrain(data, f"round{r:02d}")
            times["retrain"] = time.perf_counter() - t

            t = time.perf_counter()
            self.buffer.predictions = self.detector.predict(self.buffer.frames)
            self._after_retrain()
            times["refresh"] = time.perf_counter() - t

            t = time.perf_counter()
            map50, ap50 = self._evaluate()
            times["evaluate"] = time.perf_counter() - t
            self._record(r, map50, ap50, labels, f1, times,
                         float(np.mean(scores > 0)) if len(scores) else float("nan"))
            self._save_weights(r)
            self._checkpoint(r)
            groups = self.metrics[-1]
            forgotten = (f"; the {groups['unannotated_classes']} held-out classes no "
                         f"annotation shows: {groups['map50_unannotated_classes']:.3f}"
                         if groups["unannotated_classes"] else "")
            self.progress(f"round {r}: mAP50 {map50:.4f} (annotated classes "
                          f"{groups['map50_annotated_classes']:.3f}{forgotten}), "
                          f"{len(chosen)} frames annotated, F1 on them {f1:.3f}")
        return self.metrics

    # ------------------------------------------------------------------ records

    def _record(self, r: int, map50: float, ap50: np.ndarray, labels: list[GroundTruth],
                f1: float, times: dict[str, float], nonzero: float) -> None:
        """One row of metrics; ``nonzero`` is the fraction of this round's candidates whose
        score was above 0 (a score that is 0 almost everywhere leaves stage 1 to ties)."""
        all_classes = np.concatenate([g.classes for g in self.annotated.values()]) \
            if self.annotated else np.zeros(0, np.int64)
        row = {
            "round": r, "map50": map50, "steps": self._steps_done(r),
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
        write_json(self.out / "metrics.json", {"class_names": self.detector.class_names,
                                               "rounds": self.metrics})
        write_csv(self.out / "metrics.csv", [{k: v for k, v in m.items() if k != "ap50"}
                                             for m in self.metrics])

    def _write_selection(self, r, selection, chosen, labels, scores, candidates) -> None:
        write_json(self.out / "selections" / f"round_{r:02d}.json", {
            "round": r,
            "selected": [{"frame": f, **self._frame_record(f), "objects": len(g)}
                         for f, g in zip(chosen, labels, strict=True)],
            "pool": [{"frame": int(f), "score": float(s), "cluster": int(c)}
                     for f, s, c in zip(selection.pool, selection.pool_scores,
                                        selection.clusters, strict=True)],
            "candidates": len(candidates), "score_method": self.config.score,
            "feature_encoder": self.encoder.source,
        })

    def _write_annotations(self) -> Path:
        frames = sorted(self.annotated)
        return write_yolo_dataset(self.out / "annotations",
                                  [self.buffer.frames[f] for f in frames],
                                  [self.annotated[f] for f in frames], self.detector.class_names,
                                  names=[f"frame{f:06d}" for f in frames])
