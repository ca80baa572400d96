"""What eal changes in ultralytics' behaviour, in one place: offline settings, torch's threads,
the skipped validation passes, the channels-last layout on CPUs, the per-epoch log and the
augmentation of every training. (Weights never pass through ultralytics' pickles:
:mod:`eal.detector.weights`, :mod:`eal.detector.training`.)"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

from eal._compat import hide_triton_without_gpu
from eal.detector.cache import cache_dir

__all__ = [
    "TRAIN_AUGMENTATION",
    "channels_last_on_cpu",
    "epoch_log",
    "epoch_losses",
    "inference_network",
    "keep_threads",
    "prepare_ultralytics",
    "skip_validation",
]

TRAIN_AUGMENTATION = {"mosaic": 1.0, "fliplr": 0.5, "scale": 0.5}
"""The augmentation of every eal training (ultralytics' names; its other defaults apply)."""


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
"""torch's thread count before ultralytics first changes it (see :func:`keep_threads`)."""


def keep_threads(trainer) -> None:
    """Gives torch back the threads it had before ultralytics chose a device.

    ultralytics' ``select_device`` sets torch's threads to ``cpu_count - 1`` for a CPU
    training: one thread on a 2-core machine, which halves every training and, as the setting
    is global, every later prediction of the process.
    """
    import torch

    if _TORCH_THREADS is not None and torch.get_num_threads() != _TORCH_THREADS:
        torch.set_num_threads(_TORCH_THREADS)


def channels_last_on_cpu(trainer) -> None:
    """Trains a CPU model in the channels-last (NHWC) memory layout.

    oneDNN's convolutions run faster on NHWC tensors: on a 2-core x86 CPU a forward and
    backward pass of the quick preset's yolov5nu (batch 16, 320 px, backbone frozen) took
    0.68 s against 0.87 s (docs/benchmarks.md). Each convolution's output follows its weight's
    layout, so the batches need no conversion. The model and its EMA copy are converted in
    place after ultralytics built the optimiser (the parameters stay the same objects);
    ultralytics saves checkpoints in the default layout again. GPU trainings are left as
    ultralytics sets them up (not measured there).
    """
    import torch

    if next(trainer.model.parameters()).device.type != "cpu":
        return
    trainer.model.to(memory_format=torch.channels_last)
    if getattr(trainer, "ema", None) is not None:
        trainer.ema.ema.to(memory_format=torch.channels_last)


def inference_network(net):
    """A copy of an ultralytics ``DetectionModel`` for predictions, in eval mode on ``net``'s
    device: each batch norm folded into its convolution (ultralytics' ``fuse``, what its own
    predictor does) and, on a CPU, in the channels-last layout (what its ``AutoBackend`` picks
    on x86 CPUs). Predictions of the quick preset's yolov5nu, batch 16 at 320 px on one core:
    264-279 ms against 410 ms unfused in the default layout; its raw outputs differ from the
    unfused network's by float rounding (at most 5e-4 on a batch of 16).
    ``net`` itself is left as it is (the feature encoder copies its unfused backbone).
    """
    import copy

    import torch

    fast = copy.deepcopy(net).eval()
    fast.fuse(verbose=False)
    if next(fast.parameters()).device.type == "cpu":
        fast.to(memory_format=torch.channels_last)
    return fast


def epoch_losses(trainer) -> dict[str, float]:
    """The epoch's mean training losses by name (ultralytics keeps a dict or a tensor)."""
    tloss = trainer.tloss
    if tloss is None:
        return {}
    if isinstance(tloss, dict):
        return {str(k).removesuffix("_loss"): float(v) for k, v in tloss.items()}
    names = getattr(trainer, "loss_names", None) or ("box", "cls", "dfl")
    return {str(n).removesuffix("_loss"): float(v)
            for n, v in zip(names, tloss.reshape(-1).tolist(), strict=False)}


def epoch_log(path: Path) -> list[dict]:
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


def skip_validation(trainer) -> None:
    trainer.validator = _SkippedValidation(trainer.validator)

