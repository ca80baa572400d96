"""The ultralytics YOLO detector, fully offline (docs/design.md §5).

- The initial model is built from a yaml name (``yolov5nu.yaml``, ``yolov5su.yaml``, ...:
  ultralytics builds the anchor-free "v5u" variants, not the paper's anchor-based YOLOv5) or
  loaded from a local weights file, then pretrained on frames of the suite's pretraining houses and
  cached by its configuration, so every run of a sweep starts from the same weights.
- :meth:`Detector.retrain` always starts again from those initial weights (Algorithm 1).
- :meth:`Detector.predict` returns boxes, classes, scores and the per-box class-probability
  vectors that Entropy needs, from the raw head output kept by NMS.

One concept a module: :mod:`eal.detector.config` (what defines a detector's training, the
device), :mod:`eal.detector.cache` (where eal caches, the weights' hash),
:mod:`eal.detector.dataset` (the YOLO dataset writer), :mod:`eal.detector.ultralytics_glue`
(what eal changes in ultralytics' behaviour: offline, threads, validation),
:mod:`eal.detector.weights` (weights files that cannot run code), :mod:`eal.detector.training`
(ultralytics' training loop over those files), :mod:`eal.detector.adaptation` (weight-space
interpolation with the initial weights) and :mod:`eal.detector.model` (the detector).
"""

from eal.detector.cache import cache_dir, file_sha256
from eal.detector.config import DetectorConfig, resolve_device, torch_device
from eal.detector.dataset import PretrainingSet, write_yolo_dataset
from eal.detector.model import Detector
from eal.detector.ultralytics_glue import TRAIN_AUGMENTATION, prepare_ultralytics
from eal.detector.weights import read_weights, write_weights

__all__ = ["TRAIN_AUGMENTATION", "Detector", "DetectorConfig", "PretrainingSet", "cache_dir",
           "file_sha256",
           "prepare_ultralytics", "read_weights", "resolve_device", "torch_device",
           "write_weights", "write_yolo_dataset"]
