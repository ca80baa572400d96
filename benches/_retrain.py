"""What the retraining benches share: a detector that starts from the shipped initial weights,
and Algorithm 1's RETRAIN of it on a YOLO dataset, scored on a suite house's static held-out
set."""

from __future__ import annotations

import json
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np


def run_config(run_dir: Path):
    """The :class:`eal.config.RunConfig` a finished run's ``config.json`` holds."""
    from eal.config import RunConfig

    return RunConfig.from_dict(json.loads((Path(run_dir) / "config.json").read_text()))


def shipped_detector(config, workdir: Path):
    """A :class:`eal.detector.Detector` of ``config`` (a ``DetectorConfig`` of the quick
    preset's pretraining recipe) whose initial weights, those every retrain starts from, are
    the shipped detector's, as a run gets them (:func:`eal.pretraining.suite_detector`: the
    cached copy of the shipped file), with its pretraining set for rehearsal."""
    from eal.pretraining import suite_detector

    det = suite_detector(config, Path(workdir), progress=lambda line: None)
    if det.provenance.get("source") not in ("shipped", "cache"):
        raise SystemExit(f"bench: the configuration's initial detector is not the shipped "
                         f"one ({det.provenance})")
    return det


def retrain_and_score(run, data_yaml: Path, *, seed: int | None = None,
                      freeze: int | None = None, epochs: int | None = None
                      ) -> tuple[float, np.ndarray, float]:
    """Retrains the shipped detector on ``data_yaml`` with ``run``'s detector settings (each
    of ``seed``, ``freeze``, ``epochs`` overrides its own when given) and scores it on the
    run house's static held-out set: ``(mAP50, AP50 per class as float (C,) with NaN for a
    class absent from the set, retrain seconds)``."""
    from eal.envs.suite import static_eval_set

    det_cfg = run.detector
    config = replace(det_cfg, seed=det_cfg.seed if seed is None else seed,
                     retrain_freeze=det_cfg.retrain_freeze if freeze is None else freeze,
                     retrain_epochs=det_cfg.retrain_epochs if epochs is None else epochs)
    evals = static_eval_set(run.house, run.eval_frames, det_cfg.image_size)
    with tempfile.TemporaryDirectory(prefix="eal-retrain-bench-") as work:
        det = shipped_detector(config, Path(work))
        started = time.perf_counter()
        det.retrain(Path(data_yaml), "bench")
        seconds = time.perf_counter() - started
        metrics = det.evaluate(list(evals.frames), evals.labels)
    return float(metrics.map50), np.asarray(metrics.ap50, np.float64), seconds
