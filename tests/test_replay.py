"""The real-robot path: the replay dataset and its validation, trajectory-level selection,
the OWLv2 oracle and the human correction loop, and `eal run --env replay` end to end."""

from __future__ import annotations

import json
import shutil
import string
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

import eal
from eal.envs.protocol import GroundTruth
from eal.envs.replay import (
    ROBOT_ACTIONS,
    ReplayDataError,
    RobotLattice,
    load_replay,
    record_house_dataset,
)
from eal.review import ReviewOracle, ReviewPending, correction_log, export_review, import_review

pytest.importorskip("mujoco")


@pytest.fixture(scope="module")
def tiny(tmp_path_factory) -> Path:
    """A replay dataset filmed in house 1000: 4 trajectories of 10 steps at 128 px."""
    root = tmp_path_factory.mktemp("replay") / "tiny"
    record_house_dataset(root, trajectories=4, steps=10, heldout=6, pretrain=6, image_size=128,
                         seed=3, progress=False)
    return root


def _copy(tiny: Path, tmp_path: Path) -> Path:
    dest = tmp_path / "copy"
    shutil.copytree(tiny, dest)
    return dest


def _edit(root: Path, rel: str, change) -> None:
    data = json.loads((root / rel).read_text())
    change(data)
    (root / rel).write_text(json.dumps(data))


def test_recorded_dataset_loads_with_the_robot_lattice(tiny):
    ds = load_replay(tiny)
    assert len(ds.trajectories) == 4 and all(len(t) == 10 for t in ds.trajectories)
    assert len(ds.heldout) == 6 and len(ds.pretrain) == 6
    lat = ds.lattice
    assert lat.cell_m == 0.15 and lat.yaw_deg == 10.0 and lat.shape[2:] == (36, 3)
    assert lat.heights == ("sit", "crouch", "stand")
    seen = set()
    for t in ds.trajectories:
        assert t.actions[0] is None and set(t.actions[1:]) <= set(ROBOT_ACTIONS)
        seen |= set(t.actions[1:])
        assert all(lab is not None for lab in t.labels)
        # Consecutive poses differ by at most one action's worth.
        steps = np.hypot(*np.diff(t.poses[:, :2], axis=0).T)
        assert np.all(steps <= 0.15 + 1e-9)
    assert {"forward", "rotate_cw", "rotate_ccw"} <= seen
    frame = ds.read_frame(ds.trajectories[0].frames[0])
    assert frame.shape == (128, 128, 3) and frame.dtype == np.uint8
    assert frame.std() > 1  # a rendered view, not a blank image


def test_replay_env_plays_a_trajectory_back(tiny):
    from eal.envs.replay import ReplayEnv

    ds = load_replay(tiny)
    env = ReplayEnv(ds)
    obs = env.reset(2)
    t = ds.trajectories[2]
    assert obs.state == ds.lattice.states(t.poses[:1])[0]
    steps = [env.step() for _ in range(len(t) - 1)]
    assert env.done and [s.info["action"] for s in steps] == list(t.actions[1:])
    np.testing.assert_array_equal(steps[-1].observation.rgb, ds.read_frame(t.frames[-1]))
    assert len(env.ground_truth()) == len(t.labels[-1])
    with pytest.raises(eal.InputError, match="ended"):
        env.step()
    with pytest.raises(eal.InputError, match="out of range"):
        env.reset(9)


def test_robot_lattice_bins_poses():
    lat = RobotLattice(0.15, 10.0, ("sit", "crouch", "stand"), (1.0, 2.0), (10, 20, 36, 3))
    poses = np.array([[1.0, 2.0, 0.0, 0], [1.16, 2.31, 95.0, 2], [1.0, 2.0, 355.0, 1]])
    coords = lat.coords(lat.states(poses))
    np.testing.assert_array_equal(coords, [[0, 0, 0, 0], [2, 1, 10, 2], [0, 0, 0, 1]])
    feats = lat.features(lat.states(poses))
    assert feats.shape == (3, 5) and np.all(np.abs(feats) <= 1 + 1e-12)


