"""The frozen box encoder for CCMS: a local ResNet file, or the detector's backbone."""

from __future__ import annotations

import numpy as np
import pytest

import eal

torch = pytest.importorskip("torch")
torchvision = pytest.importorskip("torchvision")

from eal.box_encoder import BoxEncoder, make_encoder  # noqa: E402


def _frames():
    rng = np.random.default_rng(0)
    images = [rng.integers(0, 255, (128, 160, 3), dtype=np.uint8) for _ in range(2)]
    boxes = [np.array([[10, 10, 60, 50], [80, 20, 150, 120]], np.float32),
             np.zeros((0, 4), np.float32)]
    return images, boxes


def test_resnet_from_a_local_file(tmp_path):
    torch.manual_seed(0)
    path = tmp_path / "resnet18.pt"
    torch.save(torchvision.models.resnet18(weights=None).state_dict(), path)
    enc = make_encoder(path, None)
    assert enc.source.startswith("resnet18:")
    images, boxes = _frames()
    feats = enc.encode(images, boxes)
    assert [f.shape for f in feats] == [(2, 256), (0, 256)]
    assert feats[0].dtype == np.float32 and np.all(np.isfinite(feats[0]))
    # A box's feature depends on what is inside it.
    other = enc.encode([images[1]], [boxes[0]])[0]
    assert not np.allclose(feats[0], other)


def test_bad_resnet_file(tmp_path):
    with pytest.raises(eal.InputError, match="does not exist"):
        make_encoder(tmp_path / "missing.pt", None)
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a checkpoint")
    with pytest.raises(eal.InputError, match="cannot load"):
        make_encoder(bad, None)
    with pytest.raises(eal.InputError):
        make_encoder(None, None)


def test_detector_backbone_fallback(tmp_path, monkeypatch):
    pytest.importorskip("ultralytics")
    from ultralytics.nn.tasks import DetectionModel

    model = DetectionModel("yolov5nu.yaml", nc=4, verbose=False)
    enc = BoxEncoder.from_yolo(model, "yolov5nu")
    assert enc.source == "detector-backbone:yolov5nu" and enc.stride == 16
    images, boxes = _frames()
    feats = enc.encode(images, boxes)
    assert feats[0].shape == (2, enc.dim) and feats[1].shape == (0, enc.dim)
    # Frozen: encoding never changes the detector.
    assert all(not p.requires_grad for p in enc.backbone.parameters())
    assert any(p.requires_grad for p in model.parameters())


def _yolo_encoder(**kwargs):
    pytest.importorskip("ultralytics")
    from ultralytics.nn.tasks import DetectionModel

    torch.manual_seed(0)
    return BoxEncoder.from_yolo(DetectionModel("yolov5nu.yaml", nc=4, verbose=False),
                                "yolov5nu", **kwargs)


def test_features_do_not_depend_on_the_batch():
    rng = np.random.default_rng(1)
    images = [rng.integers(0, 255, (96, 96, 3), dtype=np.uint8) for _ in range(5)]
    boxes = [np.array([[5, 5, 40 + k, 50]], np.float32) for k in range(5)]
    whole = _yolo_encoder(batch=16).encode(images, boxes)
    pieces = _yolo_encoder(batch=2).encode(images, boxes)
    for a, b in zip(whole, pieces, strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-6)
    with pytest.raises(eal.InputError, match="batch"):
        _yolo_encoder(batch=0)
    with pytest.raises(eal.InputError, match="one size"):
        _yolo_encoder().encode([images[0], images[0][:80]], boxes[:2])


def test_a_long_encoding_shows_a_progress_bar(capsys):
    rng = np.random.default_rng(2)
    images = [rng.integers(0, 255, (64, 64, 3), dtype=np.uint8) for _ in range(6)]
    boxes = [np.array([[5, 5, 40, 50]], np.float32)] * 6
    _yolo_encoder(batch=1).encode(images, boxes)  # 6 batches: a bar
    assert "encoding 6 frames" in capsys.readouterr().err
    _yolo_encoder(batch=16).encode(images, boxes)  # one batch: none
    assert "encoding" not in capsys.readouterr().err


def test_batch_starts_shows_a_bar_past_a_few_batches(capsys):
    from eal.progress import FEW_BATCHES, batch_starts

    few = batch_starts(FEW_BATCHES * 3, 3, "predicting")  # exactly FEW_BATCHES slices
    assert list(few) == [0, 3, 6, 9] and isinstance(few, range)
    assert capsys.readouterr().err == ""
    assert list(batch_starts(16, 3, "predicting")) == [0, 3, 6, 9, 12, 15]
    assert "predicting 16 frames" in capsys.readouterr().err


@pytest.mark.needs_hardware("a CUDA GPU")
def test_the_encoder_runs_on_the_detectors_gpu():
    if not torch.cuda.is_available():
        pytest.skip("no CUDA device")
    images, boxes = _frames()
    cpu = _yolo_encoder().encode(images, boxes)
    gpu_encoder = _yolo_encoder(device="cuda:0")
    assert next(gpu_encoder.backbone.parameters()).device.type == "cuda"
    gpu = gpu_encoder.encode(images, boxes)
    np.testing.assert_allclose(gpu[0], cpu[0], rtol=1e-3, atol=1e-4)
    assert gpu[0].dtype == np.float32


def test_torch_after_mujoco_does_not_crash(tmp_path):
    """Regression: triton's LLVM next to Mesa's (MuJoCo on a CPU) killed the process."""
    import subprocess
    import sys

    pytest.importorskip("mujoco")
    code = (
        "import numpy as np\n"
        "from eal.envs.house import HouseEnv\n"
        "env = HouseEnv(0, image_size=64)\n"
        "env.reset(seed=0)\n"
        "import torch, torchvision\n"
        "torch.use_deterministic_algorithms(True, warn_only=True)\n"
        "from eal.box_encoder import BoxEncoder\n"
        "enc = BoxEncoder(torch.nn.Conv2d(3, 4, 3, stride=16), 16, 'test', normalize=False)\n"
        "print(enc.encode([env.teleport(env.state).rgb], [np.array([[0, 0, 32, 32.0]])])[0]"
        ".shape)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=300, cwd=tmp_path)
    assert out.returncode == 0, out.stderr[-2000:]
    assert "(1, 4)" in out.stdout
