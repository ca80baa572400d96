"""The ultralytics YOLO detector, fully offline (docs/design.md §5).

- The initial model is built from a yaml name (``yolov5nu.yaml``, ``yolov5su.yaml``, ...:
  ultralytics builds the anchor-free "v5u" variants, not the paper's anchor-based YOLOv5) or
  loaded from a local ``.pt``, then pretrained on frames of the suite's pretraining houses and
  cached by its configuration, so every run of a sweep starts from the same weights.
- :meth:`Detector.retrain` always starts again from those initial weights (Algorithm 1).
- :meth:`Detector.predict` returns boxes, classes, scores and the per-box class-probability
  vectors that Entropy needs, from the raw head output kept by NMS.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import re
import shutil
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np

from eal._compat import hide_triton_without_gpu
from eal.detections import Detections
from eal.envs.protocol import GroundTruth, as_rgb
from eal.errors import EalError, InputError
from eal.store import write_json

__all__ = ["Detector", "DetectorConfig", "cache_dir", "check_weights_file", "file_sha256",
           "prepare_ultralytics", "resolve_device", "write_yolo_dataset"]

TRAIN_AUGMENTATION = {"mosaic": 1.0, "fliplr": 0.5, "scale": 0.5}
"""The augmentation of every eal training (ultralytics' names; its other defaults apply)."""


def cache_dir() -> Path:
    """Where pretrained detectors and datasets are cached (``$EAL_CACHE``, default
    ``~/.cache/eal``)."""
    return Path(os.environ.get("EAL_CACHE", Path.home() / ".cache" / "eal"))


def file_sha256(path: str | os.PathLike) -> str:
    """The SHA-256 of a file, hex (what eal records beside every weight file it caches)."""
    digest = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def prepare_ultralytics() -> None:
    """Makes ultralytics work offline; call before importing it.

    Sets ``YOLO_OFFLINE``, gives it a settings folder, places the TTF font its plotting
    checks for (matplotlib's DejaVu Sans, under the name it looks up) so that nothing reaches
    the network, and hides triton on machines without a GPU (see ``eal._compat``).
    """
    os.environ.setdefault("YOLO_OFFLINE", "1")
    os.environ.setdefault("YOLO_VERBOSE", "False")
    config = Path(os.environ.setdefault("YOLO_CONFIG_DIR", str(cache_dir() / "ultralytics")))
    fonts = config / "Ultralytics"
    fonts.mkdir(parents=True, exist_ok=True)
    import matplotlib

    source = Path(matplotlib.__file__).parent / "mpl-data" / "fonts" / "ttf" / "DejaVuSans.ttf"
    for name in ("Arial.ttf", "Arial.Unicode.ttf"):
        if not (fonts / name).exists() and source.exists():
            shutil.copyfile(source, fonts / name)
    hide_triton_without_gpu()
    global _TORCH_THREADS
    if _TORCH_THREADS is None:
        import torch

        _TORCH_THREADS = torch.get_num_threads()


_TORCH_THREADS: int | None = None
"""torch's thread count before ultralytics first changes it (see :func:`_keep_threads`)."""


_WEIGHT_LAYER_MODULES = ("torch.nn.modules.", "ultralytics.nn.")
_WEIGHT_PLAIN_GLOBALS = frozenset({
    "ultralytics.utils.IterableSimpleNamespace", "types.SimpleNamespace",
    "pathlib.PosixPath", "pathlib.WindowsPath",
})
"""What a detector's ``.pt`` may construct besides torch's own safe types (tensors,
containers, numbers): network layers (``torch.nn.Module`` classes of torch and ultralytics)
and the plain records ultralytics stores (its training arguments, paths)."""


def check_weights_file(path: str | os.PathLike) -> None:
    """Refuses a weights file whose unpickling would run anything but building model layers.

    ultralytics loads a ``.pt`` with full unpickling, which can run any code the file names;
    eal first reads the file's pickle without running it (torch's checkpoint scan) and raises
    :class:`eal.InputError` naming the first global outside network layers and plain records
    (e.g. ``posix.system``), or when the file is not a torch checkpoint at all.
    """
    import importlib

    import torch

    path = Path(path)
    if not path.is_file():
        raise InputError(f"detector: weights file {str(path)!r} does not exist")
    try:
        names = torch.serialization.get_unsafe_globals_in_checkpoint(str(path))
    except Exception as err:  # a zip that is not a checkpoint, a truncated file, ...
        raise InputError(f"detector: {str(path)!r} is not a readable torch checkpoint: "
                         f"{err}") from err
    for name in names:
        if name in _WEIGHT_PLAIN_GLOBALS:
            continue
        module, _, attr = name.rpartition(".")
        layer = None
        if name.startswith(_WEIGHT_LAYER_MODULES):
            try:
                layer = getattr(importlib.import_module(module), attr, None)
            except ImportError:
                layer = None
        if isinstance(layer, type) and issubclass(layer, torch.nn.Module):
            continue
        raise InputError(f"detector: refusing {str(path)!r}: loading it would run {name!r}, "
                         f"which is not a network layer (a weights file may only build "
                         f"layers; this one may be crafted to run code)")


def _keep_threads(trainer) -> None:
    """Gives torch back the threads it had before ultralytics chose a device.

    ultralytics' ``select_device`` sets torch's threads to ``cpu_count - 1`` for a CPU
    training: one thread on a 2-core machine, which halves every training and, as the setting
    is global, every later prediction of the process.
    """
    import torch

    if _TORCH_THREADS is not None and torch.get_num_threads() != _TORCH_THREADS:
        torch.set_num_threads(_TORCH_THREADS)


_DEVICE = re.compile(r"cpu|mps|(cuda:)?\d+(,\d+)*")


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
            ``yolov5lu.yaml``) or the path of a local ``.pt`` file.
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
        pretrain_save_period: keep a checkpoint every this many epochs (0: only the last);
            ``eal pretrain --curve-every`` uses it for the learning curve. It does not change
            the weights, so it is not part of the cache key.
        retrain_epochs, retrain_lr: adaptation (paper: lr 0.02).
        retrain_warmup_epochs: ultralytics' warmup of the adaptation (its default: 3); with a
            few annotated frames there are few iterations, and the warmup's bias learning rate
            of 0.1 then dominates them, so the CPU preset turns it off.
        retrain_nominal_batch: ultralytics' ``nbs`` for the adaptation: gradients accumulate
            over ``nbs / batch`` batches (its default: 64).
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
    pretrain_save_period: int = 0
    retrain_epochs: int = 50
    retrain_lr: float = 0.02
    retrain_warmup_epochs: float = 3.0
    retrain_nominal_batch: int = 64
    retrain_freeze: int = 0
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
            ("pretrain_save_period", self.pretrain_save_period >= 0, ">= 0"),
            ("retrain_warmup_epochs", 0 <= self.retrain_warmup_epochs < math.inf,
             "finite and >= 0"),
            ("retrain_freeze", self.retrain_freeze >= 0, ">= 0"),
        ]
        for name, ok, want in checks:
            if not ok:
                raise InputError(f"detector: {name} must be {want}, got {getattr(self, name)!r}")
        if not _DEVICE.fullmatch(str(self.device)):
            raise InputError(f"detector: device must be 'cpu', 'mps', a CUDA index such as "
                             f"'0' or '0,1', or 'cuda:0'; got {self.device!r}")
        if not (self.model.endswith((".yaml", ".yml")) or self.model.endswith(".pt")):
            raise InputError(f"detector: model must be a yaml name or a .pt file, got "
                             f"{self.model!r}")
        if self.model.endswith(".pt") and not Path(self.model).is_file():
            raise InputError(f"detector: model {self.model!r}: the weights file does not exist")

    def check_model(self) -> None:
        """Raises :class:`eal.InputError` when ``model`` names no ultralytics model yaml (a
        local yaml file, or one that ultralytics ships). Imports ultralytics: called when a
        detector is built, not when a configuration is read."""
        if self.model.endswith(".pt") or Path(self.model).is_file():
            return
        prepare_ultralytics()
        from ultralytics.nn.tasks import yaml_model_load

        try:
            yaml_model_load(self.model)
        except Exception as err:
            raise InputError(f"detector: unknown model {self.model!r}: ultralytics has no such "
                             f"yaml (e.g. yolov5nu.yaml, yolov5su.yaml, yolov8n.yaml)") from err

    def key(self, class_names: Sequence[str], extra: str = "") -> str:
        """A hash naming the pretrained weights of this configuration (of the fields that
        pretraining reads, so that changing the adaptation keeps the cache)."""
        fields = {k: v for k, v in asdict(self).items()
                  if not k.startswith("retrain_")
                  and k not in ("conf", "nms_iou", "device", "pretrain_save_period")}
        blob = json.dumps([fields, list(class_names), extra], sort_keys=True)
        return hashlib.sha256(blob.encode()).hexdigest()[:16]


