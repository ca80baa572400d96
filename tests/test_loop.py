"""Algorithm 1: buffer moves with a test-double detector, config validation, and the whole
loop end to end with a real, tiny YOLO."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

import eal
from eal.config import PRESETS, load_config
from eal.detections import Detections
from eal.envs.suite import ADAPTATION_HOUSES, suite_class_names, suite_env
from eal.loop import ActiveLearningRounds, CollectionBuffer, LatticeWalk

pytest.importorskip("mujoco")
torch = pytest.importorskip("torch")


class FakeDetector:
    """Predicts one box per frame from the frame's brightness; counts retrains."""

    def __init__(self, n_classes):
        self.class_names = suite_class_names()[:n_classes]
        self.weights = None
        self.version = 0
        self.retrained_on: list[int] = []
        self.unlabelled_on: list[int] = []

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

    def retrain(self, data_yaml, tag, unlabelled=()):
        self.version += 1
        labels = list((Path(data_yaml).parent / "labels").glob("*.txt"))
        self.retrained_on.append(len(labels))
        self.unlabelled_on.append(len(unlabelled))
        assert all(f.dtype == np.uint8 and f.ndim == 3 for f in unlabelled[:2])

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
        loop = ActiveLearningRounds(config, det, (frames, truths), LatticeWalk(config, env),
                                    tmp_path, progress=lambda s: None)
        metrics = loop.run()
    assert [m["round"] for m in metrics] == [0, 1, 2, 3]
    assert all(0 <= m["score_nonzero_fraction"] <= 1 for m in metrics[1:])
    assert len(loop.collector.trajectory) == 3 * 12  # exactly T steps a round
    assert len(loop.annotated) == 6 and det.retrained_on == [2, 4, 6]
    assert set(loop.annotated) <= set(range(len(loop.buffer)))
    # Each retrain is offered the buffer's unannotated frames (for pseudo-labels).
    assert det.unlabelled_on[-1] == len(loop.buffer) - 6 and min(det.unlabelled_on) > 0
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
    seen_again = Detections(np.array([[0, 0, 2, 2]]), np.array([1]), np.array([0.5]))
    assert buf.add(a + 2, 5, seen_again) == 0
    # One view per state: its frame is kept (written once), its prediction is the newest.
    assert len(buf) == 2 and buf.frames[0][0, 0, 0] == 0 and len(buf.predictions[0]) == 1


