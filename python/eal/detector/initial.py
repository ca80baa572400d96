"""Which initial weights a detector starts from, in order: the cached weights of its
configuration (checked against the SHA-256 recorded beside them), else the weights a
backend ships, else a pretraining now (cached, resumed after an interruption); what was
chosen, and why, is the detector's ``provenance``."""

from __future__ import annotations

import os
import shutil
from collections.abc import Callable
from pathlib import Path

from eal.detector.cache import cache_dir, file_sha256
from eal.detector.weights import SUFFIX, read_weights
from eal.files import read_json, write_json

__all__ = ["resolve_initial_weights"]


def _read_record(path: Path) -> dict:
    try:
        value = read_json(Path(path))
    except (OSError, ValueError):
        return {}
    return value if isinstance(value, dict) else {}


def resolve_initial_weights(detector, make_dataset: Callable[[Path], Path],
                            progress: Callable[[str], None] | None = None, *,
                            shipped: Callable[[str], tuple[Path | None, str]] | None = None
                            ) -> Path:
    """:meth:`eal.Detector.pretrain`'s policy for ``detector`` (see there); returns the
    cached initial weights, loaded as the detector's current model."""
    key = detector.use_pretraining_set(make_dataset)
    folder = cache_dir() / "detectors" / key
    cached = folder / f"initial{SUFFIX}"
    record = folder / "initial.json"
    say = progress or (lambda _line: None)
    provenance: dict = {"key": key, "weights": str(cached)}
    if cached.exists():
        recorded = _read_record(record)
        if recorded.get("sha256") == file_sha256(cached):
            provenance.update(source="cache", reason="cached by an earlier run",
                              trained_as=recorded.get("source"))
        else:
            say(f"cached detector {key} does not match its recorded SHA-256: replaced")
            cached.unlink()
    if not cached.exists():
        found, why = shipped(key) if shipped is not None else (None, "")
        if found is not None:
            weights, source = Path(found), "shipped"
            say(f"initial detector: {why}")
        elif detector.config.pretrain_epochs > 0 and detector.config.pretrain_frames > 0:
            if why:
                say(f"initial detector: {why}; pretraining instead")
            say(f"pretraining detector {key} (cached afterwards)")
            data = make_dataset(cache_dir() / "datasets" / f"pretrain-{key}")
            # A weights file given as the model is where pretraining starts.
            start = (read_weights(detector.config.model)
                     if detector.config.model.endswith((".pt", SUFFIX)) else None)
            weights = detector.train_from(start, data, detector.config.pretrain_epochs,
                                          detector.config.pretrain_lr, "train",
                                          nominal_batch=detector.config.pretrain_nominal_batch,
                                          mosaic=detector.config.pretrain_mosaic,
                                          project=folder, resume=True,
                                          save_period=detector.config.pretrain_save_period)
            source = "pretrained"
        else:
            # A weights file given as the model is the initial detector as it is.
            weights = detector.build()
            source = ("given" if detector.config.model.endswith((".pt", SUFFIX))
                      else "untrained")
        folder.mkdir(parents=True, exist_ok=True)
        tmp = cached.with_suffix(".tmp")
        shutil.copyfile(weights, tmp)
        os.replace(tmp, cached)
        write_json(record, {"sha256": file_sha256(cached), "source": source,
                            "reason": why or None, "from": str(weights)})
        provenance.update(source=source, reason=why or None)
    detector.provenance = provenance
    detector.initial_weights = cached
    detector.load(cached)
    return cached