def write_yolo_dataset(root: Path, frames: Sequence[np.ndarray], truths: Sequence[GroundTruth],
                       class_names: Sequence[str], names: Sequence[str] | None = None) -> Path:
    """Writes frames and labels as a YOLO dataset (``images/``, ``labels/``, ``data.yaml``).

    Returns the path of ``data.yaml``. Existing files of the same names are replaced.
    """
    import cv2

    if len(frames) != len(truths):
        raise InputError(f"dataset: {len(frames)} frames for {len(truths)} label sets")
    images, labels = root / "images", root / "labels"
    images.mkdir(parents=True, exist_ok=True)
    labels.mkdir(parents=True, exist_ok=True)
    names = [f"{k:06d}" for k in range(len(frames))] if names is None else list(names)
    for name, rgb, truth in zip(names, frames, truths, strict=True):
        h, w = rgb.shape[:2]
        cv2.imwrite(str(images / f"{name}.png"), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
        lines = []
        for (x0, y0, x1, y1), c in zip(truth.boxes, truth.classes, strict=True):
            lines.append(f"{int(c)} {(x0 + x1) / 2 / w:.6f} {(y0 + y1) / 2 / h:.6f} "
                         f"{(x1 - x0) / w:.6f} {(y1 - y0) / h:.6f}")
        (labels / f"{name}.txt").write_text("\n".join(lines) + ("\n" if lines else ""))
    data = root / "data.yaml"
    entries = "".join(f"  {k}: {json.dumps(n)}\n" for k, n in enumerate(class_names))
    data.write_text(f"path: {root.resolve()}\ntrain: images\nval: images\nnames:\n{entries}")
    return data


def _losses(trainer) -> dict[str, float]:
    """The epoch's mean training losses by name (ultralytics keeps a dict or a tensor)."""
    tloss = trainer.tloss
    if tloss is None:
        return {}
    if isinstance(tloss, dict):
        return {str(k).removesuffix("_loss"): float(v) for k, v in tloss.items()}
    names = getattr(trainer, "loss_names", None) or ("box", "cls", "dfl")
    return {str(n).removesuffix("_loss"): float(v)
            for n, v in zip(names, tloss.reshape(-1).tolist(), strict=False)}


def _epoch_log(path: Path) -> list[dict]:
    """The entries of a training's ``epochs.jsonl``, one per epoch in order (an epoch trained
    again after a resume: its last entry counts)."""
    if not path.exists():
        return []
    by_epoch: dict[int, dict] = {}
    for line in path.read_text().splitlines():
        if line.strip():
            entry = json.loads(line)
            by_epoch[int(entry["epoch"])] = entry
    return [by_epoch[e] for e in sorted(by_epoch)]


def _read_record(path: Path) -> dict:
    try:
        value = json.loads(Path(path).read_text())
    except (OSError, ValueError):
        return {}
    return value if isinstance(value, dict) else {}


class _SkippedValidation:
    """Stands in for ultralytics' validator during eal's trainings.

    ultralytics validates at the last epoch and once more after training even with
    ``val=False``, on the dataset's ``val`` split, which eal points at the training images:
    two passes that pick nothing (eal keeps ``last.pt`` and evaluates on its own held-out
    set) and cost seconds per retrain on a CPU. Every other attribute is the real one's.
    """

    def __init__(self, real) -> None:
        object.__setattr__(self, "_real", real)

    def __getattr__(self, name: str):
        return getattr(self._real, name)

    def __setattr__(self, name: str, value) -> None:
        setattr(self._real, name, value)

    def __call__(self, trainer=None, model=None) -> dict:
        return {"fitness": 0.0}


def _skip_validation(trainer) -> None:
    trainer.validator = _SkippedValidation(trainer.validator)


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
        self._model = None
        self.weights: Path | None = None
        self.initial_weights: Path | None = None
        self.key: str | None = None
        self.provenance: dict = {}

    # ----------------------------------------------------------------- weights

    def build(self) -> Path:
        """The untrained initial model (from the yaml) or the given ``.pt``, as a ``.pt``."""
        import torch
        from ultralytics.nn.tasks import DetectionModel

        out = self.workdir / "built.pt"
        if self.config.model.endswith(".pt"):
            shutil.copyfile(self.config.model, out)
            return out
        torch.manual_seed(self.config.seed)
        net = DetectionModel(self.config.model, nc=len(self.class_names), verbose=False)
        net.names = dict(enumerate(self.class_names))
        torch.save({"model": net, "train_args": {"imgsz": self.config.image_size}}, out)
        return out

    def pretrain(self, make_dataset: Callable[[Path], Path],
                 progress: Callable[[str], None] | None = None, *,
                 shipped: Callable[[str], tuple[Path | None, str]] | None = None) -> Path:
        """The initial weights of this configuration, cached by :meth:`DetectorConfig.key`.

        In order: the cached weights (when their SHA-256 is the one recorded beside them);
        else the weights ``shipped(key)`` offers (the package's own, see :mod:`eal.pretraining`);
        else a pretraining now, in the cache folder, resumed from its last finished epoch
        when an earlier one was interrupted. :attr:`provenance` says which, and why.

        Args:
            make_dataset: writes the pretraining YOLO dataset into the given folder and
                returns its ``data.yaml`` (called only when training); its ``cache_key``
                attribute names the data (part of the key).
            shipped: given the key, returns prebuilt weights (or None) and why.

        Returns:
            The cached initial weights, also loaded as the current model.
        """
        key = self.config.key(self.class_names, getattr(make_dataset, "cache_key", ""))
        self.key = key
        folder = cache_dir() / "detectors" / key
        cached = folder / "initial.pt"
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
            elif self.config.pretrain_epochs > 0 and self.config.pretrain_frames > 0:
                if why:
                    say(f"initial detector: {why}; pretraining instead")
                say(f"pretraining detector {key} (cached afterwards)")
                data = make_dataset(cache_dir() / "datasets" / f"pretrain-{key}")
                # A yaml builds its head for the dataset's classes; a .pt keeps what matches.
                weights = self._train(self.config.model, data, self.config.pretrain_epochs,
                                      self.config.pretrain_lr, "train",
                                      nominal_batch=self.config.pretrain_nominal_batch,
                                      project=folder, resume=True,
                                      save_period=self.config.pretrain_save_period)
                source = "pretrained"
            else:
                # A .pt given as the model is the initial detector as it is.
                weights = self.build()
                source = "given" if self.config.model.endswith(".pt") else "untrained"
            folder.mkdir(parents=True, exist_ok=True)
            tmp = cached.with_suffix(".tmp")
            shutil.copyfile(weights, tmp)
            os.replace(tmp, cached)
            write_json(record, {"sha256": file_sha256(cached), "source": source,
                                "reason": why or None, "from": str(weights)})
            provenance.update(source=source, reason=why or None)
        self.provenance = provenance
        self.initial_weights = cached
        self.load(cached)
        return cached

    @staticmethod
    def training_log(folder: Path) -> list[dict]:
        """The per-epoch log of the training in ``folder/train`` (epoch, losses, elapsed
        seconds across resumes), as :meth:`pretrain` wrote it."""
        return _epoch_log(Path(folder) / "train" / "epochs.jsonl")

    def train_settings(self, epochs: int, lr: float) -> dict:
        """The ultralytics arguments that every eal training fixes (for model cards)."""
        return {"epochs": epochs, "lr0": lr, "optimizer": "SGD", "imgsz": self.config.image_size,
                "batch": self.config.batch, "amp": False, "workers": 0, "deterministic": True,
                "close_mosaic": max(0, min(10, epochs // 4)), **TRAIN_AUGMENTATION}

    def load(self, weights: Path) -> None:
        """Loads ``.pt`` weights as the current model."""
        from ultralytics import YOLO

        weights = Path(weights)
        check_weights_file(weights)
        try:
            self._model = YOLO(str(weights))
        except Exception as err:
            raise InputError(f"detector: cannot load {str(weights)!r}: {err}") from err
        nc = int(getattr(self._model.model.model[-1], "nc", -1))  # the Detect head
        if nc != len(self.class_names):
            raise InputError(f"detector: {str(weights)!r} has {nc} classes, the run has "
                             f"{len(self.class_names)}")
        # On its device once, here: predict() runs every step and must not move it again.
        self._model.model.to(torch_device(self.config.device)).eval()
        self.weights = weights

    def retrain(self, data_yaml: Path, tag: str) -> Path:
        """Trains from the initial weights on a YOLO dataset; loads and returns the result."""
        if self.initial_weights is None:
            raise EalError("detector: pretrain() (or load initial weights) before retrain()")
        weights = self._train(self.initial_weights, data_yaml, self.config.retrain_epochs,
                              self.config.retrain_lr, tag,
                              warmup_epochs=self.config.retrain_warmup_epochs,
                              nominal_batch=self.config.retrain_nominal_batch,
                              freeze=self.config.retrain_freeze)
        self.load(weights)
        return weights

    def _train(self, init: str | Path, data_yaml: Path, epochs: int, lr: float, tag: str,
               warmup_epochs: float = 3.0, nominal_batch: int = 64, freeze: int = 0, *,
               project: Path | None = None, resume: bool = False,
               save_period: int = 0) -> Path:
        """One ultralytics training into ``project/tag`` (default: ``workdir/train/tag``);
        returns its ``last.pt``. With ``resume``, an unfinished training found there
        continues from its last epoch; a finished one is returned as it is."""
        import time

        from ultralytics import YOLO

        project = Path(project) if project is not None else self.workdir / "train"
        run_dir = project / tag
        last = run_dir / "weights" / "last.pt"
        done = run_dir / "finished.json"
        log = run_dir / "epochs.jsonl"
        if resume and done.exists() and last.exists():
            return last
        resuming = resume and last.exists()
        if not resuming:
            log.unlink(missing_ok=True)
        start = Path(last if resuming else init)
        if start.suffix == ".pt":
            check_weights_file(start)
        model = YOLO(str(start))
        model.add_callback("on_pretrain_routine_start", _keep_threads)
        model.add_callback("on_pretrain_routine_end", _skip_validation)
        earlier = _epoch_log(log) if resuming else []
        offset = float(earlier[-1]["elapsed_s"]) if earlier else 0.0
        started = time.perf_counter()
        report = self.progress

        def epoch_done(trainer) -> None:
            elapsed = offset + time.perf_counter() - started
            epoch, total = trainer.epoch + 1, trainer.epochs
            losses = _losses(trainer)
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

        model.add_callback("on_train_epoch_end", epoch_done)
        settings = self.train_settings(epochs, lr)
        if resuming:
            if report is not None:
                report(f"  {tag}: resuming the interrupted training from {last}")
            model.train(resume=True, data=str(data_yaml), workers=0, plots=False, val=False)
        else:
            model.train(
                data=str(data_yaml), epochs=epochs, imgsz=settings["imgsz"],
                batch=settings["batch"], lr0=lr, optimizer="SGD", device=self.config.device,
                workers=0, val=False, plots=False, amp=False, seed=self.config.seed,
                deterministic=True, project=str(project), name=tag, exist_ok=True,
                verbose=False, pretrained=True, close_mosaic=settings["close_mosaic"],
                warmup_epochs=warmup_epochs, nbs=nominal_batch, freeze=freeze or None,
                save_period=save_period if save_period > 0 else -1, **TRAIN_AUGMENTATION,
            )
        trainer = model.trainer
        last = Path(trainer.save_dir) / "weights" / "last.pt"
        if not last.exists():
            raise EalError(f"detector: training {tag} wrote no weights in {trainer.save_dir}")
        if resume:
            write_json(done, {"epochs": epochs})
        return last

    # ----------------------------------------------------------------- inference

    def predict(self, frames: Sequence[np.ndarray], conf: float | None = None,
                batch: int = 16) -> list[Detections]:
        """Predictions of uint8 ``(H, W, 3)`` RGB frames.

        Returns, per frame, :class:`Detections` with boxes in the frame's pixels and float32
        ``(N, C)`` class-probability vectors (the sigmoid class scores of the kept anchor,
        normalised to sum to one).
        """
        import cv2
        import torch
        from ultralytics.utils.nms import non_max_suppression

        if self._model is None:
            raise EalError("detector: no model loaded")
        conf = self.config.conf if conf is None else conf
        net = self._model.model
        device = next(net.parameters()).device
        net.eval()
        size = self.config.image_size
        nc = len(self.class_names)
        out: list[Detections] = []
        for start in range(0, len(frames), batch):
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
                raw = net(x)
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
        if self._model is None:
            raise EalError("detector: no model loaded")
        return self._model.model