def test_frames_on_disk_are_written_once_read_on_demand_and_adopted(tmp_path):
    from eal.frames import FrameStore

    store = FrameStore(tmp_path / "frames", cache=2)
    frames = [np.full((8, 8, 3), k, np.uint8) for k in range(5)]
    for k, rgb in enumerate(frames):
        assert store.append(rgb, key=(k, 10 * k)) == k
    assert len(store) == 5 and len(list((tmp_path / "frames").glob("frame_*.npy"))) == 5
    assert store.nbytes_in_memory() == 2 * frames[0].nbytes  # only the cache stays
    assert [int(f[0, 0, 0]) for f in store] == [0, 1, 2, 3, 4]
    assert [int(f[0, 0, 0]) for f in store[1:3]] == [1, 2] and int(store[-1][0, 0, 0]) == 4
    with pytest.raises(IndexError):
        store[5]
    # A new attempt takes over the frames whose keys match, dropping what came after.
    again = FrameStore(tmp_path / "frames")
    assert not again.adopt([(0, 0), (1, 99)])
    assert again.adopt([(0, 0), (1, 10), (2, 20)]) and len(again) == 3
    assert len(list((tmp_path / "frames").glob("frame_*.npy"))) == 3
    assert int(again[2][0, 0, 0]) == 2
    again.clear()
    assert len(again) == 0 and not list((tmp_path / "frames").glob("frame_*"))
    # By reference (a replay dataset's files): nothing is written, each read goes to the file.
    reads = []
    by_ref = FrameStore(reader=lambda ref: reads.append(ref) or frames[ref], cache=1)
    for k in range(3):
        by_ref.append(frames[k], ref=k)
    assert [int(f[0, 0, 0]) for f in by_ref] == [0, 1, 2] and reads == [0, 1, 2]
    assert int(by_ref[2][0, 0, 0]) == 2 and reads == [0, 1, 2]  # the cached one
    with pytest.raises(eal.InputError, match="needs each frame's ref"):
        by_ref.append(frames[0])
    with pytest.raises(eal.InputError, match="not both"):
        FrameStore(tmp_path / "x", reader=lambda ref: frames[0])
    buffer = CollectionBuffer(frames=FrameStore(tmp_path / "b"))
    buffer.add(frames[3], 7, Detections.empty())
    assert buffer.adopt([7]) is False  # only an empty buffer adopts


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
    # Values that used to pass the load and fail (or abort) minutes later.
    ({"kappa": float("inf")}, "kappa must be a finite number"),
    ({"kappa": True}, "kappa must be float"),
    ({"forest_trees": 1099511627776}, "forest_trees must be at most 10,000"),
    ({"candidates": 10**9}, "candidates must be at most"),
    ({"detector": {"retrain_lr": float("inf")}}, "retrain_lr must be finite"),
    ({"detector": {"pretrain_lr": float("nan")}}, "pretrain_lr must be finite"),
    ({"detector": {"retrain_warmup_epochs": float("inf")}}, "retrain_warmup_epochs"),
    ({"detector": {"device": "banana"}}, "device must be 'cpu'"),
    ({"detector": {"device": "cuda:x"}}, "device must be 'cpu'"),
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
                 "weights/round_00.safetensors", "weights/round_02.safetensors",
                 "annotations/data.yaml", "selections/round_02.json"):
        assert (out / name).exists(), name
    card = json.loads((out / "weights" / "round_02.json").read_text())
    assert card["adaptation"]["interpolation_alpha"] == 1.0 and card["annotated_frames"] == 4
    assert card["adaptation"]["pseudo_label_missed"] == "boxes"  # every option is recorded
    assert card["retrained_weights"] is None  # alpha 1: the retrained weights are the adapted
    import torch

    assert card["machine"]["torch_threads"] == torch.get_num_threads()
    assert card["machine"]["device"] == "cpu"
    saved = json.loads((out / "config.json").read_text())
    assert saved["score"] == "entropy" and saved["detector"]["image_size"] == 160
    with pytest.raises(SystemExit) as refused:  # argparse: not one of the agents
        main(["run", "--config", str(path), "--out", str(out), "--agent", "nope"])
    assert refused.value.code == 2
    assert main(["run", "--config", str(path), "--out", str(out), "--set", "agent=nope"]) == 2

    # eal diagnose on the real run: its buffer re-rendered, every score ranked against the
    # frames' real errors, one row per score and setting.
    assert main(["diagnose", str(out), "--score-study", "--confidences", "0.1", "0.2"]) == 0
    folder = out / "diagnostics"
    report = (folder / "diagnostics.md").read_text()
    assert "| Entropy, Adaptive | 2 |" in report and "| discrepancy | 0.2 | 24 / 16 |" in report
    study = (folder / "score_study.csv").read_text().splitlines()
    assert len(study) == 1 + 2 * (3 + 4)  # 2 confidences x (3 region settings + 4 scores)
    assert len((folder / "selection.csv").read_text().splitlines()) == 1 + 2
    assert main(["diagnose", str(out), "--score-study", "--round", "3"]) == 2
    assert main(["diagnose", str(out), "--score-study", "--study-score", "magic"]) == 2
    assert main(["diagnose", str(out), "--confidences", "1.5"]) == 2


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["run", "--preset", "huge"], "unknown preset"),
        (["run", "--resume", "/nonexistent/run"], "holds no run"),
        (["run", "--config", "/nonexistent.toml"], "does not exist"),
        (["report", "/nonexistent/dir"], "is neither a folder of runs nor a runs.csv"),
        (["sweep", "--config", "/nonexistent.toml", "--out", "/tmp/x"], "does not exist"),
    ],
)
def test_cli_bad_options_exit_2_with_a_message(argv, message, capsys):
    from eal.cli import main

    assert main(argv) == 2
    assert message in capsys.readouterr().err


def test_the_held_out_set_is_the_same_for_every_seed_and_score(tmp_path, monkeypatch):
    """Paper §IV-C: a house's held-out set is static, independent of the run and the method."""
    pytest.importorskip("mujoco")
    import eal.run as run_module
    from eal.config import PRESETS

    monkeypatch.setenv("EAL_CACHE", str(tmp_path / "cache"))
    seen = []

    class Captured(Exception):
        pass

    class FakeDetector:
        def __init__(self) -> None:
            self.provenance = {"source": "test"}

    def capture(config, detector, eval_set, collector, run_dir, **kwargs):
        eval_frames, eval_truths = eval_set
        seen.append((eval_frames.copy(), [t.classes.tolist() for t in eval_truths]))
        raise Captured

    import eal.backends.house as house_backend

    monkeypatch.setattr(house_backend, "suite_detector", lambda *a, **k: FakeDetector())
    import eal.loop.rounds

    monkeypatch.setattr(eal.loop.rounds, "ActiveLearningRounds", capture)
    base = replace(PRESETS["quick"], eval_frames=3,
                   detector=replace(PRESETS["quick"].detector, image_size=64))
    for k, (seed, score, agent) in enumerate([(0, "discrepancy", "adaptive"),
                                              (7, "random", "frontier")]):
        with pytest.raises(Captured):
            run_module.run(replace(base, seed=seed, score=score, agent=agent),
                           tmp_path / f"run{k}", progress=lambda _: None)
    (frames_a, classes_a), (frames_b, classes_b) = seen
    np.testing.assert_array_equal(frames_a, frames_b)
    assert classes_a == classes_b


