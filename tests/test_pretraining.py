"""The initial detector: `eal pretrain` and its model card, the shipped weights and the card
check that decides whether a run may use them, resumable pretraining."""

from __future__ import annotations

import json
import shutil
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

import eal
from eal.cards import load_card
from eal.config import PRESETS, QUICK_DETECTOR
from eal.detector import DetectorConfig, file_sha256

pytest.importorskip("torch")
pytest.importorskip("ultralytics")
pytest.importorskip("mujoco")

import eal.pretraining as pretraining  # after the skips: it imports the suite

TINY = DetectorConfig(image_size=64, pretrain_houses=2, pretrain_frames=3, pretrain_epochs=1,
                      pretrain_min_objects=1, batch=4)


@pytest.fixture
def cache(tmp_path, monkeypatch):
    monkeypatch.setenv("EAL_CACHE", str(tmp_path / "cache"))
    return tmp_path / "cache"


def _ship(folder: Path, result, **card_changes) -> None:
    """Places a pretrain result in ``folder`` as shipped weights, its card edited."""
    folder.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(result.weights, folder / "tiny.safetensors")
    (folder / "tiny.json").write_text(json.dumps({**result.card, **card_changes}))


@pytest.mark.slow
def test_pretrain_writes_weights_and_a_complete_card(cache, tmp_path):
    lines = []
    result = eal.pretrain(TINY, out=tmp_path / "out", eval_frames=2, progress=lines.append)
    card = result.card
    assert card["format"] == "eal-model-card/1" and card["suite_version"] == "house-suite-v1"
    assert card["pretraining_houses"] == [0, 1] and set(card["fingerprints"]) == {"0", "1"}
    assert card["class_names"] == pretraining.suite_class_names()
    assert card["model"] == "yolov5nu.yaml" and card["image_size"] == 64
    assert card["settings"]["pretrain_frames"] == 3 and card["settings"]["optimizer"] == "SGD"
    assert card["wall_time_s"] > 0 and card["machine"]["device"] == "cpu"
    assert set(card["eval"]["map50"]) == {str(h) for h in range(1000, 1010)}
    assert card["sha256"] == file_sha256(result.weights)
    assert [e["epoch"] for e in card["epochs"]] == [1]
    assert any("epoch 1/1" in line and "left" in line for line in lines)  # progress
    assert (tmp_path / "out" / "initial.safetensors").exists()
    assert json.loads((tmp_path / "out" / "card.json").read_text()) == json.loads(
        result.card_path.read_text())
    # A second call reuses the cached weights: no training, the same file.
    again = eal.pretrain(TINY, evaluate=False, progress=lines.append)
    assert again.weights == result.weights and again.card["sha256"] == card["sha256"]


@pytest.mark.slow
def test_a_run_uses_shipped_weights_only_when_the_card_matches(cache, tmp_path, monkeypatch):
    made = eal.pretrain(TINY, evaluate=False, progress=lambda _: None)
    shipped = tmp_path / "shipped"
    monkeypatch.setattr(pretraining, "SHIPPED_DIR", shipped)

    def fresh_detector():
        shutil.rmtree(cache / "detectors")  # nothing cached: shipped or pretrained
        lines: list[str] = []
        det = pretraining.suite_detector(TINY, tmp_path / "work", lines.append)
        return det, lines

    _ship(shipped, made)
    det, lines = fresh_detector()
    assert det.provenance["source"] == "shipped", lines
    assert file_sha256(det.initial_weights) == made.card["sha256"]

    for change, why in [({"suite_version": "house-suite-v0"}, "suite version"),
                        ({"fingerprints": {"0": "stale", "1": "stale"}}, "fingerprints"),
                        ({"sha256": "0" * 64}, "SHA-256")]:
        _ship(shipped, made, **change)
        det, lines = fresh_detector()
        assert det.provenance["source"] == "pretrained", change
        assert why in det.provenance["reason"] and any(why in line for line in lines)

    # Another configuration (other settings, so another key) never takes these weights.
    _ship(shipped, made)
    other = replace(TINY, pretrain_lr=0.02)
    shutil.rmtree(cache / "detectors")
    det = pretraining.suite_detector(other, tmp_path / "work", lambda _: None)
    assert det.provenance["source"] == "pretrained" and "other settings" in \
        det.provenance["reason"]


@pytest.mark.slow
def test_an_interrupted_pretraining_resumes_from_its_last_epoch(cache):
    config = replace(TINY, pretrain_epochs=3)

    class Stop(Exception):
        pass

    def stop_at_epoch_2(line: str) -> None:
        if "epoch 2/3" in line:
            raise Stop

    with pytest.raises(Stop):
        eal.pretrain(config, evaluate=False, progress=stop_at_epoch_2)
    folder = next((cache / "detectors").iterdir())
    assert (folder / "train" / "weights" / "last.safetensors").exists()
    assert not (folder / "initial.safetensors").exists()
    lines: list[str] = []
    result = eal.pretrain(config, evaluate=False, progress=lines.append)
    assert any("resuming" in line for line in lines)
    assert not any("epoch 1/3" in line for line in lines)  # epoch 1 was not trained again
    assert [e["epoch"] for e in result.card["epochs"]] == [1, 2, 3]


