"""The detector: building, pretraining (cached), retraining from the initial weights,
prediction with class probabilities, and evaluation."""

from __future__ import annotations

import json
import shutil
from collections.abc import Callable, Sequence
from dataclasses import replace
from pathlib import Path

import numpy as np

from eal.detections import Detections
from eal.detector.adaptation import absent_class_loss, absent_classes_note, adapt, class_rows
from eal.detector.architecture import architecture_of, build_network
from eal.detector.cache import cache_dir
from eal.detector.config import DetectorConfig, resolve_device, torch_device
from eal.detector.pseudo_labels import InitialPredictions, classes_found, with_pseudo_labels
from eal.detector.rehearsal import with_rehearsal
from eal.detector.training import AbsentClasses, train
from eal.detector.ultralytics_glue import (
    TRAIN_AUGMENTATION,
    channels_last_on_cpu,
    epoch_log,
    epoch_losses,
    inference_network,
    keep_threads,
    prepare_ultralytics,
    skip_validation,
)
from eal.detector.weights import (
    SUFFIX,
    load_network,
    network_state,
    read_weights,
    write_weights,
)
from eal.envs.protocol import GroundTruth, as_rgb
from eal.errors import EalError, InputError
from eal.files import write_json
from eal.progress import batch_starts

__all__ = ["Detector"]


