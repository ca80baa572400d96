"""The suite's initial detector: pretraining (``eal pretrain``), its model card, and the
weights shipped inside the package.

The paper adapts a YOLOv5 that already detects (COCO weights, fine-tuned on 64 pretraining
houses x 100 frames). No COCO weights can be had offline, so eal pretrains its initial
detector from scratch on the suite's pretraining houses. The quick preset's detector is
shipped with the package (``eal/weights/``, with its model card); a run uses it when the
card matches the installed suite and the run's detector configuration, and otherwise
pretrains with the same recipe. Every run says which happened (its log and
``config.json``'s ``initial_detector``).

A model card (``card.json``, format ``eal-model-card/1``) records what the weights are: the
suite version, the pretraining houses and their layout fingerprints, the class names, every
training setting, the wall time and machine, and mAP50 on the static held-out set of each
adaptation house.
"""

from __future__ import annotations

import os
import shutil
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, replace
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import numpy as np

from eal.cards import CARD_FORMAT, card_beside, describe
from eal.detector import (
    Detector,
    DetectorConfig,
    PretrainingSet,
    cache_dir,
    file_sha256,
    write_yolo_dataset,
)
from eal.detector.weights import SUFFIX
from eal.envs.suite import (
    ADAPTATION_HOUSES,
    PRETRAINING_HOUSES,
    SUITE_VERSION,
    house_fingerprint,
    static_eval_set,
    suite_class_names,
    suite_env,
)
from eal.errors import InputError
from eal.files import read_json, write_json
from eal.machine import machine_info

__all__ = [
    "SHIPPED_DIR",
    "PretrainResult",
    "card_problems",
    "evaluate_on_suite",
    "find_shipped",
    "frames_dataset",
    "initial_detector",
    "pretrain",
    "pretraining_dataset",
    "suite_detector",
]

SHIPPED_DIR = Path(__file__).parent / "weights"
"""Where the package keeps its pretrained detectors: ``NAME.safetensors`` beside
``NAME.json``."""


def frames_dataset(key: str, houses: Sequence[int], open_env: Callable[[int], Any],
                   class_names: Sequence[str], frames_per_house: int, seed: int = 0,
                   min_objects: int = 0, progress: Callable[[str], None] | None = None
                   ) -> PretrainingSet:
    """A pretraining set named ``key`` that writes itself into a folder and returns its
    ``data.yaml``:
    ``frames_per_house`` random reachable frames of each house with their labels; a frame
    with fewer than ``min_objects`` labelled objects is redrawn, up to 20 times. Frames are
    written house by house (never all held in memory); a folder whose ``complete.json``
    holds ``key`` is reused. Any backend's houses: ``open_env(house)`` opens one as a
    context manager (an :class:`eal.envs.Environment`), and its draws are seeded by
    ``(seed, house)``."""
    houses = [int(h) for h in houses]

    def make(root: Path) -> Path:
        root = Path(root)
        marker = root / "complete.json"
        if marker.exists() and read_json(marker).get("key") == key:
            return root / "data.yaml"
        names = list(class_names)
        started = time.perf_counter()
        for done, house in enumerate(houses):
            frames, truths = [], []
            with open_env(house) as env:
                rng = np.random.default_rng([seed, house])
                states = env.lattice.reachable_states()
                for _ in range(frames_per_house):
                    for _try in range(20):
                        obs = env.teleport(int(states[rng.integers(len(states))]))
                        truth = env.ground_truth()
                        if len(truth) >= min_objects:
                            break
                    frames.append(obs.rgb)
                    truths.append(truth)
            write_yolo_dataset(root, frames, truths, names,
                               names=[f"h{house:04d}-{k:04d}" for k in range(len(frames))])
            if progress is not None:
                elapsed = time.perf_counter() - started
                left = elapsed / (done + 1) * (len(houses) - done - 1)
                progress(f"pretraining frames: house {done + 1}/{len(houses)} "
                         f"({elapsed:.0f} s, ~{left:.0f} s left)")
        data = write_yolo_dataset(root, [], [], names)
        write_json(marker, {"key": key, "frames": len(houses) * frames_per_house})
        return data

    return PretrainingSet(key, make)


