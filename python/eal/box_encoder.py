"""Frozen encoder features of predicted boxes, for CCMS (docs/design.md §4).

The paper uses a frozen ResNet. Its pretrained weights cannot be downloaded here, so
:func:`make_encoder` uses them when a local file is given and otherwise falls back on the
frozen initial detector's backbone; :attr:`BoxEncoder.source` says which one, for the run's
record. Features are the encoder's stride-16 feature map averaged inside each box (RoIAlign).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from eal._compat import hide_triton_without_gpu
from eal.errors import InputError
from eal.progress import batch_starts

__all__ = ["BoxEncoder", "make_encoder"]

_IMAGENET_MEAN = (0.485, 0.456, 0.406)
_IMAGENET_STD = (0.229, 0.224, 0.225)


class BoxEncoder:
    """A frozen feature extractor with a box pooling head.

    Args:
        backbone: a ``torch.nn.Module`` mapping float ``(B, 3, H, W)`` images to a
            ``(B, C, H / stride, W / stride)`` feature map.
        stride: the feature map's stride in pixels.
        source: a description of the weights, written in the run record.
        normalize: apply the ImageNet mean and standard deviation (ResNet) or not (YOLO).
        device: where the backbone runs (``cpu``, ``cuda:0``, a ``torch.device``).
        batch: images per forward pass (features do not depend on it).
    """

    def __init__(self, backbone: Any, stride: int, source: str, *, normalize: bool,
                 device: Any = "cpu", batch: int = 16) -> None:
        hide_triton_without_gpu()  # torchvision's ops may import it: see eal._compat
        import torch

        if isinstance(batch, bool) or not isinstance(batch, int) or batch < 1:
            raise InputError(f"features: batch must be an int >= 1, got {batch!r}")
        self.device = torch.device(device)
        self.batch = batch
        self.backbone = backbone.to(self.device).eval()
        for p in self.backbone.parameters():
            p.requires_grad_(False)
        self.stride = int(stride)
        self.source = source
        self._normalize = normalize
        self._torch = torch

    @property
    def dim(self) -> int:
        """Feature dimension ``D``."""
        import torch

        with torch.no_grad():
            return int(self.backbone(torch.zeros(1, 3, 64, 64, device=self.device)).shape[1])

    def encode(self, images: Sequence[np.ndarray], boxes: Sequence[np.ndarray]) -> list[np.ndarray]:
        """Features of each image's boxes, ``self.batch`` images at a time; a bar shows
        progress when they take more than a few batches.

        Args:
            images: uint8 ``(H, W, 3)`` RGB frames (one size for all).
            boxes: per image, float ``(n_i, 4)`` pixel boxes ``x0, y0, x1, y1``.

        Returns:
            Per image, float32 ``(n_i, D)``.
        """
        if len(images) != len(boxes):
            raise InputError(f"features: {len(images)} images but {len(boxes)} box lists")
        if not images:
            return []
        shapes = {np.asarray(im).shape for im in images}
        dtypes = {np.asarray(im).dtype for im in images}
        shape = next(iter(shapes))
        if len(shapes) != 1 or dtypes != {np.dtype(np.uint8)} or len(shape) != 3 \
                or shape[2] != 3:
            raise InputError(f"features: expected uint8 (H, W, 3) images of one size, got "
                             f"{sorted(str(d) for d in dtypes)} {sorted(shapes)}")
        out: list[np.ndarray] = []
        for start in batch_starts(len(images), self.batch, "encoding"):
            out.extend(self._encode(images[start:start + self.batch],
                                    boxes[start:start + self.batch]))
        return out

    def _encode(self, images: Sequence[np.ndarray], boxes: Sequence[np.ndarray]
                ) -> list[np.ndarray]:
        torch = self._torch
        from torchvision.ops import roi_align

        batch = np.stack([np.asarray(im) for im in images])
        x = torch.from_numpy(batch).to(self.device).permute(0, 3, 1, 2).float().div_(255.0)
        if self._normalize:
            mean = torch.tensor(_IMAGENET_MEAN, device=self.device).view(1, 3, 1, 1)
            std = torch.tensor(_IMAGENET_STD, device=self.device).view(1, 3, 1, 1)
            x = (x - mean) / std
        rois = [torch.as_tensor(np.asarray(b, np.float32).reshape(-1, 4), device=self.device)
                for b in boxes]
        with torch.no_grad():
            fmap = self.backbone(x)
            pooled = roi_align(fmap, rois, output_size=(2, 2), spatial_scale=1.0 / self.stride,
                               sampling_ratio=2, aligned=True)
            feats = pooled.mean(dim=(2, 3)).cpu().numpy().astype(np.float32)
        out, start = [], 0
        for r in rois:
            out.append(feats[start:start + len(r)])
            start += len(r)
        return out

    @classmethod
    def from_resnet(cls, weights: str | Path, arch: str = "resnet18", device: Any = "cpu",
                    batch: int = 16) -> BoxEncoder:
        """A torchvision ResNet truncated after ``layer3`` (stride 16), from a local file."""
        import torch
        import torchvision

        path = Path(weights)
        if not path.is_file():
            raise InputError(f"features: ResNet weights file {str(path)!r} does not exist")
        if arch not in ("resnet18", "resnet34", "resnet50"):
            raise InputError(f"features: unsupported ResNet {arch!r}")
        net = getattr(torchvision.models, arch)(weights=None)
        try:
            state = torch.load(path, map_location="cpu", weights_only=True)
            net.load_state_dict(state)
        except Exception as err:  # a bad checkpoint names its file, never a bare traceback
            raise InputError(
                f"features: cannot load {arch} weights from {str(path)!r}: {err}"
            ) from err
        trunk = torch.nn.Sequential(net.conv1, net.bn1, net.relu, net.maxpool,
                                    net.layer1, net.layer2, net.layer3)
        return cls(trunk, 16, f"{arch}:{path}", normalize=True, device=device,
                   batch=batch)

    @classmethod
    def from_yolo(cls, detection_model: Any, name: str = "detector", device: Any = "cpu",
                  batch: int = 16) -> BoxEncoder:
        """The backbone of an ultralytics ``DetectionModel`` up to its stride-16 stage."""
        import torch

        layers = list(detection_model.model)
        stride, keep = 1, []
        for layer in layers:
            if getattr(layer, "f", -1) != -1:
                break
            keep.append(layer)
            conv = getattr(layer, "conv", None)
            s = getattr(conv, "stride", (1,))[0] if conv is not None else 1
            stride *= int(s)
            if stride == 16 and type(layer).__name__ != "Conv":
                break
        if stride != 16:
            raise InputError(f"features: found no stride-16 stage in {name}'s backbone")
        import copy

        trunk = torch.nn.Sequential(*copy.deepcopy(keep)).float()
        return cls(trunk, 16, f"detector-backbone:{name}", normalize=False, device=device,
                   batch=batch)


def make_encoder(resnet_weights: str | Path | None, detection_model: Any | None,
                 detector_name: str = "detector", device: Any = "cpu") -> BoxEncoder:
    """The paper's frozen ResNet when its weights are on disk, else the detector's backbone,
    on ``device`` (the detector's)."""
    if resnet_weights is not None:
        return BoxEncoder.from_resnet(resnet_weights, device=device)
    if detection_model is None:
        raise InputError("features: give ResNet weights or the initial detector")
    return BoxEncoder.from_yolo(detection_model, detector_name, device=device)