class SavingFakeDetector(FakeDetector):
    """A fake whose every retrain writes weights (its version) that ``load`` reads back."""

    def __init__(self, n_classes, folder):
        super().__init__(n_classes)
        self.folder = folder

    def retrain(self, data_yaml, tag, unlabelled=()):
        super().retrain(data_yaml, tag, unlabelled)
        self.weights = self.folder / f"{tag}.safetensors"
        self.weights.parent.mkdir(parents=True, exist_ok=True)
        self.weights.write_text(str(self.version))

    def load(self, weights):
        self.version = int(Path(weights).read_text())
        self.weights = Path(weights)


def _fake_run(out, det, resnet, rounds=3, resume=False, lines=None):
    config = load_config("quick", overrides={"rounds": rounds, "steps": 6, "annotations": 2,
                                             "eval_frames": 2, "score": "random",
                                             "forest_trees": 3, "resnet_weights": resnet})
    with suite_env(ADAPTATION_HOUSES[0], image_size=64) as env:
        frames = np.zeros((2, 64, 64, 3), np.uint8)
        truths = [env.ground_truth()] * 2
        loop = ActiveLearningRounds(config, det, (frames, truths), LatticeWalk(config, env), out,
                                    progress=(lines.append if lines is not None
                                              else lambda s: None))
        return loop, loop.run(resume=resume)


def test_a_damaged_last_checkpoint_falls_back_to_the_previous_round(tmp_path, resnet_file):
    straight, _ = _fake_run(tmp_path / "straight", SavingFakeDetector(5, tmp_path / "w1"),
                            resnet_file)
    out = tmp_path / "broken"
    _fake_run(out, SavingFakeDetector(5, tmp_path / "w2"), resnet_file)
    last = out / "state" / "round_03.json"
    last.write_text(last.read_text()[:40])  # truncated, as by a crash mid-write elsewhere
    # A wrong answer left in the oracle folder (a class the detector does not have).
    answer = sorted((out / "oracle").glob("*.json"))[0]
    saved = json.loads(answer.read_text())
    saved["classes"] = [-1] * len(saved["classes"]) or [-1]
    saved["boxes"] = saved["boxes"] or [[0, 0, 1, 1]]
    answer.write_text(json.dumps(saved))
    lines: list[str] = []
    loop, metrics = _fake_run(out, SavingFakeDetector(5, tmp_path / "w3"), resnet_file,
                              resume=True, lines=lines)
    assert any("round 3 is damaged" in line for line in lines)
    assert any("resuming after round 2" in line for line in lines)
    assert any("not usable" in line and "class id" in line for line in lines)
    assert [m["round"] for m in metrics] == [0, 1, 2, 3]
    assert loop.collector.trajectory == straight.collector.trajectory
    assert sorted(loop.annotated) == sorted(straight.annotated)


def test_checkpoints_are_ordered_by_round_number_not_as_text(tmp_path, resnet_file):
    loop, _ = _fake_run(tmp_path / "run", SavingFakeDetector(5, tmp_path / "w"), resnet_file,
                        rounds=1)
    state = json.loads((tmp_path / "run" / "state" / "round_01.json").read_text())
    for r in (99, 100):  # as text, "round_100" sorts before "round_99"
        metrics = state["metrics"] + [{"round": k} for k in range(len(state["metrics"]), r + 1)]
        (tmp_path / "run" / "state" / f"round_{r:02d}.json").write_text(
            json.dumps({**state, "round": r, "metrics": metrics}))
        (tmp_path / "run" / "weights" / f"round_{r:02d}.safetensors").write_text("1")
    from eal.loop.checkpoints import intact_checkpoints

    intact = intact_checkpoints(loop.run_dir, 5, loop.collector.state_problem, lambda s: None)
    assert [r for r, _ in intact][:2] == [100, 99]