BROKEN = [
    ("missing frame", lambda r: (r / "images/t000/0003.png").unlink(), "does not exist"),
    ("mismatched lengths", lambda r: _edit(r, "trajectories/001.json",
                                           lambda d: d["actions"].pop()), "mismatched lengths"),
    ("nan pose", lambda r: _edit(r, "trajectories/000.json",
                                 lambda d: d["poses"][2].update(x=float("nan"))),
     "finite numbers"),
    ("unknown height", lambda r: _edit(r, "trajectories/000.json",
                                       lambda d: d["poses"][1].update(height="jump")),
     "height 'jump'"),
    ("pose jump", lambda r: _edit(r, "trajectories/002.json",
                                  lambda d: d["poses"][5].update(x=d["poses"][5]["x"] + 3)),
     "jumps"),
    ("escaping path", lambda r: _edit(r, "trajectories/000.json",
                                      lambda d: d["frames"].__setitem__(0, "../../etc/passwd")),
     "leaves the dataset root"),
    ("absolute path", lambda r: _edit(r, "heldout.json",
                                      lambda d: d["frames"].__setitem__(0, "/etc/passwd")),
     "is absolute"),
    ("unknown class", lambda r: _edit(r, "heldout.json", lambda d: d["labels"].__setitem__(
        0, [{"class": "unicorn", "box": [1, 1, 5, 5]}])), "unknown class 'unicorn'"),
    ("box outside", lambda r: _edit(r, "heldout.json", lambda d: d["labels"].__setitem__(
        0, [{"class": d.get("x", "apple"), "box": [1, 1, 500, 5]}])), "outside"),
    ("rotation that moves", lambda r: _edit(r, "trajectories/001.json", lambda d: (
        d["actions"].__setitem__(4, "rotate_cw"),
        d["poses"][4].update(x=d["poses"][3]["x"] + 0.3, y=d["poses"][3]["y"]))),
     "the robot moved"),
    ("unknown action", lambda r: _edit(r, "trajectories/003.json",
                                       lambda d: d["actions"].__setitem__(2, "fly")),
     "not one of"),
    ("bad format", lambda r: _edit(r, "dataset.json", lambda d: d.update(format="v0")),
     "format must be"),
    ("no dataset", lambda r: (r / "dataset.json").unlink(), "dataset.json is missing"),
    ("unhashable heights", lambda r: _edit(r, "dataset.json", lambda d: d.setdefault(
        "lattice", {}).update(heights=[["sit"], ["stand"]])), "heights must be distinct"),
]


@pytest.mark.parametrize(("name", "damage", "message"), BROKEN, ids=[b[0] for b in BROKEN])
def test_broken_datasets_name_the_problem(tiny, tmp_path, name, damage, message):
    root = _copy(tiny, tmp_path)
    damage(root)
    with pytest.raises(ReplayDataError, match=message) as err:
        load_replay(root)
    assert isinstance(err.value, eal.InputError)


def test_problems_are_all_listed(tiny, tmp_path):
    root = _copy(tiny, tmp_path)
    (root / "images/t000/0001.png").unlink()
    (root / "images/t001/0002.png").unlink()
    with pytest.raises(ReplayDataError) as err:
        load_replay(root)
    assert len(err.value.problems) == 2


class CountingDetector:
    """A test double: one box per frame; the loop's frame encoder is not needed here."""

    detection_model = None
    weights = None

    def __init__(self, class_names):
        self.class_names = class_names

    def predict(self, frames, conf=None):
        from eal.detections import Detections

        return [Detections([[10, 10, 60, 60]], [0], [0.9]) for _ in frames]


def test_trajectory_choice_follows_the_summed_acquisition(tiny, tmp_path, monkeypatch):
    from dataclasses import replace

    import eal.loop.rounds
    from eal.config import PRESETS
    from eal.loop import ActiveLearningRounds, TrajectoryReplay

    monkeypatch.setattr(eal.loop.rounds, "make_encoder", lambda *a, **k: None)
    ds = load_replay(tiny)
    det = CountingDetector(ds.class_names)
    config = replace(PRESETS["quick"], env="replay", data=str(tiny), trajectories=2,
                     annotations=2, forest_trees=5)
    loop = TrajectoryReplay(config, ds)
    rounds = ActiveLearningRounds(config, det, (np.zeros((0, 128, 128, 3), np.uint8), []), loop,
                                  tmp_path, progress=lambda s: None)
    # The acquisition is high where x is large: the trajectory reaching furthest in x wins.
    loop.agent.surrogate.mean_std = lambda x: (x[:, 1] * 10, np.zeros(len(x)))
    sums = [float(np.sum(ds.lattice.features(ds.lattice.states(t.poses))[:, 1] * 10))
            for t in ds.trajectories]
    loop.collect(1)
    assert loop.chosen[0] == int(np.argmax(sums))
    assert loop.picks[0]["value"] == pytest.approx(max(sums))
    assert len(loop.chosen) == 2 and len(set(loop.chosen)) == 2
    assert len(rounds.buffer) == 20 and loop.frame_refs[10] == (loop.chosen[1], 0)
    pairs, ra, rb = loop.overlaps()
    assert len(pairs) + loop.skipped_pairs == 18
    assert np.all(pairs[:, 1] == pairs[:, 0] + 1)
    assert ra.shape == rb.shape == (len(pairs), 4)
    assert np.all(ra[:, 2:] > ra[:, :2]) and np.all(ra[:, 2:] <= 128)


