"""Algorithm 1: buffer moves with a test-double detector, config validation, and the whole
loop end to end with a real, tiny YOLO."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

import eal
from eal.config import PRESETS, load_config
from eal.detections import Detections
from eal.envs.suite import ADAPTATION_HOUSES, suite_class_names, suite_env
from eal.loop import CollectionBuffer, RoundLoop

pytest.importorskip("mujoco")
torch = pytest.importorskip("torch")


class FakeDetector:
    """Predicts one box per frame from the frame's brightness; counts retrains."""

    def __init__(self, n_classes):
        self.class_names = suite_class_names()[:n_classes]
        self.weights = None
        self.version = 0
        self.retrained_on: list[int] = []

    def predict(self, frames, conf=None):
        out = []
        for f in frames:
            c = int(f.mean() * 7 + self.version) % len(self.class_names)
            out.append(Detections([[10, 10, 60, 60]], [c], [0.9],
                                  np.eye(len(self.class_names))[[c]]))
        return out

    def evaluate(self, frames, truths):
        from eal.evaluation import evaluate

        return evaluate(self.predict(frames, conf=0.001), truths, len(self.class_names))

    def retrain(self, data_yaml, tag):
        self.version += 1
        labels = list((Path(data_yaml).parent / "labels").glob("*.txt"))
        self.retrained_on.append(len(labels))

    detection_model = None


@pytest.fixture
def resnet_file(tmp_path):
    import torchvision

    path = tmp_path / "resnet18.pt"
    torch.save(torchvision.models.resnet18(weights=None).state_dict(), path)
    return str(path)


@pytest.mark.parametrize("score", ["discrepancy", "oracle"])
def test_buffer_moves_of_algorithm_1(tmp_path, resnet_file, score):
    config = load_config("quick", overrides={"rounds": 3, "steps": 12, "annotations": 2,
                                             "eval_frames": 2, "score": score,
                                             "forest_trees": 5, "resnet_weights": resnet_file})
    det = FakeDetector(len(suite_class_names()))
    with suite_env(ADAPTATION_HOUSES[0], image_size=96) as env:
        frames = np.zeros((2, 96, 96, 3), np.uint8)
        truths = [env.ground_truth()] * 2
        loop = RoundLoop(config, env, det, frames, truths, tmp_path, progress=lambda s: None)
        metrics = loop.run()
    assert [m["round"] for m in metrics] == [0, 1, 2, 3]
    assert len(loop.trajectory) == 3 * 12  # exactly T steps a round
    assert len(loop.annotated) == 6 and det.retrained_on == [2, 4, 6]
    assert set(loop.annotated) <= set(range(len(loop.buffer)))
    chosen = []
    for r in (1, 2, 3):
        sel = json.loads((tmp_path / "selections" / f"round_{r:02d}.json").read_text())
        frames_r = [s["frame"] for s in sel["selected"]]
        assert len(frames_r) == 2 and not set(frames_r) & set(chosen)  # never twice
        chosen += frames_r
        assert sel["feature_encoder"].startswith("resnet18:")
    # After each retrain every buffer prediction comes from the new model.
    assert all(p.classes[0] == int(f.mean() * 7 + 3) % len(det.class_names)
               for p, f in zip(loop.buffer.predictions, loop.buffer.frames, strict=True))
    assert (tmp_path / "metrics.csv").exists() and (tmp_path / "annotations" / "data.yaml").exists()
    assert len(list((tmp_path / "annotations" / "images").glob("*.png"))) == 6


def test_collection_buffer_keeps_one_frame_per_state():
    buf = CollectionBuffer()
    a = np.zeros((4, 4, 3), np.uint8)
    assert buf.add(a, 5, Detections.empty()) == 0
    assert buf.add(a + 1, 7, Detections.empty()) == 1
    assert buf.add(a + 2, 5, Detections.empty()) == 0
    assert len(buf) == 2 and buf.frames[0][0, 0, 0] == 2