def pretraining_dataset(houses: int, frames_per_house: int, image_size: int, seed: int = 0,
                        min_objects: int = 0,
                        progress: Callable[[str], None] | None = None) -> PretrainingSet:
    """The embedded suite's pretraining set (:func:`frames_dataset`): ``frames_per_house``
    random frames of each of the first ``houses`` pretraining houses (paper: 100 frames in
    each of 64 houses). Its ``key`` names the set with the houses' layout
    fingerprints, so that a generator change is a cache miss, never stale weights."""
    if not 0 <= houses <= len(PRETRAINING_HOUSES):
        raise InputError(f"pretraining: houses must be in [0, {len(PRETRAINING_HOUSES)}], got "
                         f"{houses}")
    layouts = ",".join(house_fingerprint(h) for h in PRETRAINING_HOUSES[:houses])
    key = f"{SUITE_VERSION}:{houses}:{frames_per_house}:{seed}:{min_objects}:{layouts}"
    return frames_dataset(key, PRETRAINING_HOUSES[:houses],
                          lambda house: suite_env(house, image_size=image_size),
                          suite_class_names(), frames_per_house, seed, min_objects, progress)


def _dataset_for(config: DetectorConfig, progress: Callable[[str], None] | None = None):
    return pretraining_dataset(config.pretrain_houses, config.pretrain_frames,
                               config.image_size, config.seed, config.pretrain_min_objects,
                               progress=progress)


def _pretraining_settings(config: DetectorConfig) -> dict[str, Any]:
    """The settings that made the weights (not the adaptation's or the detection's)."""
    return {k: v for k, v in asdict(config).items()
            if not k.startswith("retrain_") and k not in ("conf", "nms_iou")}


def _fingerprints(houses: Sequence[int]) -> dict[str, str]:
    """The installed suite's layout fingerprint of each house, keyed as a card keys them."""
    return {str(h): house_fingerprint(h) for h in houses}


def card_problems(card: dict[str, Any], key: str) -> list[str]:
    """Why a model card does not describe the weights that the configuration of cache key
    ``key`` (:meth:`DetectorConfig.key`) would pretrain on the installed suite (empty: it
    does)."""
    problems = []
    if card.get("format") != CARD_FORMAT:
        problems.append(f"card format {card.get('format')!r} is not {CARD_FORMAT!r}")
    if card.get("suite_version") != SUITE_VERSION:
        problems.append(f"suite version {card.get('suite_version')!r} is not the installed "
                        f"{SUITE_VERSION!r}")
    fingerprints = card.get("fingerprints")
    houses = card.get("pretraining_houses")
    if (not isinstance(fingerprints, dict) or not isinstance(houses, list)
            or not all(isinstance(h, int) and h in PRETRAINING_HOUSES for h in houses)
            or fingerprints != _fingerprints(houses)):
        problems.append("its pretraining houses' layout fingerprints are not the installed "
                        "suite's")
    if card.get("class_names") != suite_class_names():
        problems.append("its class names are not the suite's")
    if card.get("key") != key:
        problems.append(f"it was trained with other settings (key {card.get('key')!r}, this "
                        f"configuration's is {key!r})")
    return problems


def find_shipped(key: str) -> tuple[Path | None, str]:
    """The shipped weights for the configuration of cache key ``key`` (or None) and a
    sentence saying why or why not.

    A shipped file is used only when its card matches the installed suite and this
    configuration (:func:`card_problems`) and the weights' SHA-256 is the card's."""
    cards = sorted(SHIPPED_DIR.glob("*.json")) if SHIPPED_DIR.is_dir() else []
    reasons = []
    for card_path in cards:
        try:
            card = read_json(card_path)
        except (OSError, ValueError) as err:
            reasons.append(f"{card_path.name}: unreadable card ({err})")
            continue
        if not isinstance(card, dict):
            reasons.append(f"{card_path.name}: not a model card")
            continue
        problems = card_problems(card, key)
        weights = card_path.with_suffix(SUFFIX)
        if not problems:
            if not weights.is_file():
                problems.append(f"{weights.name} is missing")
            elif file_sha256(weights) != card.get("sha256"):
                problems.append(f"{weights.name}'s SHA-256 is not the card's (a damaged file)")
        if not problems:
            return weights, f"shipped weights {weights.name} (card: suite {SUITE_VERSION})"
        reasons.append(f"{card_path.name}: {'; '.join(problems)}")
    if not cards:
        return None, "no weights are shipped with this installation"
    return None, "no shipped weights match (" + " | ".join(reasons) + ")"


