"""eal export: a run's adapted detector as ONNX or TorchScript, checked box by box against the
PyTorch model on held-out frames."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

import eal
from eal.detections import Detections
from eal.export import box_parity

pytest.importorskip("ultralytics")


def _det(boxes, classes):
    boxes = np.asarray(boxes, np.float32).reshape(-1, 4)
    return Detections(boxes, np.asarray(classes, np.int64), np.ones(len(boxes), np.float32),
                      np.ones((len(boxes), 2), np.float32) / 2)


def test_box_parity_by_hand():
    ref = [_det([[0, 0, 10, 10], [20, 20, 30, 30]], [0, 1]), _det([], [])]
    same = [_det([[20, 20, 30, 30], [0, 0, 10, 10]], [1, 0]), _det([], [])]
    assert box_parity(ref, same) == (2, 2, 1.0)
    # A box moved by 1 px of 10 (IoU 0.818), one of another class, one missing.
    moved = [_det([[1, 0, 11, 10], [20, 20, 30, 30]], [0, 0]), _det([[0, 0, 5, 5]], [0])]
    boxes, matched, _ = box_parity(ref, moved)
    assert (boxes, matched) == (2, 0)
    assert box_parity(ref, moved, min_iou=0.8)[1] == 1
    # One exported box cannot match two reference boxes.
    twice = [_det([[0, 0, 10, 10], [0, 0, 10, 10]], [0, 0])]
    assert box_parity(twice, [_det([[0, 0, 10, 10]], [0])])[:2] == (2, 1)


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    pytest.importorskip("mujoco")
    from eal.cli import main

    root = tmp_path_factory.mktemp("export")
    shipped = Path(eal.__file__).parent / "weights" / "quick-yolov5nu-320.safetensors"
    # The shipped detector (one that finds objects), adapted for one short round.
    config = {"rounds": 1, "steps": 4, "annotations": 2, "eval_frames": 6, "forest_trees": 3,
              "detector": {"model": str(shipped), "image_size": 128, "pretrain_epochs": 0,
                           "retrain_epochs": 1, "batch": 4, "retrain_interpolation": 0.5}}
    path = root / "tiny.json"
    path.write_text(json.dumps(config))
    run = root / "run"
    assert main(["run", "--config", str(path), "--out", str(run)]) == 0
    assert (run / "weights" / "round_01-retrained.safetensors").is_file()
    return run


@pytest.mark.slow
@pytest.mark.parametrize("fmt", ["onnx", "torchscript", "openvino"])
def test_an_export_reproduces_the_adapted_detector(tiny_run, tmp_path, fmt, monkeypatch):
    if fmt == "onnx":
        pytest.importorskip("onnx")
        pytest.importorskip("onnxruntime")
    if fmt == "openvino":
        pytest.importorskip("openvino")
    from eal.export import export_run

    result = export_run(tiny_run, fmt=fmt, out=tmp_path / fmt, check_frames=6,
                        progress=lambda line: None)
    # OpenVINO writes a folder (model.xml and its weights), the others one file.
    assert (result.path.is_dir() and list(result.path.glob("*.xml")) if fmt == "openvino"
            else result.path.is_file())
    assert result.round == 1 and result.frames == 6
    assert result.boxes > 0 and result.parity and result.worst_iou >= 0.99
    record = json.loads((tmp_path / fmt / "export.json").read_text())
    assert record["parity"]["ok"] and record["weights"] == "round_01.safetensors"
    assert record["image_size"] == 128
    # The round exported is the adapted detector the loop used, not the retrain's own.
    weights = tiny_run / "weights"
    assert (weights / "round_01.safetensors").read_bytes() != \
        (weights / "round_01-retrained.safetensors").read_bytes()


def test_export_refuses_what_it_cannot_export(tmp_path, capsys):
    from eal.cli import main
    from eal.export import export_run

    with pytest.raises(eal.InputError, match="not a run folder"):
        export_run(tmp_path, progress=lambda line: None)
    (tmp_path / "config.json").write_text(json.dumps({"rounds": 1}))
    with pytest.raises(eal.InputError, match="no round weights"):
        export_run(tmp_path, progress=lambda line: None)
    with pytest.raises(eal.InputError, match="format"):
        export_run(tmp_path, fmt="tensorrt", progress=lambda line: None)
    with pytest.raises(SystemExit) as stop:
        main(["export", str(tmp_path), "--format", "pickle"])
    assert stop.value.code == 2


@pytest.mark.slow
def test_a_whole_run_from_python(tmp_path):
    pytest.importorskip("mujoco")
    result = eal.run_experiment("quick", tmp_path / "run", progress=lambda line: None,
                                settings={"rounds": 1, "steps": 4, "annotations": 2,
                                          "eval_frames": 4, "forest_trees": 3,
                                          "detector": {"image_size": 64, "pretrain_epochs": 0,
                                                       "retrain_epochs": 1, "batch": 4}})
    assert result.out == tmp_path / "run" and len(result.map50) == 2
    assert result.config.rounds == 1 and result.metrics[1]["annotated_frames"] == 2
    assert json.loads((tmp_path / "run" / "metrics.json").read_text())["rounds"][1]["map50"] \
        == pytest.approx(result.map50[1], nan_ok=True)
    with pytest.raises(eal.InputError, match="unknown key"):
        eal.run_experiment("quick", tmp_path / "x", settings={"roundz": 1})
