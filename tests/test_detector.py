"""The ultralytics wrapper: configuration checks, offline set-up, predictions with class
probabilities, and retraining that always starts from the initial weights."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

import eal
from eal.detector import Detector, DetectorConfig, write_yolo_dataset
from eal.envs.protocol import GroundTruth

pytest.importorskip("torch")
pytest.importorskip("ultralytics")


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [({"image_size": 100}, "multiple of 32"), ({"conf": 1.5}, "conf"),
     ({"model": "yolov5nu"}, "yaml name or a weights file"),
     ({"model": "/none/w.pt"}, "does not exist"),
     ({"retrain_epochs": 0}, "retrain_epochs")],
)
def test_bad_detector_config(kwargs, message):
    with pytest.raises(eal.InputError, match=message):
        DetectorConfig(**kwargs)


@pytest.fixture
def detector(tmp_path, monkeypatch):
    monkeypatch.setenv("EAL_CACHE", str(tmp_path / "cache"))
    det = Detector(DetectorConfig(image_size=64, pretrain_epochs=0), ["a", "b", "c"],
                   tmp_path / "work")
    det.pretrain(lambda root: pytest.fail("no pretraining data is needed"))
    return det


def test_offline_setup_places_the_font(detector):
    import os

    fonts = Path(os.environ["YOLO_CONFIG_DIR"]) / "Ultralytics"
    assert (fonts / "Arial.ttf").stat().st_size > 10_000


def test_predict_gives_probabilities_per_box(detector):
    rng = np.random.default_rng(0)
    frames = [rng.integers(0, 255, (96, 80, 3), dtype=np.uint8) for _ in range(3)]
    out = detector.predict(frames, conf=0.001)
    assert len(out) == 3
    for d in out:
        assert d.boxes.shape[1] == 4 and d.probs.shape == (len(d), 3)
        if len(d):
            np.testing.assert_allclose(d.probs.sum(axis=1), 1.0, rtol=1e-5)
            assert d.boxes[:, 2].max() <= 80 and d.boxes[:, 3].max() <= 96  # the frame's size
    with pytest.raises(eal.InputError, match="uint8"):
        detector.predict([np.zeros((8, 8), np.float32)])


def test_predictions_do_not_depend_on_the_batch(detector, monkeypatch):
    import dataclasses

    import torch

    rng = np.random.default_rng(2)
    frames = [rng.integers(0, 255, (64, 64, 3), dtype=np.uint8) for _ in range(7)]
    whole = detector.predict(frames, conf=0.001)
    pieces = detector.predict(frames, conf=0.001, batch=1)  # 7 batches: with a progress bar
    for a, b in zip(whole, pieces, strict=True):
        np.testing.assert_allclose(a.boxes, b.boxes, rtol=1e-4, atol=1e-3)
        np.testing.assert_array_equal(a.classes, b.classes)
    with pytest.raises(eal.InputError, match="batch"):
        detector.predict(frames, batch=0)
    # The batch fits the device: 16 on a CPU; on a GPU, from its free memory, asked once
    # (predict runs every step of a collection).
    assert detector.predict_batch() == 16
    asked = []
    monkeypatch.setattr(type(detector), "predict_batch", lambda self: asked.append(1) or 16)
    detector._device_batch = None
    detector.predict(frames[:1])
    detector.predict(frames[:1])
    assert asked == [1]
    monkeypatch.undo()
    detector.config = dataclasses.replace(detector.config, device="0")
    per_frame = 40 * 3 * 4 * 64 ** 2
    monkeypatch.setattr(torch.cuda, "mem_get_info", lambda device: (4 * 10 * per_frame, 0))
    assert detector.predict_batch() == 10
    monkeypatch.setattr(torch.cuda, "mem_get_info", lambda device: (0, 0))
    assert detector.predict_batch() == 1


def test_predictions_come_from_a_fused_channels_last_copy(detector):
    import torch

    from eal.detector.ultralytics_glue import inference_network

    net = detector.detection_model
    fast = detector._predictor_net
    assert fast is not net and fast.is_fused() and not net.is_fused()
    convs = [m.weight for m in fast.modules() if isinstance(m, torch.nn.Conv2d)]
    assert convs and all(w.is_contiguous(memory_format=torch.channels_last) for w in convs)
    # The same outputs as the network it was made of, to float rounding.
    x = torch.rand(2, 3, 64, 64, generator=torch.Generator().manual_seed(0))
    with torch.no_grad():
        want, got = net.eval()(x)[0], fast(x)[0]
    torch.testing.assert_close(got, want, rtol=1e-4, atol=1e-3)
    # Each load makes a new copy: a retrain's weights are what predict() uses.
    detector.load(detector.initial_weights)
    assert detector._predictor_net is not fast
    assert inference_network(net) is not net and not net.is_fused()


def test_cpu_trainings_convert_the_model_in_place():
    import torch

    from eal.detector.ultralytics_glue import channels_last_on_cpu

    class Trainer:
        model = torch.nn.Sequential(torch.nn.Conv2d(3, 4, 3), torch.nn.Conv2d(4, 4, 1))
        ema = type("Ema", (), {"ema": torch.nn.Sequential(torch.nn.Conv2d(3, 4, 3))})()

    params = list(Trainer.model.parameters())
    channels_last_on_cpu(Trainer)
    # The optimiser holds the parameters: they stay the same objects.
    assert list(Trainer.model.parameters()) == params
    for module in (Trainer.model, Trainer.ema.ema):
        assert all(m.weight.is_contiguous(memory_format=torch.channels_last)
                   for m in module if m.weight.shape[-1] > 1)


def test_retrain_always_starts_from_the_initial_weights(detector, tmp_path, monkeypatch):
    calls = []

    def fake_train(init, data, epochs, lr, tag, warmup_epochs=3.0, nominal_batch=64, freeze=0,
                   absent=None):
        calls.append((Path(init.path), lr, epochs))
        return detector.initial_weights

    monkeypatch.setattr(detector, "train_from", fake_train)
    data = write_yolo_dataset(tmp_path / "ds", [np.zeros((64, 64, 3), np.uint8)],
                              [GroundTruth(np.array([[1, 1, 30, 30]], np.float32),
                                           np.array([2]))], ["a", "b", "c"])
    detector.retrain(data, "r1")
    detector.retrain(data, "r2")
    assert [c[0] for c in calls] == [detector.initial_weights] * 2
    assert all(c[1] == 0.02 for c in calls)
    label = (tmp_path / "ds" / "labels" / "000000.txt").read_text().split()
    assert label[0] == "2" and float(label[1]) == pytest.approx(15.5 / 64, abs=1e-6)


def test_loading_weights_of_another_class_count_is_an_error(detector, tmp_path):
    other = Detector(DetectorConfig(image_size=64), ["a", "b"], tmp_path / "other")
    with pytest.raises(eal.InputError, match="has 3 classes, the run has 2"):
        other.load(detector.initial_weights)
    with pytest.raises(eal.InputError, match="does not exist"):
        other.load(tmp_path / "missing.safetensors")


@pytest.mark.slow
def test_a_frozen_backbone_stays_as_pretrained(tmp_path, monkeypatch):
    monkeypatch.setenv("EAL_CACHE", str(tmp_path / "cache"))
    rng = np.random.default_rng(0)
    frames = [rng.integers(0, 255, (64, 64, 3), dtype=np.uint8) for _ in range(4)]
    truths = [GroundTruth(np.array([[4, 4, 40, 40]], np.float32), np.array([1]))] * 4

    def backbone_and_head_change(freeze):
        det = Detector(DetectorConfig(image_size=64, pretrain_epochs=0, retrain_epochs=2,
                                      batch=2, retrain_freeze=freeze, retrain_lr=0.05,
                                      retrain_warmup_epochs=0.0),
                       ["a", "b", "c"], tmp_path / f"work{freeze}")
        det.pretrain(lambda root: pytest.fail("no pretraining data is needed"))
        before = {k: v.float().clone() for k, v in det.detection_model.state_dict().items()}
        det.retrain(write_yolo_dataset(tmp_path / "ds", frames, truths, ["a", "b", "c"]), "r")
        after = det.detection_model.state_dict()
        # The largest change of a layer's weights, relative to their scale.
        change = {k: float((after[k].float() - before[k]).abs().max() / before[k].abs().max())
                  for k in before if k.endswith("conv.weight")}
        backbone = max(v for k, v in change.items() if int(k.split(".")[1]) < 10)
        head = max(v for k, v in change.items() if int(k.split(".")[1]) >= 10)
        return backbone, head

    frozen_backbone, frozen_head = backbone_and_head_change(10)
    free_backbone, _ = backbone_and_head_change(0)
    # ultralytics saves weights in half precision: a frozen layer moves only by its rounding.
    assert frozen_backbone < 1e-3 < frozen_head
    assert free_backbone > 10 * frozen_backbone
    with pytest.raises(eal.InputError, match="retrain_freeze"):
        DetectorConfig(retrain_freeze=-1)


@pytest.mark.slow
def test_training_skips_ultralytics_validation_and_runs_channels_last(tmp_path, monkeypatch):
    from ultralytics.models.yolo.detect import DetectionValidator

    def refuse(self, *args, **kwargs):
        raise AssertionError("ultralytics' validator ran")

    monkeypatch.setattr(DetectionValidator, "__call__", refuse)
    # The CPU training runs in the channels-last layout.
    import torch

    import eal.detector.model as model_module

    layouts = []

    def record_layout(trainer):
        channels_last(trainer)
        layouts.extend(p.is_contiguous(memory_format=torch.channels_last)
                       for p in trainer.model.parameters() if p.ndim == 4 and p.shape[-1] > 1)

    channels_last = model_module.channels_last_on_cpu
    monkeypatch.setattr(model_module, "channels_last_on_cpu", record_layout)
    monkeypatch.setenv("EAL_CACHE", str(tmp_path / "cache"))
    det = Detector(DetectorConfig(image_size=64, pretrain_epochs=0, retrain_epochs=1, batch=2),
                   ["a", "b"], tmp_path / "work")
    det.pretrain(lambda root: pytest.fail("no pretraining data is needed"))
    frames = [np.full((64, 64, 3), 90, np.uint8)] * 2
    truths = [GroundTruth(np.array([[4, 4, 40, 40]], np.float32), np.array([1]))] * 2
    weights = det.retrain(write_yolo_dataset(tmp_path / "ds", frames, truths, ["a", "b"]), "r")
    assert weights.name == "last.safetensors" and weights.exists()
    assert layouts and all(layouts)


def test_devices_resolve_or_fall_back_with_a_note(monkeypatch):
    import torch

    from eal.detector import resolve_device

    assert resolve_device("cpu") == ("cpu", "")
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    device, note = resolve_device("0")
    assert device == "cpu" and "no CUDA" in note
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    monkeypatch.setattr(torch.cuda, "device_count", lambda: 1)
    assert resolve_device("cuda:0") == ("cuda:0", "")
    with pytest.raises(eal.InputError, match="names CUDA device 7, but this machine has 1"):
        resolve_device("cuda:7")
    with pytest.raises(eal.InputError, match="CUDA device 1"):
        resolve_device("0,1")


def test_torch_devices_of_the_settings():
    from eal.detector import torch_device

    assert [str(torch_device(d)) for d in ("cpu", "0", "cuda:1", "0,1")] == [
        "cpu", "cuda:0", "cuda:1", "cuda:0"]


@pytest.mark.needs_hardware("a CUDA GPU")
def test_the_detector_predicts_and_retrains_on_the_gpu(tmp_path, monkeypatch):
    """device = "0" reaches torch and ultralytics: the model sits on the GPU, predicts what it
    predicts on the CPU, and a retrain runs there."""
    import torch

    if not torch.cuda.is_available():
        pytest.skip("no CUDA device")
    monkeypatch.setenv("EAL_CACHE", str(tmp_path / "cache"))
    config = DetectorConfig(image_size=64, pretrain_epochs=0, retrain_epochs=1, device="0")
    gpu = Detector(config, ["a", "b"], tmp_path / "gpu")
    gpu.pretrain(lambda root: pytest.fail("no pretraining data is needed"))
    assert next(gpu.detection_model.parameters()).device.type == "cuda"
    cpu = Detector(replace(config, device="cpu"), ["a", "b"], tmp_path / "cpu")
    cpu.load(gpu.initial_weights)
    rng = np.random.default_rng(0)
    frames = [rng.integers(0, 255, (64, 64, 3), dtype=np.uint8) for _ in range(3)]
    for a, b in zip(gpu.predict(frames, conf=0.001), cpu.predict(frames, conf=0.001),
                    strict=True):
        np.testing.assert_allclose(a.scores[:5], b.scores[:5], rtol=1e-2, atol=1e-3)
    truths = [GroundTruth(np.array([[8, 8, 40, 40]], np.float32), np.array([0]))] * 3
    data = write_yolo_dataset(tmp_path / "data", frames, truths, ["a", "b"])
    gpu.retrain(data, "gpu")
    assert gpu.weights is not None and Path(gpu.weights).is_file()