@pytest.mark.slow
def test_eal_pretrain_cli_and_its_weights_run(cache, tmp_path, capsys):
    from eal.cli import main

    out = tmp_path / "pre"
    assert main(["pretrain", "--houses", "1", "--frames", "3", "--epochs", "1",
                 "--image-size", "64", "--batch", "4", "--eval-frames", "2",
                 "--out", str(out)]) == 0
    assert (out / "initial.safetensors").exists() and (out / "card.json").exists()
    assert "card:" in capsys.readouterr().out
    config = {"rounds": 1, "steps": 4, "annotations": 1, "eval_frames": 2, "forest_trees": 3,
              "detector": {"image_size": 64, "retrain_epochs": 1, "batch": 4}}
    path = tmp_path / "tiny.json"
    path.write_text(json.dumps(config))
    run_dir = tmp_path / "run"
    assert main(["run", "--config", str(path), "--model", str(out / "initial.safetensors"),
                 "--out", str(run_dir)]) == 0
    saved = json.loads((run_dir / "config.json").read_text())
    assert saved["detector"]["model"] == str(out / "initial.safetensors")
    # An eal pretrain output is the initial detector as it is: not pretrained again.
    assert saved["initial_detector"]["source"] == "given"
    first = (run_dir / "weights" / "round_00.safetensors").read_bytes()
    assert first == (out / "initial.safetensors").read_bytes()


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--model", "yolov99zz.yaml"], "unknown model"),
        (["--image-size", "100"], "multiple of 32"),
        (["--model", "/nonexistent/w.pt"], "does not exist"),
        (["--houses", "65"], "houses must be in"),
        (["--epochs", "0"], "pretrain_epochs must each be >= 1"),
        (["--mosaic", "1.5"], "pretrain_mosaic must be in [0, 1]"),
        (["--eval-frames", "0"], "eval_frames"),
        (["--preset", "huge"], "unknown preset"),
    ],
)
def test_eal_pretrain_bad_options_exit_2(argv, message, capsys, cache):
    from eal.cli import main

    assert main(["pretrain", *argv]) == 2
    assert message in capsys.readouterr().err


def test_the_pretraining_mosaic_reaches_ultralytics_and_the_key(cache, tmp_path, monkeypatch):
    import eal.detector.model as model_module
    from eal.detector import Detector

    names = ["a", "b"]
    # Trainings made before the setting existed had mosaic 1.0: their keys are unchanged.
    assert replace(TINY, pretrain_mosaic=1.0).key(names) == TINY.key(names)
    assert replace(TINY, pretrain_mosaic=0.0).key(names) != TINY.key(names)
    seen: dict = {}

    class Stop(Exception):
        pass

    def train(**kwargs):
        seen.update(kwargs["args"])  # what ultralytics' trainer is given
        raise Stop

    monkeypatch.setattr(model_module, "train", train)
    det = Detector(replace(TINY, pretrain_mosaic=0.25), names, tmp_path / "work")
    with pytest.raises(Stop):
        det.pretrain(lambda root: tmp_path / "data.yaml")
    assert seen["mosaic"] == 0.25 and seen["fliplr"] == 0.5
    assert det.train_settings(1, 0.01, 0.25)["mosaic"] == 0.25


def test_the_shipped_weights_are_the_quick_presets_and_detect(cache, tmp_path):
    """The weights inside the package: their card matches the installed suite and the quick
    preset's recipe, and they find objects in a frame of an adaptation house."""
    from eal.detector import Detector
    from eal.envs.suite import static_eval_set, suite_class_names

    assert PRESETS["quick"].detector == QUICK_DETECTOR
    key = QUICK_DETECTOR.key(suite_class_names(), pretraining._dataset_for(
        QUICK_DETECTOR).key)
    weights, why = pretraining.find_shipped(key)
    assert weights is not None, why
    assert weights.stat().st_size < 10 * 2**20
    card = load_card(weights.with_suffix(".json"))
    assert card["eval"]["mean_map50"] >= 0.30 and card["image_size"] == 320
    det = Detector(QUICK_DETECTOR, suite_class_names(), tmp_path / "work")
    det.load(weights)
    evals = static_eval_set(1000, 4, 320)
    predictions = det.predict(list(evals.frames))
    assert sum(len(p) for p in predictions) > 0
    assert all(np.all(p.scores >= QUICK_DETECTOR.conf) for p in predictions)
