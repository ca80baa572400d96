"""The foundation-model oracle of the real-robot path: :class:`OwlOracle`, OWLv2 (through
``transformers``, ``pip install '.[owl]'``) with one text query per class name, from weights
in a local folder (``save_pretrained`` layout: they cannot be downloaded here). A person
corrects its proposals through :mod:`eal.review`. The ``[oracle]`` section of a configuration
is checked here (:func:`check_settings`).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from eal.checks import check_choice
from eal.envs.protocol import GroundTruth, as_rgb
from eal.errors import InputError
from eal.evaluation import iou_matrix

__all__ = ["ORACLES", "OwlOracle", "check_settings"]

ORACLES = ("ground-truth", "owl")
"""The oracles a configuration may name: the environment's labels, or OWLv2 proposals."""


def check_settings(*, oracle: str, owl_weights: str | None, review: bool) -> None:
    """A configuration's ``[oracle]`` section (``name``, ``owl_weights``, ``review``), by the
    settings' flat names.

    Raises:
        InputError: an unknown oracle, ``owl`` without a local OWLv2 folder, ``review``
            without ``owl``.
    """
    check_choice("oracle", oracle, ORACLES)
    if oracle == "owl" and not (owl_weights and Path(owl_weights).is_dir()):
        raise InputError(f"config: oracle 'owl' needs owl_weights, a local OWLv2 folder; "
                         f"got {owl_weights!r}")
    if review and oracle != "owl":
        raise InputError("config: review corrects OWLv2 proposals: it needs oracle 'owl'")


class OwlOracle:
    """OWLv2 proposals for the class names, as :class:`GroundTruth` per frame.

    Args:
        weights: a local folder with an ``Owlv2ForObjectDetection`` and its processor
            (``save_pretrained``).
        class_names: the detector's classes; the queries are ``template.format(name)``, with
            underscores read as spaces.
        threshold: the smallest kept score (sigmoid of the best class logit).
        nms_iou: boxes of one class overlapping more than this are merged (the best kept).
        template: the text query of a class.
        device: a torch device.
    """

    def __init__(self, weights: str | Path, class_names: Sequence[str], *,
                 threshold: float = 0.3, nms_iou: float = 0.5,
                 template: str = "a photo of a {}", device: str = "cpu") -> None:
        weights = Path(weights)
        if not weights.is_dir():
            raise InputError(f"owl: weights {str(weights)!r} must be a local folder "
                             f"(save_pretrained layout); they cannot be downloaded here")
        if not class_names:
            raise InputError("owl: no class names to query")
        if not 0.0 <= threshold < 1.0:
            raise InputError(f"owl: threshold must be in [0, 1), got {threshold}")
        try:
            from transformers import Owlv2ForObjectDetection, Owlv2Processor
        except ImportError as err:
            raise InputError("owl: needs transformers (pip install 'eal[owl]')") from err
        try:
            self.processor = Owlv2Processor.from_pretrained(weights, local_files_only=True)
            self.model = Owlv2ForObjectDetection.from_pretrained(
                weights, local_files_only=True).to(device).eval()
        except (OSError, ValueError) as err:
            raise InputError(f"owl: cannot load OWLv2 from {str(weights)!r}: {err}") from err
        self.class_names = list(class_names)
        self.queries = [template.format(n.replace("_", " ")) for n in self.class_names]
        self.threshold, self.nms_iou, self.device = float(threshold), float(nms_iou), device

    def __call__(self, frames: Sequence[np.ndarray]) -> list[GroundTruth]:
        """Proposals for uint8 ``(H, W, 3)`` RGB frames: boxes in the frames' pixels."""
        import torch

        out = []
        for rgb in frames:
            rgb = as_rgb(rgb, "owl")
            h, w = rgb.shape[:2]
            inputs = self.processor(text=[self.queries], images=[rgb], return_tensors="pt",
                                    padding="max_length", truncation=True,
                                    max_length=self.model.config.text_config
                                    .max_position_embeddings).to(self.device)
            with torch.no_grad():
                result = self.model(**inputs)
            scores, labels = torch.sigmoid(result.logits[0]).max(dim=-1)
            cx, cy, bw, bh = result.pred_boxes[0].unbind(-1)
            # OWLv2 pads frames to a square at the bottom and right: boxes are relative to it.
            side = float(max(h, w))
            boxes = torch.stack([cx - bw / 2, cy - bh / 2, cx + bw / 2, cy + bh / 2], -1) * side
            boxes[:, 0::2] = boxes[:, 0::2].clamp(0, w)
            boxes[:, 1::2] = boxes[:, 1::2].clamp(0, h)
            keep = (scores > self.threshold) & (boxes[:, 2] > boxes[:, 0]) \
                & (boxes[:, 3] > boxes[:, 1])
            out.append(self._nms(boxes[keep].cpu().numpy(), labels[keep].cpu().numpy(),
                                 scores[keep].cpu().numpy()))
        return out

    def _nms(self, boxes: np.ndarray, labels: np.ndarray, scores: np.ndarray) -> GroundTruth:
        order = np.argsort(-scores, kind="stable")
        overlap = iou_matrix(boxes, boxes)
        kept: list[int] = []
        for k in order:
            if all(labels[j] != labels[k] or overlap[j, k] <= self.nms_iou for j in kept):
                kept.append(int(k))
        return GroundTruth(boxes[kept].astype(np.float32).reshape(-1, 4),
                           labels[kept].astype(np.int64))


# ---------------------------------------------------------------------------- review files