def test_a_run_folder_belongs_to_one_run(tmp_path, monkeypatch, capsys):
    import eal.run as run_module
    from eal.cli import main
    from eal.run_dir import RunDir

    out = tmp_path / "run"
    with RunDir(out).lock():  # another run holds the folder
        assert main(["run", "--out", str(out), "--house", "1000"]) == 2
        assert "in use by another run" in capsys.readouterr().err
    (out / "metrics.json").write_text("{}")  # a used folder
    assert main(["run", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "already holds files" in err and "--overwrite" in err

    class Stop(Exception):
        pass

    def stop(*args, **kwargs):
        raise Stop

    import eal.backends.house as house_backend

    monkeypatch.setattr(house_backend, "suite_detector", stop)
    with pytest.raises(Stop):
        run_module.run(PRESETS["quick"], out, progress=lambda _: None, overwrite=True)
    assert not (out / "metrics.json").exists() and (out / "config.json").exists()

    # --resume with a config.json edited since the start is refused, naming the setting.
    saved = json.loads((out / "config.json").read_text())
    (out / "config.json").write_text(json.dumps({**saved, "score": "oracle"}))
    assert main(["run", "--resume", str(out)]) == 2
    err = capsys.readouterr().err
    assert "started with other settings" in err and "score 'discrepancy' -> 'oracle'" in err


@pytest.mark.parametrize(("change", "why"), [
    ({"annotated": [0, 0]}, "annotated frames"),
    ({"annotated": [10_000]}, "annotated frames"),
    ({"annotated": ["a"]}, "annotated frames"),
    ({"rng": {"bit_generator": "PCG64", "state": "junk"}}, "generator state"),
    ({"rng": 5}, "generator state"),
    ({"class_ap": [0.1]}, "per-class AP"),
    ({"class_ap": "x"}, "per-class AP"),
    ({"metrics": []}, "metrics"),
    ({"buffer_states": [10**12], "annotated": []}, "outside the lattice"),
    ({"buffer_states": "abc", "annotated": []}, "not a list"),
    ({"trajectory": [-1]}, "trajectory"),
    ({"visited": [10**9]}, "visited"),
    ({"agent": []}, "agent state"),
])
def test_a_checkpoint_with_wrong_contents_falls_back_and_says_why(tmp_path, resnet_file,
                                                                    change, why):
    out = tmp_path / "run"
    _fake_run(out, SavingFakeDetector(5, tmp_path / "w1"), resnet_file, rounds=2)
    path = out / "state" / "round_02.json"
    path.write_text(json.dumps({**json.loads(path.read_text()), **change}))
    lines: list[str] = []
    _, metrics = _fake_run(out, SavingFakeDetector(5, tmp_path / "w2"), resnet_file, rounds=2,
                           resume=True, lines=lines)
    assert any("round 2 is damaged" in line and why in line for line in lines), lines
    assert any("resuming after round 1" in line for line in lines)
    assert [m["round"] for m in metrics] == [0, 1, 2]


@pytest.mark.parametrize("damage", ["truncated", "object array", "wrong offsets",
                                    "bad class"])
def test_damaged_saved_predictions_are_predicted_again(tmp_path, resnet_file, damage):
    out = tmp_path / "run"
    _fake_run(out, SavingFakeDetector(5, tmp_path / "w1"), resnet_file, rounds=2)
    path = out / "state" / "predictions_02.npz"
    if damage == "truncated":
        path.write_bytes(path.read_bytes()[:50])
    else:
        with np.load(path) as data:
            arrays = dict(data)
        if damage == "object array":
            arrays["boxes"] = np.array([object()] * 4, dtype=object)
        elif damage == "wrong offsets":
            arrays["offsets"] = arrays["offsets"][::-1].copy()
        else:
            arrays["classes"] = np.full_like(arrays["classes"], 99)
        np.savez(path.with_suffix(""), **arrays)  # numpy adds .npz
    lines: list[str] = []
    _, metrics = _fake_run(out, SavingFakeDetector(5, tmp_path / "w2"), resnet_file, rounds=3,
                           resume=True, lines=lines)
    assert any("saved predictions of round 2" in line for line in lines), lines
    assert [m["round"] for m in metrics] == [0, 1, 2, 3]


@pytest.mark.parametrize("damage", ["float64", "truncated", "pickle", "wrong shape"])
def test_damaged_frame_files_are_rendered_again(tmp_path, damage):
    from eal.frames import FrameStore, frame_file_ok

    store = FrameStore(tmp_path / "frames")
    for k in range(3):
        store.append(np.full((8, 8, 3), k, np.uint8), key=k)
    paths = sorted((tmp_path / "frames").glob("frame_*.npy"))
    assert all(frame_file_ok(p) for p in paths)
    bad = paths[1]
    if damage == "float64":
        np.save(bad, np.zeros((8, 8, 3)))
    elif damage == "truncated":
        bad.write_bytes(bad.read_bytes()[:-10])
    elif damage == "pickle":
        np.save(bad, np.array([{"a": 1}], dtype=object), allow_pickle=True)
    else:
        np.save(bad, np.zeros((8, 8), np.uint8))
    assert not frame_file_ok(bad)
    again = FrameStore(tmp_path / "frames")
    assert not again.adopt([0, 1, 2])  # the caller renders them again
    with pytest.raises(eal.InputError, match="frames"):
        store._recent.clear()
        store[1]
