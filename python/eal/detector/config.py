"""What defines a detector's training (:class:`DetectorConfig`, its cache key) and which device
a detector runs on."""

from __future__ import annotations

import hashlib
import json
import math
import re
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

from eal.errors import InputError

__all__ = ["DetectorConfig", "resolve_device", "torch_device"]


_DEVICE = re.compile(r"cpu|mps|(cuda:)?\d+(,\d+)*")
PSEUDO_LABEL_MISSED = ("boxes", "distill")
"""The values of ``retrain_pseudo_label_missed``."""


def torch_device(device: str):
    """The ``torch.device`` of a resolved device setting (``"0,1"``: the first of them; the
    detector predicts on one device)."""
    import torch

    if device in ("cpu", "mps"):
        return torch.device(device)
    return torch.device(f"cuda:{device.removeprefix('cuda:').split(',')[0]}")


def resolve_device(device: str) -> tuple[str, str]:
    """The device a detector will use for ``device`` (a checked setting), and a note when it
    differs: a CUDA device on a machine without CUDA falls back to the CPU (said in the
    note), a CUDA index the machine lacks is an :class:`eal.InputError`."""
    import torch

    if device in ("cpu", "mps"):
        return device, ""
    indices = [int(i) for i in device.removeprefix("cuda:").split(",")]
    available = torch.cuda.device_count() if torch.cuda.is_available() else 0
    if available == 0:
        return "cpu", f"device {device!r} asked for, but this machine has no CUDA: using the CPU"
    missing = [i for i in indices if i >= available]
    if missing:
        raise InputError(f"detector: device {device!r} names CUDA device {missing[0]}, but "
                         f"this machine has {available} (0 to {available - 1})")
    return device, ""