def initial_detector(config: DetectorConfig, class_names: Sequence[str], workdir: Path,
                     pretraining_set: Callable[[Path], Path],
                     progress: Callable[[str], None] = print, *,
                     shipped: Callable[[str], tuple[Path | None, str]] | None = None
                     ) -> Detector:
    """A run's initial detector, made the one way every backend makes it: a weights file
    that ``eal pretrain`` wrote (its card beside it) is used as it is; otherwise
    :meth:`eal.Detector.pretrain` (the cache, else ``shipped`` weights, else a pretraining
    on ``pretraining_set``, cached). ``detector.provenance`` says which, and why."""
    if config.model.endswith((".pt", SUFFIX)) and config.pretrain_epochs > 0:
        card = card_beside(Path(config.model))
        if card is not None:
            progress(f"initial detector: {config.model} is an eal pretrain output "
                     f"({describe(card)}): used as it is, not pretrained again")
            config = replace(config, pretrain_epochs=0)
    detector = Detector(config, list(class_names), Path(workdir), progress=progress)
    detector.pretrain(pretraining_set, progress, shipped=shipped)
    return detector


def suite_detector(config: DetectorConfig, workdir: Path,
                   progress: Callable[[str], None] = print) -> Detector:
    """The initial detector of ``config`` on the embedded suite (:func:`initial_detector`
    with the suite's pretraining set and its shipped weights)."""
    return initial_detector(config, suite_class_names(), workdir,
                            _dataset_for(config, progress), progress, shipped=find_shipped)


@dataclass(frozen=True)
class PretrainResult:
    """What :func:`pretrain` made: the weights, the model card (a dict) and its path."""

    weights: Path
    card: dict[str, Any]
    card_path: Path


def evaluate_on_suite(detector: Detector, frames_per_house: int,
                      houses: tuple[int, ...] = ADAPTATION_HOUSES,
                      progress: Callable[[str], None] | None = None) -> dict[str, Any]:
    """mAP50 of ``detector`` on the static held-out set of each house, and the fraction of
    held-out frames showing an object on which it predicts a box at its confidence."""
    per_house: dict[str, float] = {}
    with_box, showing = 0, 0
    size = detector.config.image_size
    for house in houses:
        evals = static_eval_set(house, frames_per_house, size)
        per_house[str(house)] = float(detector.evaluate(list(evals.frames), evals.labels).map50)
        shown = [k for k, gt in enumerate(evals.labels) if len(gt)]
        preds = detector.predict([evals.frames[k] for k in shown])
        with_box += sum(len(p) > 0 for p in preds)
        showing += len(shown)
        if progress is not None:
            progress(f"held-out house {house}: mAP50 {per_house[str(house)]:.3f}")
    values = list(per_house.values())
    return {"frames_per_house": frames_per_house, "map50": per_house,
            "mean_map50": float(np.mean(values)) if values else float("nan"),
            "fraction_with_box": with_box / showing if showing else float("nan"),
            "conf": detector.config.conf}