# ---------------------------------------------------------------------------- the oracle


@pytest.fixture(scope="module")
def tiny_owl(tmp_path_factory) -> Path:
    """A randomly initialised, tiny OWLv2 with a character-level CLIP tokenizer, saved like
    a downloaded model (the real weights cannot be fetched here)."""
    torch = pytest.importorskip("torch")
    transformers = pytest.importorskip("transformers")
    folder = tmp_path_factory.mktemp("owl") / "owlv2-tiny"
    vocab = {"!": 0}  # id 0 is OWL's padding query: no real token may have it
    for c in string.ascii_lowercase + string.digits + "_-'":
        vocab[c] = len(vocab)
        vocab[c + "</w>"] = len(vocab)
    vocab["<|startoftext|>"] = len(vocab)
    vocab["<|endoftext|>"] = len(vocab)
    tokenizer = transformers.CLIPTokenizer(vocab=vocab, merges=[])
    torch.manual_seed(0)
    config = transformers.Owlv2Config(
        text_config={"vocab_size": len(vocab), "hidden_size": 32, "intermediate_size": 64,
                     "num_hidden_layers": 1, "num_attention_heads": 2,
                     "max_position_embeddings": 16, "bos_token_id": vocab["<|startoftext|>"],
                     "eos_token_id": vocab["<|endoftext|>"],
                     "pad_token_id": vocab["<|endoftext|>"]},
        vision_config={"hidden_size": 32, "intermediate_size": 64, "num_hidden_layers": 1,
                       "num_attention_heads": 2, "image_size": 64, "patch_size": 16},
        projection_dim=32)
    model = transformers.Owlv2ForObjectDetection(config).eval()
    with torch.no_grad():  # boxes from the patch grid (OWL's box bias), not random saturation
        model.box_head.dense2.weight.zero_()
        model.box_head.dense2.bias.zero_()
    model.save_pretrained(folder)
    transformers.Owlv2Processor(
        image_processor=transformers.Owlv2ImageProcessor(size={"height": 64, "width": 64}),
        tokenizer=tokenizer).save_pretrained(folder)
    return folder


def test_owl_oracle_proposes_boxes_inside_the_frame(tiny_owl):
    from eal.oracle import OwlOracle

    names = ["cup", "bottle", "plant"]
    owl = OwlOracle(tiny_owl, names, threshold=0.0)
    frames = [np.random.default_rng(k).integers(0, 255, (48, 80, 3), dtype=np.uint8)
              for k in range(2)]
    out = owl(frames)
    assert len(out) == 2
    for gt, rgb in zip(out, frames, strict=True):
        assert len(gt) > 0 and np.all(gt.classes < len(names))
        assert np.all(gt.boxes[:, 2] <= rgb.shape[1]) and np.all(gt.boxes[:, 3] <= rgb.shape[0])
        assert np.all(gt.boxes[:, :2] >= 0) and np.all(gt.boxes[:, 2:] > gt.boxes[:, :2])
    with pytest.raises(eal.InputError, match="local folder"):
        OwlOracle(tiny_owl / "missing", names)
    with pytest.raises(eal.InputError, match="uint8"):
        owl([np.zeros((4, 4), np.float32)])


NAMES = ["cup", "bottle", "plant"]


def _gt(boxes, classes):
    return GroundTruth(np.asarray(boxes, np.float32).reshape(-1, 4),
                       np.asarray(classes, np.int64))