class Detector:
    """A YOLO detector with the paper's training protocol.

    Args:
        config: the training configuration.
        class_names: the detector's classes (label ids index this list).
        workdir: where training runs write (weights, ultralytics logs).
    """

    def __init__(self, config: DetectorConfig, class_names: Sequence[str], workdir: Path,
                 progress: Callable[[str], None] | None = None) -> None:
        if not class_names:
            raise InputError("detector: no class names")
        prepare_ultralytics()
        config.check_model()
        device, note = resolve_device(config.device)
        if note and progress is not None:
            progress(f"detector: {note}")
        self.config = replace(config, device=device)
        self.class_names = list(class_names)
        self.workdir = Path(workdir)
        self.workdir.mkdir(parents=True, exist_ok=True)
        self.progress = progress
        self._net = None
        self._predictor_net = None
        self.architecture: dict | None = None
        self.weights: Path | None = None
        self.initial_weights: Path | None = None
        self.retrained_weights: Path | None = None
        # The class names the last retrain distilled (None: it distilled none by option).
        self.distilled_classes: list[str] | None = None
        self._pretraining_set: Callable[[Path], Path] | None = None
        self._pretraining_yaml: Path | None = None
        self.key: str | None = None
        self.provenance: dict = {}
        # predict()'s batch, sized for the device once: predict runs every step, and asking
        # CUDA for its free memory each time is work for nothing (free memory also reads lower
        # after a training, whose blocks torch keeps cached for reuse).
        self._device_batch: int | None = None

    # ----------------------------------------------------------------- weights

    def build(self) -> Path:
        """The initial model as an eal weights file in the work folder: the given weights
        file as it is (``.safetensors``, or a tensors-only ``.pt``), or the yaml's network,
        randomly initialised from the configuration's seed."""
        import torch

        out = self.workdir / f"built{SUFFIX}"
        if self.config.model.endswith((".pt", SUFFIX)):
            given = read_weights(self.config.model)  # checked before anything is copied
            if self.config.model.endswith(SUFFIX):
                shutil.copyfile(self.config.model, out)
                return out
            return write_weights(out, given.state, given.architecture, self.class_names)
        torch.manual_seed(self.config.seed)
        arch = architecture_of(self.config.model)
        net = build_network(arch, len(self.class_names), self.class_names)
        return write_weights(out, network_state(net), arch, self.class_names)

    def use_pretraining_set(self, make_dataset: Callable[[Path], Path]) -> str:
        """Names the data this detector starts from: its :attr:`key` (configuration, class
        names and, for a :class:`eal.detector.PretrainingSet`, the set's own key) and the set
        rehearsal samples (written only when first needed). Returns the key."""
        from eal.detector.dataset import PretrainingSet

        data_key = make_dataset.key if isinstance(make_dataset, PretrainingSet) else ""
        self.key = self.config.key(self.class_names, data_key)
        self._pretraining_set = make_dataset
        return self.key

    def pretrain(self, make_dataset: Callable[[Path], Path],
                 progress: Callable[[str], None] | None = None, *,
                 shipped: Callable[[str], tuple[Path | None, str]] | None = None) -> Path:
        """The initial weights of this configuration, cached by :meth:`DetectorConfig.key`.

        In order: the cached weights (when their SHA-256 is the one recorded beside them);
        else the weights ``shipped(key)`` offers (the package's own, see :mod:`eal.pretraining`);
        else a pretraining now, in the cache folder, resumed from its last finished epoch
        when an earlier one was interrupted. :attr:`provenance` says which, and why.

        Args:
            make_dataset: the pretraining set (a :class:`eal.detector.PretrainingSet`, whose
                ``key`` names the data, part of the detector's key), or any function writing a
                YOLO dataset into the given folder and returning its ``data.yaml`` (called
                only when training; its data then go unnamed).
            shipped: given the key, returns prebuilt weights (or None) and why.

        Returns:
            The cached initial weights, also loaded as the current model.
        """
        from eal.detector.initial import resolve_initial_weights

        return resolve_initial_weights(self, make_dataset, progress, shipped=shipped)

    @staticmethod
    def training_log(folder: Path) -> list[dict]:
        """The per-epoch log of the training in ``folder/train`` (epoch, losses, elapsed
        seconds across resumes), as :meth:`pretrain` wrote it."""
        return epoch_log(Path(folder) / "train" / "epochs.jsonl")

    def train_settings(self, epochs: int, lr: float,
                       mosaic: float = TRAIN_AUGMENTATION["mosaic"]) -> dict:
        """The ultralytics arguments of an eal training (for model cards)."""
        return {"epochs": epochs, "lr0": lr, "optimizer": "SGD", "imgsz": self.config.image_size,
                "batch": self.config.batch, "amp": False, "workers": 0, "deterministic": True,
                "close_mosaic": max(0, min(10, epochs // 4)),
                **TRAIN_AUGMENTATION, "mosaic": float(mosaic)}

    def load(self, weights: Path) -> None:
        """Loads an eal weights file (:mod:`eal.detector.weights`: tensors only, never a
        pickle) as the current model."""
        weights = Path(weights)
        read = read_weights(weights)
        if len(read.class_names) != len(self.class_names):
            raise InputError(f"detector: {str(weights)!r} has {len(read.class_names)} classes, "
                             f"the run has {len(self.class_names)}")
        self.architecture = read.architecture
        self._install(load_network(read, self.class_names))
        self.weights = weights

    def _install(self, net) -> None:
        # On its device once, here: predict() runs every step and must not move it again.
        self._net = net.to(torch_device(self.config.device)).eval()
        self._predictor_net = inference_network(self._net)

    def set_state(self, state: dict) -> None:
        """Copies a state dict (``name -> tensor``, this network's names and shapes) into the
        current model and rebuilds its inference copy."""
        if self._net is None:
            raise EalError("detector: no model loaded")
        try:
            self._net.load_state_dict(state, strict=True)
        except RuntimeError as err:
            raise InputError(f"detector: the weights do not fit the network: {err}") from err
        self._install(self._net)

    def retrain(self, data_yaml: Path, tag: str,
                unlabelled: Sequence[np.ndarray] = ()) -> Path:
        """Trains from the initial weights on a YOLO dataset, then adapts: with
        ``retrain_interpolation`` alpha below 1 the result is ``(1 - alpha)`` initial plus
        ``alpha`` retrained weights (:mod:`eal.detector.adaptation`). Loads the adapted
        weights and returns their file; :attr:`retrained_weights` is the retrain's own.

        ``unlabelled``: uint8 ``(H, W, 3)`` RGB frames of the house no annotation labels
        (the buffer's others), which ``retrain_pseudo_labels`` draws from
        (:mod:`eal.detector.pseudo_labels`); unused without it."""
        if self.initial_weights is None:
            raise EalError("detector: pretrain() (or load initial weights) before retrain()")
        initial = read_weights(self.initial_weights)
        data_yaml = annotations = Path(data_yaml)
        cfg = self.config
        if cfg.retrain_rehearsal > 0:
            data_yaml = with_rehearsal(self, annotations, tag)
        # One pass of the initial detector over the unannotated frames serves both its uses.
        predictions = InitialPredictions(self, initial, unlabelled, min(
            cfg.conf, cfg.retrain_pseudo_label_conf))
        if cfg.retrain_pseudo_labels > 0:
            data_yaml = with_pseudo_labels(self, data_yaml, annotations, unlabelled, tag,
                                           predictions)
        missing, loss = absent_class_loss(cfg, len(self.class_names), data_yaml, lambda c: (
            classes_found(predictions, c, cfg.retrain_distill_min_frames)))
        distilled = loss.classes if loss is not None and loss.loss == "distill" else None
        self.distilled_classes = (None if distilled is None else
                                  [self.class_names[c] for c in distilled])
        retrained = self.train_from(initial, data_yaml, cfg.retrain_epochs, cfg.retrain_lr, tag,
                                     warmup_epochs=cfg.retrain_warmup_epochs,
                                     nominal_batch=cfg.retrain_nominal_batch,
                                     freeze=cfg.retrain_freeze, absent=loss)
        self.retrained_weights = retrained
        if missing and self.progress is not None:
            self.progress(f"  {tag}: " + absent_classes_note(
                missing, self.class_names, cfg,
                len(distilled) if cfg.retrain_distill_min_frames else None))
        absent = missing if cfg.retrain_restore_absent_classes else []
        adapted = adapt(initial, retrained, cfg.retrain_interpolation,
                        class_rows(self._net) if absent else [], absent, self.class_names)
        self.load(adapted)
        return adapted

    def pretraining_yaml(self) -> Path:
        """The pretraining set's ``data.yaml``, rehearsal's pool, written (cached) on first use."""
        if self._pretraining_yaml is None:
            if self._pretraining_set is None or self.key is None:
                raise EalError("detector: rehearsal needs the pretraining set: build the "
                               "detector with pretrain()")
            self._pretraining_yaml = self._pretraining_set(
                cache_dir() / "datasets" / f"pretrain-{self.key}")
        return self._pretraining_yaml

    def train_from(self, init, data_yaml: Path, epochs: int, lr: float, tag: str,
                   warmup_epochs: float = 3.0, nominal_batch: int = 64, freeze: int = 0,
                   mosaic: float = TRAIN_AUGMENTATION["mosaic"], *,
                   project: Path | None = None, resume: bool = False,
                   save_period: int = 0, absent: AbsentClasses | None = None) -> Path:
        """One ultralytics training (:func:`eal.detector.training.train`) into
        ``project/tag`` (default: ``workdir/train/tag``) from ``init`` (read weights; None:
        the configuration's yaml, randomly initialised); returns its
        ``last.safetensors``. With ``resume``, an unfinished training found there continues
        from its last epoch; a finished one is returned as it is. ``absent``: what the
        classification loss does with classes no frame shows (None: ultralytics' own loss)."""
        import time

        from eal.detector.training import LAST

        project = Path(project) if project is not None else self.workdir / "train"
        run_dir = project / tag
        last = run_dir / "weights" / LAST
        done = run_dir / "finished.json"
        log = run_dir / "epochs.jsonl"
        if resume and done.exists() and last.exists():
            return last
        resuming = resume and (run_dir / "weights" / "resume.safetensors").exists()
        if not resuming:
            log.unlink(missing_ok=True)
        arch = init.architecture if init is not None else architecture_of(self.config.model)
        earlier = epoch_log(log) if resuming else []
        offset = float(earlier[-1]["elapsed_s"]) if earlier else 0.0
        started = time.perf_counter()
        report = self.progress

        def epoch_done(trainer) -> None:
            elapsed = offset + time.perf_counter() - started
            epoch, total = trainer.epoch + 1, trainer.epochs
            losses = epoch_losses(trainer)
            if resume:
                run_dir.mkdir(parents=True, exist_ok=True)
                with open(log, "a") as fh:
                    fh.write(json.dumps({"epoch": epoch, "elapsed_s": round(elapsed, 2),
                                         "loss": losses}) + "\n")
            if report is not None:
                done_here = epoch - (trainer.start_epoch or 0)
                left = (time.perf_counter() - started) / max(done_here, 1) * (total - epoch)
                loss = ", ".join(f"{n} {v:.3f}" for n, v in losses.items())
                report(f"  {tag}: epoch {epoch}/{total} ({loss}; {elapsed:.0f} s, "
                       f"~{left:.0f} s left)")

        settings = self.train_settings(epochs, lr, mosaic)
        augmentation = {k: settings[k] for k in TRAIN_AUGMENTATION}
        if resuming and report is not None:
            report(f"  {tag}: resuming the interrupted training in {run_dir}")
        args = dict(
            epochs=epochs, imgsz=settings["imgsz"], batch=settings["batch"], lr0=lr,
            optimizer="SGD", device=self.config.device, workers=0, val=False, plots=False,
            amp=False, seed=self.config.seed, deterministic=True, verbose=False,
            pretrained=True, close_mosaic=settings["close_mosaic"],
            warmup_epochs=warmup_epochs, nbs=nominal_batch, freeze=freeze or None,
            save_period=save_period if save_period > 0 else -1, **augmentation)
        last = train(architecture=arch, class_names=self.class_names,
                     start=init.state if init is not None else None, data_yaml=data_yaml,
                     project=project, tag=tag, args=args, resume=resuming,
                     absent=absent,
                     callbacks={"on_pretrain_routine_start": [keep_threads],
                                "on_pretrain_routine_end": [skip_validation,
                                                            channels_last_on_cpu],
                                "on_train_epoch_end": [epoch_done]})
        if resume:
            write_json(done, {"epochs": epochs})
        return last

    # ----------------------------------------------------------------- inference

    def predict_batch(self) -> int:
        """Frames per forward pass on this detector's device: 16 on a CPU; on a GPU, what a
        quarter of its free memory holds at about 40 float32 activations of the input's
        size per frame (a yolov5s at 640 px needs less), between 1 and 256."""
        import torch

        device = torch_device(self.config.device)
        if device.type != "cuda":
            return 16
        free, _total = torch.cuda.mem_get_info(device)
        per_frame = 40 * 3 * 4 * self.config.image_size ** 2
        return int(min(256, max(1, free // 4 // per_frame)))

    def predict(self, frames: Sequence[np.ndarray], conf: float | None = None,
                batch: int | None = None, forward: Callable | None = None
                ) -> list[Detections]:
        """Predictions of uint8 ``(H, W, 3)`` RGB frames, ``batch`` frames at a time (default:
        :meth:`predict_batch`, sized for the device on the first call); a bar shows progress
        when the frames take more than a few batches (the buffer's refresh after a retrain).

        Returns, per frame, :class:`Detections` with boxes in the frame's pixels and float32
        ``(N, C)`` class-probability vectors (the sigmoid class scores of the kept anchor,
        normalised to sum to one).

        ``forward``, when given, replaces the network: it maps the float32 ``(B, 3, S, S)``
        input batch (RGB in [0, 1]) to the head's raw ``(B, 4 + C, anchors)`` output, e.g. an
        exported model's runtime (:mod:`eal.export`); the same NMS and scaling apply.
        """
        import cv2
        import torch
        from ultralytics.utils.nms import non_max_suppression

        if self._net is None:
            raise EalError("detector: no model loaded")
        conf = self.config.conf if conf is None else conf
        net = self._predictor_net
        device = next(net.parameters()).device
        size = self.config.image_size
        nc = len(self.class_names)
        if batch is None:
            if self._device_batch is None:
                self._device_batch = self.predict_batch()
            batch = self._device_batch
        batch = int(batch)
        if batch < 1:
            raise InputError(f"predict: batch must be >= 1, got {batch}")
        out: list[Detections] = []
        for start in batch_starts(len(frames), batch, "predicting"):
            chunk = frames[start:start + batch]
            scales, tensors = [], []
            for rgb in chunk:
                rgb = as_rgb(rgb, "predict")
                h, w = rgb.shape[:2]
                scales.append((w / size, h / size))
                if (h, w) != (size, size):
                    rgb = cv2.resize(rgb, (size, size), interpolation=cv2.INTER_LINEAR)
                tensors.append(torch.from_numpy(np.ascontiguousarray(rgb)).permute(2, 0, 1))
            x = torch.stack(tensors).to(device).float().div_(255.0)
            with torch.no_grad():
                raw = net(x) if forward is None else torch.as_tensor(forward(x))
                raw = raw[0] if isinstance(raw, list | tuple) else raw
                kept, index = non_max_suppression(raw, conf, self.config.nms_iou, nc=nc,
                                                  max_det=300, return_idxs=True)
            for k, (det, idx) in enumerate(zip(kept, index, strict=True)):
                det = det.cpu().numpy()
                sx, sy = scales[k]
                boxes = det[:, :4] * np.array([sx, sy, sx, sy], np.float32)
                h, w = chunk[k].shape[:2]
                # Raw boxes may leave the image (an untrained head): keep them inside.
                np.clip(boxes, 0, np.array([w, h, w, h], np.float32), out=boxes)
                keep = idx.reshape(-1).long()
                probs = raw[k, 4:4 + nc, keep].transpose(0, 1).cpu().numpy().astype(np.float32)
                probs /= np.maximum(probs.sum(axis=1, keepdims=True), 1e-12)
                out.append(Detections(boxes, det[:, 5].astype(np.int64), det[:, 4], probs))
        return out

    def evaluate(self, frames: Sequence[np.ndarray], truths: Sequence[GroundTruth]):
        """mAP50 and per-class AP50 (:class:`eal.evaluation.DetectionMetrics`) on a labelled
        set, from predictions at confidence 0.001 (the usual evaluation threshold)."""
        from eal.evaluation import evaluate

        return evaluate(self.predict(frames, conf=0.001), truths, len(self.class_names))

    @property
    def detection_model(self):
        """The underlying ``ultralytics.nn.tasks.DetectionModel`` (for the feature encoder)."""
        if self._net is None:
            raise EalError("detector: no model loaded")
        return self._net
