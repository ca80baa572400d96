"""``eal export RUN``: a run's adapted detector as a file a robot runs (ONNX, TorchScript or
OpenVINO, through ultralytics' exporter), checked against the PyTorch model.

The network is built from the run's own weights file (``weights/round_NN.safetensors``, the
last round by default: :mod:`eal.detector.weights`, never a pickle) and exported with its
class names and image size. The check runs both on the first ``check_frames`` frames of the
run's held-out set through the same pre- and post-processing (resize to the image size, NMS
at the run's confidence and IoU) and matches every box of the PyTorch model to a box of the
same class from the exported one: parity holds when each has a match at IoU >= 0.99.
``export.json`` beside the exported file records what was exported and the check.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from eal.detections import Detections
from eal.errors import EalError, InputError
from eal.evaluation import iou_matrix

__all__ = ["FORMATS", "ExportResult", "box_parity", "export_run"]

FORMATS = ("onnx", "torchscript", "openvino")
"""The formats ``eal export`` writes (ultralytics' names)."""


@dataclass(frozen=True)
class ExportResult:
    """What :func:`export_run` wrote: the exported model's path, the round, and the parity
    check (``matched`` of ``boxes`` PyTorch boxes found again at IoU >= ``min_iou``, on
    ``frames`` held-out frames; ``worst_iou`` the lowest matched IoU, 1.0 with no box)."""

    path: Path
    round: int
    frames: int
    boxes: int
    matched: int
    worst_iou: float
    min_iou: float

    @property
    def parity(self) -> bool:
        return self.matched == self.boxes


def box_parity(reference: Sequence[Detections], exported: Sequence[Detections],
               min_iou: float = 0.99) -> tuple[int, int, float]:
    """How many of ``reference``'s boxes (per frame) have a box of the same class in
    ``exported`` at IoU >= ``min_iou``, each exported box matched once (greedily, best IoU
    first): ``(boxes, matched, worst matched IoU)``."""
    boxes = matched = 0
    worst = 1.0
    for ref, out in zip(reference, exported, strict=True):
        boxes += len(ref)
        if not len(ref) or not len(out):
            continue
        iou = iou_matrix(ref.boxes, out.boxes)
        iou[np.asarray(ref.classes)[:, None] != np.asarray(out.classes)[None, :]] = 0.0
        used: set[int] = set()
        for i in np.argsort(-iou.max(axis=1)):
            order = [j for j in np.argsort(-iou[i]) if j not in used]
            if order and iou[i, order[0]] >= min_iou:
                used.add(int(order[0]))
                matched += 1
                worst = min(worst, float(iou[i, order[0]]))
    return boxes, matched, worst


def _runtime(path: Path, fmt: str) -> Callable[[Any], np.ndarray] | None:
    """The exported model's forward pass on a float32 ``(B, 3, S, S)`` batch (None: no
    runtime for the format is installed)."""
    if fmt == "onnx":
        try:
            import onnxruntime
        except ImportError:
            return None
        session = onnxruntime.InferenceSession(str(path), providers=["CPUExecutionProvider"])
        name = session.get_inputs()[0].name

        def forward(x):
            return np.concatenate([session.run(None, {name: x[k:k + 1].numpy()})[0]
                                   for k in range(len(x))])
        return forward
    if fmt == "torchscript":
        import torch

        module = torch.jit.load(str(path), map_location="cpu")  # eal wrote it, just now

        def forward(x):
            outs = []
            with torch.no_grad():
                for k in range(len(x)):  # exported for batch 1
                    y = module(x[k:k + 1])
                    outs.append(y[0] if isinstance(y, tuple | list) else y)
            return torch.cat(outs).numpy()
        return forward
    try:
        import openvino
    except ImportError:
        return None
    xml = path if path.suffix == ".xml" else next(iter(sorted(Path(path).glob("*.xml"))), None)
    if xml is None:
        return None
    # The file holds float32 weights, and the check is of the export, so it runs in float32:
    # on a CPU with bfloat16 units (AVX512_BF16, AMX) OpenVINO would otherwise run in
    # bfloat16 and move boxes near the confidence threshold.
    from openvino.properties.hint import inference_precision

    compiled = openvino.Core().compile_model(str(xml), "CPU",
                                             {inference_precision: openvino.Type.f32})
    output = compiled.output(0)

    def forward(x):
        return np.concatenate([compiled(x[k:k + 1].numpy())[output] for k in range(len(x))])
    return forward


def _last_round(run_dir: Path) -> int:
    from eal.run_dir import RunDir

    rounds = RunDir(run_dir).weight_rounds()
    if not rounds:
        raise InputError(f"export: {str(run_dir)!r} holds no round weights "
                         f"(weights/round_NN.safetensors); is it a run folder?")
    return rounds[-1]


def export_run(run_dir: str | Path, *, round_index: int | None = None, fmt: str = "onnx",
               out: str | Path | None = None, check_frames: int = 20, min_iou: float = 0.99,
               progress: Callable[[str], None] = print) -> ExportResult:
    """Exports round ``round_index`` (default: the last) of the run in ``run_dir``.

    Args:
        fmt: one of :data:`FORMATS`.
        out: the folder to write into (default: ``run_dir/export``).
        check_frames: held-out frames of the parity check (0: no check).

    Returns:
        :class:`ExportResult`; ``export.json`` beside the file says the same.

    Raises:
        eal.InputError: not a run folder, an unknown round or format, or a parity check that
            fails.
    """
    from eal.backends import get_backend
    from eal.config import RunConfig
    from eal.detector import Detector
    from eal.detector.ultralytics_glue import prepare_ultralytics
    from eal.detector.weights import load_network, read_weights
    from eal.files import read_json, write_json
    from eal.run_dir import RunDir

    if fmt not in FORMATS:
        raise InputError(f"export: format must be one of {list(FORMATS)}, got {fmt!r}")
    run_dir = Path(run_dir)
    try:
        config = RunConfig.from_dict(read_json(RunDir(run_dir).config_file))
    except (OSError, ValueError, TypeError) as err:
        raise InputError(f"export: {str(run_dir)!r} is not a run folder ({err})") from err
    r = _last_round(run_dir) if round_index is None else int(round_index)
    weights = RunDir(run_dir).weights(r)
    if not weights.is_file():
        raise InputError(f"export: round {r} of {str(run_dir)!r} has no weights ({weights})")
    out = Path(out) if out is not None else RunDir(run_dir).export
    out.mkdir(parents=True, exist_ok=True)
    prepare_ultralytics()
    from ultralytics.engine.exporter import Exporter

    read = read_weights(weights)
    net = load_network(read)
    net.task = "detect"
    net.pt_path = str(out / f"round_{r:02d}.pt")  # names the exported file; never written
    size = config.detector.image_size
    progress(f"export: round {r} of {run_dir} as {fmt} at {size} px")
    try:
        # Static batch-1 float32 models (ultralytics' defaults), without ONNX simplification
        # (it needs onnxslim and changes nothing the parity check could see).
        extra = {"simplify": False} if fmt == "onnx" else {}
        exported = Path(Exporter(overrides={
            "format": fmt, "imgsz": size, "device": "cpu", "batch": 1, "verbose": False,
            **extra})(model=net))
    except Exception as err:  # ultralytics' exporter: a missing package, a failed trace
        raise EalError(f"export: ultralytics could not export to {fmt}: {err}") from err

    frames = boxes = matched = 0
    worst = 1.0
    runtime = _runtime(exported, fmt) if check_frames > 0 else None
    if runtime is not None:
        with get_backend(config.env).open(config, progress) as scene:
            eval_frames, _ = scene.eval_set()
        chosen = list(eval_frames[:check_frames])
        detector = Detector(config.detector, read.class_names, out / "check")
        detector.load(weights)
        reference = detector.predict(chosen)
        mine = detector.predict(chosen, forward=runtime)
        frames = len(chosen)
        boxes, matched, worst = box_parity(reference, mine, min_iou)
    result = ExportResult(exported, r, frames, boxes, matched, worst, min_iou)
    write_json(out / "export.json", {
        "run": str(run_dir), "round": r, "weights": weights.name, "format": fmt,
        "file": exported.name, "image_size": size, "class_names": read.class_names,
        "conf": config.detector.conf, "nms_iou": config.detector.nms_iou,
        "parity": None if runtime is None else {
            "frames": frames, "boxes": boxes, "matched": matched, "worst_iou": worst,
            "min_iou": min_iou, "ok": result.parity}})
    if runtime is None:
        progress(f"export: wrote {exported} (no {fmt} runtime here: parity not checked)")
    elif not result.parity:
        raise InputError(f"export: {exported} does not reproduce the PyTorch model: "
                         f"{matched} of {boxes} boxes matched at IoU >= {min_iou} on "
                         f"{frames} held-out frames")
    else:
        progress(f"export: wrote {exported}; parity: {matched}/{boxes} boxes at IoU >= "
                 f"{min_iou} on {frames} held-out frames (worst {worst:.4f})")
    return result