def pretrain(config: DetectorConfig, *, out: str | os.PathLike | None = None,
             eval_frames: int = 200, evaluate: bool = True, curve_every: int = 0,
             progress: Callable[[str], None] = print) -> PretrainResult:
    """Pretrains the suite's initial detector of ``config`` (or reuses the cached one),
    writes its model card and returns both.

    Training is resumable: an interrupted call, called again with the same configuration,
    continues from the last finished epoch (from eal's own tensors-only checkpoint,
    :mod:`eal.detector.training`; the random streams restart, so a resumed training is not
    bit-equal to an uninterrupted one). The weights and card land in the cache
    (``$EAL_CACHE/detectors/KEY/``) and, with ``out``, are copied there as
    ``OUT/initial.safetensors`` and ``OUT/card.json`` (``--model OUT/initial.safetensors``
    runs with them).

    Args:
        config: the detector and its pretraining settings (model, image size, houses, frames
            per house, epochs, lr, batch, device, seed, ...).
        eval_frames: frames of each adaptation house's static held-out set in the card.
        evaluate: measure mAP50 on the adaptation houses (the card's ``eval``).
        curve_every: keep a checkpoint every this many epochs and write the learning curve
            (mean held-out mAP50 against training time) into the card; 0: no curve.
    """
    if isinstance(eval_frames, bool) or not isinstance(eval_frames, int) or eval_frames < 1:
        raise InputError(f"pretrain: eval_frames must be an int >= 1, got {eval_frames!r}")
    if isinstance(curve_every, bool) or not isinstance(curve_every, int) or curve_every < 0:
        raise InputError(f"pretrain: curve_every must be an int >= 0, got {curve_every!r}")
    if config.pretrain_epochs < 1 or config.pretrain_frames < 1 or config.pretrain_houses < 1:
        raise InputError("pretrain: pretrain_houses, pretrain_frames and pretrain_epochs must "
                         "each be >= 1")
    if curve_every:
        config = replace(config, pretrain_save_period=curve_every)
    detector = Detector(config, suite_class_names(), cache_dir() / "work", progress=progress)
    weights = detector.pretrain(_dataset_for(config, progress), progress)
    folder = weights.parent
    log = detector.training_log(folder)
    card: dict[str, Any] = {
        "format": CARD_FORMAT,
        "key": detector.key,
        "suite_version": SUITE_VERSION,
        "pretraining_houses": list(PRETRAINING_HOUSES[:config.pretrain_houses]),
        "fingerprints": _fingerprints(PRETRAINING_HOUSES[:config.pretrain_houses]),
        "class_names": suite_class_names(),
        "model": config.model,
        "image_size": config.image_size,
        "settings": {**_pretraining_settings(config),
                     **detector.train_settings(config.pretrain_epochs, config.pretrain_lr,
                                               config.pretrain_mosaic)},
        "epochs": log,
        "wall_time_s": float(log[-1]["elapsed_s"]) if log else None,
        "machine": machine_info(config.device),
        "sha256": file_sha256(weights),
        "created": datetime.now(timezone.utc).isoformat(timespec="seconds"),
    }
    if evaluate:
        progress(f"evaluating on the adaptation houses ({eval_frames} held-out frames each)")
        card["eval"] = evaluate_on_suite(detector, eval_frames, progress=progress)
        progress(f"mean mAP50 over {len(ADAPTATION_HOUSES)} adaptation houses: "
                 f"{card['eval']['mean_map50']:.3f}; a box on "
                 f"{card['eval']['fraction_with_box']:.0%} of frames showing an object")
    if curve_every:
        card["curve"] = _learning_curve(detector, folder, log, eval_frames, progress,
                                        final=card.get("eval"))
    card_path = folder / "card.json"
    write_json(card_path, card)
    if out is not None:
        out = Path(out)
        if out.exists() and not out.is_dir():
            raise InputError(f"pretrain: --out {str(out)!r} is a file, not a folder")
        out.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(weights, out / f"initial{SUFFIX}")
        write_json(out / "card.json", card)
        progress(f"wrote {out / f'initial{SUFFIX}'} and {out / 'card.json'}")
    return PretrainResult(weights, card, card_path)


def _learning_curve(detector: Detector, folder: Path, log: list[dict], eval_frames: int,
                    progress: Callable[[str], None],
                    final: dict[str, Any] | None = None) -> list[dict[str, Any]]:
    """Mean held-out mAP50 of every kept checkpoint (``epochN.safetensors``) and of the final
    weights (``final``: their evaluation when already made), against the training time at
    which each was saved."""
    elapsed = {int(e["epoch"]): float(e["elapsed_s"]) for e in log}
    final_weights = detector.weights
    points = []
    checkpoints = sorted(folder.glob(f"train/weights/epoch*{SUFFIX}"),
                         key=lambda p: int(p.stem.removeprefix("epoch")))
    last_epoch = int(log[-1]["epoch"]) if log else 0
    kept = [p for p in checkpoints if int(p.stem.removeprefix("epoch")) + 1 < last_epoch]
    for path in [*kept, final_weights]:
        epoch = int(path.stem.removeprefix("epoch")) + 1 if path != final_weights \
            else last_epoch
        if path == final_weights and final is not None:
            result = final
        else:
            detector.load(path)
            result = evaluate_on_suite(detector, eval_frames)
        points.append({"epoch": epoch, "elapsed_s": elapsed.get(epoch),
                       "mean_map50": result["mean_map50"], "map50": result["map50"]})
        progress(f"learning curve: epoch {epoch}: mean mAP50 {result['mean_map50']:.3f}")
    detector.load(final_weights)
    return points