def test_correction_log_names_every_change():
    proposed = _gt([[0, 0, 10, 10], [20, 20, 30, 30], [40, 40, 50, 50], [60, 0, 70, 10]],
                   [0, 1, 2, 0])
    corrected = _gt([[0, 0, 10, 10], [20, 20, 30, 30], [41, 41, 51, 52], [80, 80, 90, 90]],
                    [0, 2, 2, 1])
    log = correction_log(proposed, corrected, NAMES)
    assert log["kept"] == 1 and log["moved"] == 1
    assert log["relabelled"] == [{"from": "bottle", "to": "plant"}]
    assert log["added"] == ["bottle"] and log["removed"] == ["cup"]


@pytest.mark.parametrize("kind", ["label-studio", "coco"])
def test_review_round_trip(tmp_path, kind):
    frames = [3, 7]
    images = [np.zeros((40, 60, 3), np.uint8), np.zeros((40, 60, 3), np.uint8)]
    proposals = [_gt([[1, 2, 11, 12]], [0]), _gt([[5, 5, 25, 30], [30, 1, 50, 20]], [1, 2])]
    folder = export_review(tmp_path / "b", frames, images, proposals, NAMES)
    for name in ("tasks.json", "coco.json", "label_config.xml", "images/frame000003.png"):
        assert (folder / name).exists()
    sizes = [(60, 40), (60, 40)]
    if kind == "label-studio":
        tasks = json.loads((folder / "tasks.json").read_text())
        for task in tasks:  # a person accepts the proposals, then relabels one box
            task["annotations"] = [{"result": task["predictions"][0]["result"]}]
        tasks[1]["annotations"][0]["result"][1]["value"]["rectanglelabels"] = ["cup"]
        (folder / "corrected.json").write_text(json.dumps(tasks))
    else:
        coco = json.loads((folder / "coco.json").read_text())
        coco["annotations"][2]["category_id"] = 0
        (folder / "corrected.json").write_text(json.dumps(coco))
    back = import_review(folder / "corrected.json", frames, NAMES, sizes)
    np.testing.assert_allclose(back[0].boxes, proposals[0].boxes, atol=1e-3)
    np.testing.assert_array_equal(back[1].classes, [1, 0])
    with pytest.raises(eal.InputError, match="no corrections for frame"):
        import_review(folder / "corrected.json", [3, 7, 9], NAMES, [*sizes, (60, 40)])


def test_review_oracle_pauses_then_uses_the_corrections(tmp_path):
    calls = []

    def propose(images):
        calls.append(len(images))
        return [_gt([[1, 1, 20, 20]], [2]) for _ in images]

    images = {4: np.zeros((32, 32, 3), np.uint8), 9: np.zeros((32, 32, 3), np.uint8)}
    oracle = ReviewOracle(propose, images.__getitem__, NAMES, tmp_path / "review")
    with pytest.raises(ReviewPending) as pending:
        oracle([4, 9])
    folder = pending.value.folder
    tasks = json.loads((folder / "tasks.json").read_text())
    for task in tasks:
        task["annotations"] = [{"result": task["predictions"][0]["result"]}]
    tasks[0]["annotations"][0]["result"] = []  # the person removes frame 4's box
    (folder / "corrected.json").write_text(json.dumps(tasks))
    labels = oracle([4, 9])
    assert calls == [2]  # the proposals were saved, not asked for again
    assert len(labels[0]) == 0 and len(labels[1]) == 1
    log = [json.loads(line) for line in (tmp_path / "review" / "corrections.jsonl").open()]
    assert log[0]["frame"] == 4 and log[0]["removed"] == ["plant"]
    assert log[1]["kept"] == 1


# ---------------------------------------------------------------------------- end to end


RUN_TOML = """
rounds = 2
annotations = 3
trajectories = 1
forest_trees = 10
[detector]
model = "yolov5nu.yaml"
image_size = 128
pretrain_epochs = 1
retrain_epochs = 1
batch = 4
device = "cpu"
"""


