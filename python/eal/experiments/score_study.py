"""How well each score ranks a buffer's frames by the detector's real errors
(``eal diagnose --score-study``): a finished run's round-``k`` candidates rendered again with
their ground truth, every score computed from the same predictions at several confidence
thresholds and Prediction Discrepancy region settings, against each frame's detection
errors at IoU 0.5 (missed plus false boxes). It answers whether a score points at the frames
the detector gets wrong, apart from the noise of retraining."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import replace
from pathlib import Path

import numpy as np

from eal.detections import Detections
from eal.envs.protocol import GroundTruth
from eal.errors import InputError
from eal.evaluation import f1_score, match
from eal.experiments.run_files import run_json
from eal.run_dir import RunDir
from eal.selection import stage_one

__all__ = ["STUDY_COLUMNS", "frame_errors", "score_study", "spearman"]


def frame_errors(predictions: Sequence[Detections], truths: Sequence[GroundTruth],
                 iou_threshold: float = 0.5) -> np.ndarray:
    """Per frame, missed objects plus false boxes at ``iou_threshold`` (class must match):
    int64 ``(M,)``."""
    out = np.zeros(len(predictions), np.int64)
    for k, (pred, truth) in enumerate(zip(predictions, truths, strict=True)):
        hits = match(pred, truth, iou_threshold)
        out[k] = (len(truth) - int(hits.sum())) + int((~hits).sum())
    return out


def spearman(x: np.ndarray, y: np.ndarray) -> float:
    """Spearman's rank correlation of two float ``(M,)`` arrays (average ranks for ties);
    NaN when either is constant."""
    from scipy.stats import rankdata  # type: ignore[import-untyped]

    x, y = np.asarray(x, np.float64), np.asarray(y, np.float64)
    if len(x) < 2 or np.ptp(x) == 0 or np.ptp(y) == 0:
        return float("nan")
    return float(np.corrcoef(rankdata(x), rankdata(y))[0, 1])


def _above(pred: Detections, conf: float) -> Detections:
    keep = pred.scores >= conf
    return Detections(pred.boxes[keep], pred.classes[keep], pred.scores[keep],
                      None if pred.probs is None else pred.probs[keep])


def score_study(run_dir: str | Path, *, round_index: int = 1,
                confidences: Sequence[float] = (0.05, 0.1, 0.2, 0.3, 0.4),
                regions: Sequence[tuple[float, float]] = ((24.0, 16.0), (12.0, 8.0), (0.0, 0.0)),
                pool: int | None = None, seed: int = 0,
                progress: Callable[[str], None] = print) -> list[dict]:
    """How well each score ranks the candidates of one round by the detector's errors.

    The buffer a round ranked (the frames collected up to ``round_index`` less those
    annotated before it) is rendered again from the run's trajectory, with its ground
    truth; the model that ranked it (``weights/round_{round_index - 1}.safetensors``) predicts each
    frame once at the lowest confidence, and each confidence threshold keeps its boxes (NMS
    keeps a box only against higher-scoring ones, so this equals predicting at that
    threshold).

    Args:
        run_dir: a finished (or at least ``round_index``-rounds) suite run.
        round_index: the round whose stage 1 is studied (1: the initial detector).
        confidences: thresholds to study (the paper's is 0.2).
        regions: ``(min_size, border)`` settings of Prediction Discrepancy to study, in
            pixels of a 640 px frame as the paper states them (its are 24 and 16), scaled
            to the run's frames as the run scales them.
        pool: how many top frames to compare (default the run's stage-1 pool, 3A).
        seed: for the Random score.

    Returns:
        One dict per (score, confidence, region setting): ``score``, ``conf``, ``min_size``,
        ``border`` (as given, 640 px units; None for the other scores), ``frames``,
        ``nonzero_fraction``, ``spearman_errors`` (rank correlation of the score with the
        frame's errors), ``pool_errors_mean`` (mean errors of the top
        ``pool`` frames, ties broken by the seeded order), ``all_errors_mean``,
        ``pool_objects_mean``, ``all_objects_mean``, ``pool_empty_fraction``, ``pool_f1`` and
        ``all_f1`` (the detector's F1 on the pool's frames and on all candidates: Table I's
        F1 on annotated frames, before any selection), ``top_errors_mean`` (mean errors of
        the top A frames: how much sharper a pool of A would be than one of 3A).
    """
    from eal.config import RunConfig
    from eal.detector import Detector
    from eal.envs.suite import suite_class_names, suite_env
    from eal.prediction_discrepancy import frame_discrepancy, paper_thresholds
    from eal.scoring import ScoringContext, score

    run_dir = Path(run_dir)
    config = RunConfig.from_dict(run_json(RunDir(run_dir).config_file))
    if config.env != "house":
        raise InputError("diagnose: the score study needs a suite (house) run")
    metrics = run_json(RunDir(run_dir).metrics_json)["rounds"]
    if not 1 <= round_index < len(metrics):
        raise InputError(f"diagnose: round {round_index} is not a finished round of "
                         f"{str(run_dir)!r} (it has {len(metrics) - 1})")
    weights = RunDir(run_dir).weights(round_index - 1)
    n_frames = int(metrics[round_index]["buffer_frames"])
    trajectory = run_json(RunDir(run_dir).trajectory_file)["states"]
    states: list[int] = list(dict.fromkeys(int(s) for s in trajectory))[:n_frames]
    annotated = set()
    for r in range(1, round_index):
        annotated |= {s["frame"] for s in
                      run_json(RunDir(run_dir).selection(r))["selected"]}
    candidates = np.array([f for f in range(len(states)) if f not in annotated], np.int64)
    pool = config.pool_factor * config.annotations if pool is None else int(pool)
    top_a = min(pool, config.annotations)

    names = suite_class_names()
    detector = Detector(replace(config.detector, conf=min(confidences)), names,
                        RunDir(run_dir).detector_workdir, progress=None)
    detector.load(weights)
    frames, truths = [], []
    with suite_env(config.house, image_size=config.detector.image_size) as env:
        for s in states:
            frames.append(env.teleport(s).rgb)
            truths.append(env.ground_truth())
        lattice, camera = env.lattice, env.camera
    progress(f"score study: {len(states)} frames of house {config.house} rendered")
    low = detector.predict(frames)
    class_ap = np.nan_to_num(np.asarray(metrics[round_index - 1]["ap50"], np.float64))
    positions = list(range(len(candidates)))

    rows = []
    for conf in confidences:
        preds = [_above(p, conf) for p in low]
        errors = frame_errors([preds[f] for f in candidates], [truths[f] for f in candidates])
        objects = np.array([len(truths[f]) for f in candidates], np.int64)
        all_f1 = f1_score([preds[f] for f in candidates], [truths[f] for f in candidates])
        ctx = ScoringContext(lattice, camera, states, preds, np.random.default_rng(seed),
                             truths=truths, class_ap=class_ap)
        values: list[tuple[str, float | None, float | None, np.ndarray]] = []
        for min_size, border in regions:
            d = frame_discrepancy(lattice, states, preds, camera,
                                  **paper_thresholds(camera.width, min_size, border)).frames
            values.append(("discrepancy", float(min_size), float(border), d))
        for name in ("count", "entropy", "random", "oracle"):
            values.append((name, None, None, score(name, ctx)))
        for name, size, edge, raw in values:
            v = np.asarray(raw, np.float64)[candidates]
            # Stage 1 itself: the highest scores, ties in the seeded order.
            top = stage_one(positions, v, [], pool, pool_factor=1, seed=seed)[0]
            rows.append({
                "score": name, "conf": conf, "min_size": size, "border": edge,
                "frames": len(candidates), "nonzero_fraction": float(np.mean(v > 0)),
                "spearman_errors": spearman(v, errors),
                "pool_errors_mean": float(errors[top].mean()),
                "all_errors_mean": float(errors.mean()),
                "pool_objects_mean": float(objects[top].mean()),
                "all_objects_mean": float(objects.mean()),
                "pool_empty_fraction": float(np.mean(objects[top] == 0)),
                "pool_f1": f1_score([preds[f] for f in candidates[top]],
                                    [truths[f] for f in candidates[top]]),
                "all_f1": all_f1,
                "top_errors_mean": float(errors[top[:top_a]].mean()),
            })
    return rows


STUDY_COLUMNS = ("nonzero_fraction", "spearman_errors", "pool_errors_mean", "top_errors_mean",
                  "all_errors_mean", "pool_objects_mean", "pool_empty_fraction", "pool_f1",
                  "all_f1")