BAD_CONFIGS = [
    ({"roundz": 3}, "unknown key"),
    ({"rounds": 0}, "rounds must be an int >= 1"),
    ({"rounds": "3"}, "rounds must be int"),
    ({"annotations": 500, "steps": 10}, "must not exceed steps"),
    ({"score": "magic"}, "score must be one of"),
    ({"agent": "teleport"}, "agent must be one of"),
    ({"surrogate": "xgboost"}, "surrogate must be one of"),
    ({"detector": {"image_size": 100}}, "multiple of 32"),
    ({"detector": {"lr": 0.1}}, "unknown key"),
    ({"detector": 3}, "must be a table"),
    ({"resnet_weights": "/nonexistent.pt"}, "does not exist"),
]


@pytest.mark.parametrize(("data", "message"), BAD_CONFIGS)
def test_bad_config_files(tmp_path, data, message):
    path = tmp_path / "run.json"
    path.write_text(json.dumps(data))
    with pytest.raises(eal.InputError, match=message):
        load_config("quick", path)


def test_presets_and_toml(tmp_path):
    assert PRESETS["paper"].rounds == 10 and PRESETS["paper"].steps == 400
    assert PRESETS["paper"].annotations == 20 and PRESETS["paper"].detector.image_size == 640
    path = tmp_path / "run.toml"
    path.write_text('rounds = 2\n[detector]\nretrain_epochs = 3\n')
    cfg = load_config("quick", path, {"seed": 4, "surrogate": "rust"})
    assert cfg.rounds == 2 and cfg.detector.retrain_epochs == 3 and cfg.seed == 4
    assert cfg.surrogate == "rust" and PRESETS["quick"].surrogate == "sklearn"
    with pytest.raises(eal.InputError, match="unknown preset"):
        load_config("huge")
    with pytest.raises(eal.InputError, match="cannot parse"):
        (tmp_path / "bad.json").write_text("{")
        load_config("quick", tmp_path / "bad.json")


@pytest.mark.slow
def test_eal_run_end_to_end_with_a_real_tiny_yolo(tmp_path, monkeypatch):
    """The main job, shrunk: real MuJoCo frames, real ultralytics training and inference."""
    pytest.importorskip("ultralytics")
    from eal.cli import main

    monkeypatch.setenv("EAL_CACHE", str(tmp_path / "cache"))
    config = {"rounds": 2, "steps": 10, "annotations": 2, "eval_frames": 4, "forest_trees": 5,
              "detector": {"image_size": 160, "pretrain_houses": 2, "pretrain_frames": 4,
                           "pretrain_epochs": 1, "retrain_epochs": 1, "batch": 4}}
    path = tmp_path / "tiny.json"
    path.write_text(json.dumps(config))
    out = tmp_path / "run"
    assert main(["run", "--config", str(path), "--out", str(out), "--score", "entropy"]) == 0
    metrics = json.loads((out / "metrics.json").read_text())
    assert [r["round"] for r in metrics["rounds"]] == [0, 1, 2]
    assert metrics["rounds"][-1]["annotated_frames"] == 4
    for name in ("config.json", "metrics.csv", "plots/map50.png", "plots/house_map.png",
                 "weights/round_00.pt", "weights/round_02.pt", "annotations/data.yaml",
                 "selections/round_02.json"):
        assert (out / name).exists(), name
    saved = json.loads((out / "config.json").read_text())
    assert saved["score"] == "entropy" and saved["detector"]["image_size"] == 160
    assert main(["run", "--config", str(path), "--out", str(out), "--agent", "nope"]) == 2


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["run", "--preset", "huge"], "unknown preset"),
        (["run", "--resume", "/nonexistent/run"], "holds no run"),
        (["run", "--config", "/nonexistent.toml"], "does not exist"),
        (["run", "--score", "magic"], "score must be one of"),
        (["report", "/nonexistent/dir"], "is not a folder"),
        (["sweep", "--config", "/nonexistent.toml", "--out", "/tmp/x"], "does not exist"),
    ],
)
def test_cli_bad_options_exit_2_with_a_message(argv, message, capsys):
    from eal.cli import main

    assert main(argv) == 2
    assert message in capsys.readouterr().err