@pytest.mark.slow
def test_eal_run_replay_end_to_end(tiny, tmp_path, monkeypatch):
    from eal.cli import main

    monkeypatch.setenv("EAL_CACHE", str(tmp_path / "cache"))
    (tmp_path / "run.toml").write_text(RUN_TOML)
    out = tmp_path / "run"
    assert main(["run", "--env", "replay", "--data", str(tiny), "--config",
                 str(tmp_path / "run.toml"), "--out", str(out)]) == 0
    metrics = json.loads((out / "metrics.json").read_text())["rounds"]
    assert [m["round"] for m in metrics] == [0, 1, 2]
    assert [m["steps"] for m in metrics] == [0, 10, 20]
    assert metrics[2]["annotated_frames"] == 6
    picks = json.loads((out / "trajectories.json").read_text())["picks"]
    assert len(picks) == 2 and picks[0]["trajectory"] != picks[1]["trajectory"]
    selection = json.loads((out / "selections" / "round_01.json").read_text())
    assert {"trajectory", "step", "state"} <= set(selection["selected"][0])
    assert (out / "plots" / "replay_map.png").exists()
    assert len(list((out / "annotations" / "labels").glob("*.txt"))) == 6
    from eal.experiments.report import make_report

    report = make_report(tmp_path, tmp_path / "report").read_text()
    assert "discrepancy / replay" in report


@pytest.mark.slow
def test_eal_run_replay_with_owl_and_review_resumes(tiny, tiny_owl, tmp_path, monkeypatch):
    from eal.cli import main

    monkeypatch.setenv("EAL_CACHE", str(tmp_path / "cache"))
    (tmp_path / "run.toml").write_text(RUN_TOML.replace("rounds = 2", "rounds = 1"))
    out = tmp_path / "run"
    args = ["run", "--env", "replay", "--data", str(tiny), "--config",
            str(tmp_path / "run.toml"), "--out", str(out), "--oracle", "owl",
            "--owl-weights", str(tiny_owl), "--review"]
    assert main(args) == 3  # paused for the person
    batches = list((out / "review").glob("batch-*"))
    assert len(batches) == 1
    tasks = json.loads((batches[0] / "tasks.json").read_text())
    for task in tasks:  # the person draws one box on every frame
        task["annotations"] = [{"result": [{
            "type": "rectanglelabels", "from_name": "label", "to_name": "image",
            "value": {"x": 10, "y": 10, "width": 30, "height": 30,
                      "rectanglelabels": [load_replay(tiny).class_names[0]]}}]}]
    (batches[0] / "corrected.json").write_text(json.dumps(tasks))
    assert main(["run", "--resume", str(out)]) == 0
    metrics = json.loads((out / "metrics.json").read_text())["rounds"]
    assert metrics[-1]["round"] == 1 and metrics[-1]["object_annotations"] == 3
    log = (out / "review" / "corrections.jsonl").read_text().splitlines()
    assert len(log) == 3


def test_eal_record_makes_a_loadable_dataset(tmp_path):
    from eal.cli import main

    out = tmp_path / "rec"
    assert main(["record", "--out", str(out), "--trajectories", "2", "--steps", "3",
                 "--heldout", "2", "--pretrain", "0", "--image-size", "64"]) == 0
    ds = load_replay(out)
    assert len(ds.trajectories) == 2 and ds.pretrain is None and ds.camera.width == 64
    with pytest.raises(eal.InputError, match="already holds a dataset"):
        record_house_dataset(out, trajectories=1, steps=2, heldout=1, pretrain=0)
    with pytest.raises(eal.InputError, match="steps must be"):
        record_house_dataset(tmp_path / "other", steps=1)


def test_the_cpu_replay_config_loads():
    from eal.config import PRESETS, load_config

    path = Path(__file__).resolve().parents[1] / "configs" / "replay-cpu.toml"
    config = load_config("robot", path)
    assert config.env == "replay" and config.trajectories == 3 and config.rounds == 3
    assert config.detector.device == "cpu" and config.detector.retrain_freeze == 10
    assert PRESETS["robot"].trajectories == 10 and PRESETS["robot"].rounds == 5


def test_label_studio_config_escapes_class_names(tmp_path):
    import xml.etree.ElementTree as ET

    names = ['say "hi"', "a<b & c>d", "plain"]
    folder = export_review(tmp_path / "b", [0], [np.zeros((8, 8, 3), np.uint8)],
                           [_gt([[1, 1, 5, 5]], [0])], names)
    root = ET.fromstring((folder / "label_config.xml").read_text())
    assert [e.get("value") for e in root.iter("Label")] == names