@dataclass(frozen=True)
class DetectorConfig:
    """Everything that defines a detector's training.

    Attributes:
        model: a yaml name of ultralytics (``yolov5nu.yaml``, ``yolov5su.yaml``, ``yolov5mu.yaml``,
            ``yolov5lu.yaml``), a local model yaml, or a local weights file: eal's
            ``.safetensors`` or a tensors-only ``.pt`` (:mod:`eal.detector.weights`; an
            ultralytics ``.pt`` is converted once with ``eal convert-weights``).
        image_size: training and inference size in pixels.
        conf: the confidence threshold of the predictions (paper: 0.2).
        nms_iou: IoU threshold of NMS (YOLOv5's 0.45, which the paper's detector uses;
            ultralytics' own default is 0.7).
        pretrain_houses, pretrain_frames: frames per house (paper: 100 in each of 64 houses).
        pretrain_min_objects: redraw a random pretraining frame (up to 20 times) until it shows
            this many labelled objects (paper: 0, frames are plain random; the CPU preset uses 1
            so that a short pretraining from scratch sees objects in every frame).
        pretrain_epochs, pretrain_lr: paper: 50 epochs at 0.002 (from COCO weights; from
            scratch eal uses 0.01, see the presets).
        pretrain_nominal_batch: ultralytics' ``nbs`` for pretraining (its default: 64; the
            quick preset's 16 makes every batch an optimiser step, measured in
            docs/benchmarks.md).
        pretrain_mosaic: the probability that a pretraining image is a mosaic of four frames
            (ultralytics' ``mosaic``, its default and the paper's: 1.0; 0 turns it off; off
            for the last quarter of the epochs, at most 10, either way). The adaptation keeps
            1.0.
        pretrain_save_period: keep a checkpoint every this many epochs (0: only the last);
            ``eal pretrain --curve-every`` uses it for the learning curve. It does not change
            the weights, so it is not part of the cache key.
        retrain_epochs, retrain_lr: adaptation (paper: lr 0.02).
        retrain_warmup_epochs: ultralytics' warmup of the adaptation (its default: 3); with a
            few annotated frames there are few iterations, and the warmup's bias learning rate
            of 0.1 then dominates them, so the CPU preset turns it off.
        retrain_nominal_batch: ultralytics' ``nbs`` for the adaptation: gradients accumulate
            over ``nbs / batch`` batches (its default: 64).
        retrain_interpolation: the adaptation's weight-space interpolation alpha in
            ``(0, 1]``: the adapted detector is ``(1 - alpha) * initial + alpha * retrained``
            over every floating-point tensor (:mod:`eal.detector.adaptation`); 1 keeps the
            retrained weights as they are (the paper's protocol).
        retrain_rehearsal: rehearsal of the initial detector's own pretraining data: each
            retrain mixes in this many pretraining frames per annotated frame (0: none, the
            paper), a seeded sample drawn anew for each number of annotated frames
            (:mod:`eal.detector.rehearsal`).
        retrain_ignore_absent_classes: the adaptation's classification loss leaves out the
            classes that none of its training frames shows (False: every class learns from
            every frame, as in the paper, and a class the annotations miss learns only that
            it is never there). Its logits then change only through the layers it shares.
        retrain_distill_absent_classes: the adaptation's classification loss takes the
            initial detector's probabilities on each training batch as the targets of the
            classes none of its training frames shows, instead of 0 (learning without
            forgetting for those classes: :class:`eal.detector.training.AbsentClasses`);
            each batch costs one more forward pass. Excludes
            ``retrain_ignore_absent_classes``. False: as in the paper.
        retrain_distill_min_frames: with ``retrain_distill_absent_classes``, distil only the
            absent classes that the initial detector predicts (at ``conf``) on at least this
            many of the unannotated frames the retrain is offered (the buffer's others): the
            classes it finds in the house, rather than every class the training frames miss,
            most of which the house may not have. 0: every absent class.
        retrain_distill_background_only: with ``retrain_distill_absent_classes``, the initial
            detector's probabilities are the targets only away from the annotated objects
            (at the anchors the loss assigns none to); at an annotated object the target of 0
            stays, since the annotation says what the object is. False: everywhere.
        retrain_restore_absent_classes: after the retrain (and the interpolation), the
            head's per-class tensors of the classes that none of its training frames shows
            (annotated or rehearsed, the rule ``retrain_ignore_absent_classes`` uses) get back
            their initial values (:func:`eal.detector.adaptation.restore_classes`); the
            layers all classes share keep what the frames taught. False: as in the paper.
        retrain_pseudo_labels: pseudo-labels of the initial detector on the buffer's
            unannotated frames: each retrain adds up to this many such frames per annotated
            frame, chosen among those where the initial detector sees a class the
            annotations miss and labelled with every box it gives at
            ``retrain_pseudo_label_conf`` or more (0: none, the paper;
            :mod:`eal.detector.pseudo_labels`).
        retrain_pseudo_label_conf: the confidence a pseudo-label box needs, in ``(0, 1)``.
        retrain_pseudo_label_missed: what the pseudo-labelled frames say of the classes the
            annotations miss. ``"boxes"``: the initial detector's boxes of them, as of every
            class. ``"distill"``: none: the frames keep its boxes of the classes the
            annotations show, and the missed classes, still absent from the training set,
            take the initial detector's probabilities as their targets there as on every
            frame (``retrain_distill_absent_classes``, which it needs). Its confident mistakes
            of classes the house has no object of then enter as soft targets, not as objects.
        retrain_freeze: the first layers kept frozen in the adaptation (ultralytics'
            ``freeze``; 0: none, as in the paper; 10: a v5u backbone). The CPU preset freezes
            the backbone: a few dozen frames then refine the head without erasing the
            features that pretraining learnt (measured in docs/benchmarks.md).
        batch, device, seed: as ultralytics takes them.
    """

    model: str = "yolov5nu.yaml"
    image_size: int = 640
    conf: float = 0.2
    nms_iou: float = 0.45
    pretrain_houses: int = 64
    pretrain_frames: int = 100
    pretrain_min_objects: int = 0
    pretrain_epochs: int = 50
    pretrain_lr: float = 0.002
    pretrain_nominal_batch: int = 64
    pretrain_mosaic: float = 1.0
    pretrain_save_period: int = 0
    retrain_epochs: int = 50
    retrain_lr: float = 0.02
    retrain_warmup_epochs: float = 3.0
    retrain_nominal_batch: int = 64
    retrain_freeze: int = 0
    retrain_interpolation: float = 1.0
    retrain_rehearsal: float = 0.0
    retrain_ignore_absent_classes: bool = False
    retrain_restore_absent_classes: bool = False
    retrain_distill_absent_classes: bool = False
    retrain_distill_min_frames: int = 0
    retrain_distill_background_only: bool = False
    retrain_pseudo_labels: float = 0.0
    retrain_pseudo_label_conf: float = 0.5
    retrain_pseudo_label_missed: str = "boxes"
    batch: int = 16
    device: str = "cpu"
    seed: int = 0

    def __post_init__(self) -> None:
        checks = [
            ("image_size", self.image_size >= 32 and self.image_size % 32 == 0,
             "a multiple of 32, at least 32"),
            ("conf", 0.0 <= self.conf < 1.0, "in [0, 1)"),
            ("nms_iou", 0.0 < self.nms_iou <= 1.0, "in (0, 1]"),
            ("pretrain_houses", self.pretrain_houses >= 0, ">= 0"),
            ("pretrain_frames", self.pretrain_frames >= 0, ">= 0"),
            ("pretrain_min_objects", self.pretrain_min_objects >= 0, ">= 0"),
            ("pretrain_epochs", self.pretrain_epochs >= 0, ">= 0"),
            ("retrain_epochs", self.retrain_epochs >= 1, ">= 1"),
            ("pretrain_lr", 0 < self.pretrain_lr < math.inf, "finite and > 0"),
            ("retrain_lr", 0 < self.retrain_lr < math.inf, "finite and > 0"),
            ("batch", self.batch >= 1, ">= 1"),
            ("retrain_nominal_batch", self.retrain_nominal_batch >= 1, ">= 1"),
            ("pretrain_nominal_batch", self.pretrain_nominal_batch >= 1, ">= 1"),
            ("pretrain_mosaic", 0.0 <= self.pretrain_mosaic <= 1.0, "in [0, 1]"),
            ("pretrain_save_period", self.pretrain_save_period >= 0, ">= 0"),
            ("retrain_warmup_epochs", 0 <= self.retrain_warmup_epochs < math.inf,
             "finite and >= 0"),
            ("retrain_freeze", self.retrain_freeze >= 0, ">= 0"),
            ("retrain_interpolation", 0.0 < self.retrain_interpolation <= 1.0, "in (0, 1]"),
            ("retrain_rehearsal", 0.0 <= self.retrain_rehearsal <= 100.0, "in [0, 100]"),
            ("retrain_ignore_absent_classes", isinstance(self.retrain_ignore_absent_classes, bool),
             "true or false"),
            ("retrain_restore_absent_classes",
             isinstance(self.retrain_restore_absent_classes, bool), "true or false"),
            ("retrain_distill_absent_classes",
             isinstance(self.retrain_distill_absent_classes, bool), "true or false"),
            ("retrain_distill_min_frames",
             isinstance(self.retrain_distill_min_frames, int)
             and not isinstance(self.retrain_distill_min_frames, bool)
             and self.retrain_distill_min_frames >= 0, "an integer >= 0"),
            ("retrain_distill_background_only",
             isinstance(self.retrain_distill_background_only, bool), "true or false"),
            ("retrain_pseudo_labels", 0.0 <= self.retrain_pseudo_labels <= 100.0,
             "in [0, 100]"),
            ("retrain_pseudo_label_conf", 0.0 < self.retrain_pseudo_label_conf < 1.0,
             "in (0, 1)"),
            ("retrain_pseudo_label_missed", self.retrain_pseudo_label_missed in PSEUDO_LABEL_MISSED,
             " or ".join(repr(v) for v in PSEUDO_LABEL_MISSED)),
        ]
        for name, ok, want in checks:
            if not ok:
                raise InputError(f"detector: {name} must be {want}, got {getattr(self, name)!r}")
        if self.retrain_ignore_absent_classes and self.retrain_distill_absent_classes:
            # A class weight of 0 would cancel the distilled targets as well.
            raise InputError("detector: retrain_ignore_absent_classes and "
                             "retrain_distill_absent_classes exclude each other; set one")
        for name in ("retrain_distill_min_frames", "retrain_distill_background_only"):
            if getattr(self, name) and not self.retrain_distill_absent_classes:
                raise InputError(f"detector: {name} says how the absent classes are "
                                 f"distilled; set retrain_distill_absent_classes too")
        if self.retrain_pseudo_label_missed == "distill" and not (
                self.retrain_pseudo_labels > 0 and self.retrain_distill_absent_classes):
            raise InputError("detector: retrain_pseudo_label_missed = 'distill' leaves the "
                             "missed classes to the distillation on the pseudo-labelled "
                             "frames; set retrain_pseudo_labels above 0 and "
                             "retrain_distill_absent_classes too")
        if not _DEVICE.fullmatch(str(self.device)):
            raise InputError(f"detector: device must be 'cpu', 'mps', a CUDA index such as "
                             f"'0' or '0,1', or 'cuda:0'; got {self.device!r}")
        if not self.model.endswith((".yaml", ".yml", ".pt", ".safetensors")):
            raise InputError(f"detector: model must be a yaml name or a weights file "
                             f"(.safetensors, .pt), got {self.model!r}")
        if self.model.endswith((".pt", ".safetensors")) and not Path(self.model).is_file():
            raise InputError(f"detector: model {self.model!r}: the weights file does not exist")

    def check_model(self) -> None:
        """Raises :class:`eal.InputError` when ``model`` names no model yaml eal can build (a
        local yaml file checked by :func:`eal.detector.architecture.check_architecture`, or one
        that ultralytics ships). Imports ultralytics: called when a detector is built, not
        when a configuration is read."""
        if self.model.endswith((".pt", ".safetensors")):
            return
        from eal.detector.architecture import architecture_of
        from eal.detector.ultralytics_glue import prepare_ultralytics

        prepare_ultralytics()
        architecture_of(self.model)

    def key(self, class_names: Sequence[str], extra: str = "") -> str:
        """A hash naming the pretrained weights of this configuration (of the fields that
        pretraining reads, so that changing the adaptation keeps the cache)."""
        fields = {k: v for k, v in asdict(self).items()
                  if not k.startswith("retrain_")
                  and k not in ("conf", "nms_iou", "device", "pretrain_save_period")}
        # Trainings made before the setting existed had mosaic 1.0: their keys (the shipped
        # detector's among them) stay what they were.
        if fields["pretrain_mosaic"] == 1.0:
            del fields["pretrain_mosaic"]
        blob = json.dumps([fields, list(class_names), extra], sort_keys=True)
        return hashlib.sha256(blob.encode()).hexdigest()[:16]