def test_fingerprint_covers_the_pretraining_labels_and_frames(tiny, tmp_path):
    """The cached replay detector is named by the fingerprint: an edited pretrain.json or a
    replaced pretraining image must name another detector, never reuse a stale one."""
    import cv2

    base = load_replay(tiny).fingerprint()
    relabelled = _copy(tiny, tmp_path / "a")
    _edit(relabelled, "pretrain.json",
          lambda d: d["labels"][0].append({"class": "plant", "box": [1.0, 1.0, 9.0, 9.0]}))
    assert load_replay(relabelled).fingerprint() != base
    repainted = _copy(tiny, tmp_path / "b")
    first = load_replay(repainted).pretrain.frames[0]
    image = cv2.imread(str(first))
    image[:8, :8] = 255 - image[:8, :8]
    cv2.imwrite(str(first), image)
    assert load_replay(repainted).fingerprint() != base
    assert load_replay(_copy(tiny, tmp_path / "c")).fingerprint() == base


def test_frames_of_the_wrong_size_or_kind_are_said_at_load(tiny, tmp_path):
    import cv2

    from eal.envs.replay import image_size

    wrong = _copy(tiny, tmp_path / "size")
    cv2.imwrite(str(wrong / "images/t001/0002.png"), np.zeros((10, 20, 3), np.uint8))
    with pytest.raises(ReplayDataError, match=r"0002\.png' is 20x10, the camera is 128x128"):
        load_replay(wrong)
    junk = _copy(tiny, tmp_path / "junk")
    (junk / "images/heldout/0001.png").write_bytes(b"not an image at all")
    with pytest.raises(ReplayDataError, match="is not a PNG or JPEG image"):
        load_replay(junk)
    jpeg = tmp_path / "frame.jpg"
    cv2.imwrite(str(jpeg), np.zeros((48, 64, 3), np.uint8))
    assert image_size(jpeg) == (64, 48)
    assert image_size(tiny / "images/t000/0000.png") == (128, 128)


def test_fingerprint_does_not_depend_on_how_the_root_is_written(tiny, monkeypatch):
    base = load_replay(tiny).fingerprint()
    monkeypatch.chdir(tiny.parent)
    assert load_replay(Path(tiny.name)).fingerprint() == base  # a relative root


def test_a_replay_sweep_builds_each_initial_detector_once(tiny, tmp_path, monkeypatch):
    """Before its parallel runs start, a sweep makes each distinct initial detector ready
    once (the runs then find it cached instead of each pretraining its own)."""
    from eal.backends.replay import ReplayScene
    from eal.config import PRESETS
    from eal.experiments.sweep import _pretrain_once

    built: list[tuple[str, int]] = []
    monkeypatch.setattr(ReplayScene, "initial_detector", lambda self, workdir: built.append(
        (self.config.data, self.config.detector.image_size)))
    base = replace(PRESETS["robot"], data=str(tiny))
    configs = [replace(base, score=s, seed=k) for s in ("discrepancy", "random")
               for k in (0, 1)]
    configs.append(replace(base, detector=replace(base.detector, image_size=96)))
    _pretrain_once(configs, lambda _: None)
    assert built == [(str(tiny), 640), (str(tiny), 96)]


@pytest.mark.slow
def test_eal_label_prelabels_with_owl_and_reads_the_corrections_back(tiny, tiny_owl, tmp_path):
    """eal label with OWLv2 weights: the exported tasks carry the model's proposals as
    pre-annotations, and the file read back (the proposals accepted as they are) becomes
    the held-out set, its trajectory set aside."""
    from eal.cli import main

    data = _copy(tiny, tmp_path)
    batch = tmp_path / "batch"
    assert main(["label", str(data), "--export", str(batch), "--count", "3",
                 "--trajectories", "2", "--owl-weights", str(tiny_owl)]) == 0
    tasks = json.loads((batch / "tasks.json").read_text())
    assert len(tasks) == 3 and all(t["predictions"][0]["model_version"] == "owlv2"
                                   for t in tasks)
    coco = json.loads((batch / "coco.json").read_text())
    proposed = len(coco["annotations"])
    (batch / "corrected.json").write_text(json.dumps(coco))  # accepted as proposed
    assert main(["label", str(data), "--import", str(batch)]) == 0
    loaded = load_replay(data)
    assert len(loaded.heldout) == 3 and len(loaded.trajectories) == 3
    assert sum(len(gt) for gt in loaded.heldout.labels) == proposed
