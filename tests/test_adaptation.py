"""The adaptation options: weight-space interpolation and the restored class rows against
plain-Python references, rehearsal's seeded sample of the pretraining set, then each in a real
retrain."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import eal
from eal.detector import Detector, DetectorConfig
from eal.detector.dataset import dataset_images, extra_frame_count
from eal.detector.rehearsal import write_rehearsal_dataset
from tiny_datasets import one_box_dataset

torch = pytest.importorskip("torch")
from eal.detector.adaptation import class_rows, interpolate, restore_classes  # noqa: E402


@settings(max_examples=60, deadline=None)
@given(st.lists(st.floats(-1e3, 1e3, allow_nan=False, width=32), min_size=1, max_size=12),
       st.lists(st.floats(-1e3, 1e3, allow_nan=False, width=32), min_size=1, max_size=12),
       st.floats(1e-3, 1.0))
def test_interpolation_matches_the_formula(a, b, alpha):
    n = min(len(a), len(b))
    initial = {"w": torch.tensor(a[:n]), "steps": torch.tensor([3])}
    retrained = {"w": torch.tensor(b[:n]), "steps": torch.tensor([7])}
    out = interpolate(initial, retrained, alpha)
    want = [(1 - alpha) * x + alpha * y for x, y in zip(a[:n], b[:n], strict=True)]
    np.testing.assert_allclose(out["w"].numpy(), np.float32(want), rtol=1e-5, atol=1e-3)
    assert out["steps"].tolist() == [7]  # integer tensors: the retrained network's
    assert out["w"] is not retrained["w"]


def test_interpolation_refuses_what_it_cannot_mix():
    one = {"w": torch.zeros(2)}
    for alpha in (0.0, -0.5, 1.5, float("nan")):
        with pytest.raises(eal.InputError, match="alpha"):
            interpolate(one, one, alpha)
    with pytest.raises(eal.InputError, match="differ"):
        interpolate(one, {"v": torch.zeros(2)}, 0.5)
    with pytest.raises(eal.InputError, match="shape"):
        interpolate(one, {"w": torch.zeros(3)}, 0.5)
    with pytest.raises(eal.InputError, match="retrain_interpolation"):
        DetectorConfig(retrain_interpolation=0.0)
    with pytest.raises(eal.InputError, match="retrain_rehearsal"):
        DetectorConfig(retrain_rehearsal=-1.0)


@settings(max_examples=60, deadline=None)
@given(st.integers(1, 6), st.integers(1, 4), st.data())
def test_restored_classes_take_the_initial_rows_and_nothing_else(classes, width, data):
    rng = np.random.default_rng(data.draw(st.integers(0, 2**32 - 1)))
    restore = data.draw(st.lists(st.integers(0, classes - 1), unique=True, max_size=classes))
    initial = {"head.w": torch.tensor(rng.normal(size=(classes, width)), dtype=torch.float32),
               "head.b": torch.tensor(rng.normal(size=classes), dtype=torch.float32),
               "body.w": torch.tensor(rng.normal(size=(classes, width)), dtype=torch.float32)}
    adapted = {k: v + 1.0 for k, v in initial.items()}
    out = restore_classes(initial, adapted, ["head.w", "head.b"], restore)
    for name in initial:
        want = adapted[name].numpy().copy()  # the plain reference: row by row
        for c in range(classes):
            if name.startswith("head") and c in restore:
                want[c] = initial[name][c].numpy()
        np.testing.assert_array_equal(out[name].numpy(), want)
        # Only the restored tensors are copies; the others are shared, never changed.
        assert (out[name] is adapted[name]) == (not name.startswith("head"))
    for name in initial:  # neither input changed
        np.testing.assert_array_equal(adapted[name].numpy(), initial[name].numpy() + 1.0)


def test_class_rows_are_the_heads_class_logits_and_bad_inputs_are_refused():
    from eal.detector.architecture import architecture_of, build_network

    net = build_network(architecture_of("yolov5nu.yaml"), 3, ["a", "b", "c"], verbose=False)
    rows = class_rows(net)
    state = net.state_dict()
    assert len(rows) == 6 and all(state[name].shape[0] == 3 for name in rows)
    assert {name.rsplit(".", 1)[1] for name in rows} == {"weight", "bias"}
    assert all(".cv3." in name for name in rows)
    with pytest.raises(eal.InputError, match="detection head"):
        class_rows(torch.nn.Sequential(torch.nn.Conv2d(3, 3, 1)))
    with pytest.raises(eal.InputError, match="outside"):
        restore_classes(state, state, rows, [3])
    with pytest.raises(eal.InputError, match="not in both"):
        restore_classes(state, state, ["nope.weight"], [0])
    with pytest.raises(eal.InputError, match="retrain_restore_absent_classes"):
        DetectorConfig(retrain_restore_absent_classes="yes")


def test_the_class_counts_of_a_dataset_and_a_bad_label(tmp_path):
    from eal.detector.dataset import dataset_class_counts, dataset_class_tally

    data = one_box_dataset(tmp_path / "d", 3, cls=1)
    assert dataset_class_counts(data, 2).tolist() == [0, 3]
    assert dataset_class_tally(data, 2)[1].tolist() == [0, 3]
    # One more frame with two boxes of class 1 and one of 0: boxes count each, frames once.
    (tmp_path / "d" / "labels" / "two.txt").write_text(
        "1 0.2 0.2 0.1 0.1\n1 0.7 0.7 0.1 0.1\n0 0.5 0.5 0.1 0.1\n")
    assert dataset_class_counts(data, 2).tolist() == [1, 5]
    boxes, frames = dataset_class_tally(data, 2)
    assert (boxes.tolist(), frames.tolist()) == ([1, 5], [1, 4])
    assert boxes.dtype == frames.dtype == np.int64
    (tmp_path / "d" / "labels" / "bad.txt").write_text("7 0.5 0.5 0.1 0.1\n")
    with pytest.raises(eal.InputError, match=r"bad\.txt.*not a class"):
        dataset_class_counts(data, 2)
    with pytest.raises(eal.InputError, match=r"bad\.txt.*not a class"):
        dataset_class_tally(data, 2)
    with pytest.raises(eal.InputError, match=r"neither an images folder nor a train\.txt"):
        dataset_class_counts(tmp_path / "data.yaml", 2)


def test_a_retrain_restores_the_head_rows_of_the_classes_no_annotation_shows(tmp_path,
                                                                             monkeypatch):
    """retrain_restore_absent_classes in a real retrain with interpolation: the missed
    class's head rows are the initial ones, the shown class's are interpolated, and the
    retrain's own weights (kept beside) are the trained ones."""
    from eal.detector.weights import read_weights

    monkeypatch.setenv("EAL_CACHE", str(tmp_path / "cache"))
    config = DetectorConfig(image_size=64, pretrain_epochs=0, retrain_epochs=1, batch=4,
                            retrain_interpolation=0.5, retrain_restore_absent_classes=True)
    said = []
    det = Detector(config, ["a", "b"], tmp_path / "work", progress=said.append)
    det.pretrain(lambda root: one_box_dataset(Path(root), 4, cls=1))
    det.retrain(one_box_dataset(tmp_path / "ann", 4, cls=0), "r1")  # class "b" is missed
    initial = read_weights(det.initial_weights).state
    trained = read_weights(det.retrained_weights).state
    adapted = read_weights(det.weights).state
    rows = class_rows(det.detection_model)
    mixed = interpolate(initial, trained, 0.5)
    for name in rows:
        torch.testing.assert_close(adapted[name][1], initial[name][1], rtol=0, atol=0)
        torch.testing.assert_close(adapted[name][0], mixed[name][0], rtol=0, atol=0)
    assert any(not torch.equal(trained[name][1], initial[name][1]) for name in rows)
    assert any("1 of 2 classes no training frame shows: initial head rows kept" in line
               for line in said)


def test_rehearsal_samples_the_pretraining_set_by_seed_and_size(tmp_path):
    import yaml

    pre = one_box_dataset(tmp_path / "pre", 50, cls=1)
    ann4 = one_box_dataset(tmp_path / "ann4", 4)
    ann8 = one_box_dataset(tmp_path / "ann8", 8)
    data, k = write_rehearsal_dataset(tmp_path / "r1", ann4, pre, 1.5, 0, ["a", "b"])
    listed = (data.parent / "train.txt").read_text().split()
    assert k == 6 and len(listed) == 10
    assert all(Path(p).is_file() for p in listed)
    assert [Path(p).name for p in listed[:4]] == [p.name for p in dataset_images(ann4)]
    again, _ = write_rehearsal_dataset(tmp_path / "r2", ann4, pre, 1.5, 0, ["a", "b"])
    assert (again.parent / "train.txt").read_text().split() == listed  # the same round
    other, _ = write_rehearsal_dataset(tmp_path / "r3", ann4, pre, 1.5, 1, ["a", "b"])
    assert (other.parent / "train.txt").read_text().split()[4:] != listed[4:]  # another seed
    bigger, k8 = write_rehearsal_dataset(tmp_path / "r4", ann8, pre, 1.5, 0, ["a", "b"])
    assert k8 == 12 and len((bigger.parent / "train.txt").read_text().split()) == 20
    assert yaml.safe_load(data.read_text())["names"] == {0: "a", 1: "b"}
    assert extra_frame_count(10.0, 8, 50) == 50  # never more than the set holds
    assert extra_frame_count(0.0, 8, 50) == 0
    # The classes a retrain's training set shows count the rehearsal frames too.
    from eal.detector.dataset import absent_classes, dataset_class_counts

    assert dataset_class_counts(ann4, 2).tolist() == [4, 0] and absent_classes(ann4, 2) == [1]
    assert dataset_class_counts(data, 2).tolist() == [4, 6] and absent_classes(data, 2) == []
    (data.parent / "train.txt").unlink()
    with pytest.raises(eal.InputError, match=r"neither an images folder nor a train\.txt"):
        dataset_class_counts(data, 2)


@pytest.mark.slow
def test_a_retrain_with_rehearsal_and_interpolation(tmp_path, monkeypatch):
    """Both options in one real ultralytics retrain: the rehearsal's frames reach the
    training (labels of the pretraining set's class are in its label cache) and the result
    is interpolated."""
    monkeypatch.setenv("EAL_CACHE", str(tmp_path / "cache"))
    config = DetectorConfig(image_size=64, pretrain_epochs=0, retrain_epochs=1, batch=4,
                            retrain_rehearsal=1.0, retrain_interpolation=0.5)
    said = []
    det = Detector(config, ["a", "b"], tmp_path / "work", progress=said.append)
    made = []

    def pretraining_set(root):
        made.append(root)
        return one_box_dataset(Path(root), 12, cls=1)

    det.pretrain(pretraining_set)
    ann = one_box_dataset(tmp_path / "ann", 4)
    det.retrain(ann, "r1")
    det.retrain(ann, "r2")
    assert len(made) == 1  # the pretraining set is written once
    assert sum("rehearsal adds 4 pretraining frames" in line for line in said) == 2
    listed = (tmp_path / "work" / "rehearsal" / "r1" / "train.txt").read_text().split()
    assert sum("/pre" in p or "pretrain" in p for p in listed) == 4
    assert det.weights.name == "adapted.safetensors"


def test_classes_the_training_set_misses_get_no_classification_gradient(tmp_path, monkeypatch):
    """retrain_ignore_absent_classes: a real retrain sets ultralytics' class weights to the
    classes its frames show, and with those weights the loss gives the missed class's
    logits no gradient at all (against a gradient without them)."""
    from ultralytics.cfg import get_cfg

    from eal.detector.architecture import architecture_of, build_network

    monkeypatch.setenv("EAL_CACHE", str(tmp_path / "cache"))
    seen = []

    def record(trainer):
        seen.append(getattr(trainer.model, "class_weights", None))

    import eal.detector.model as model_module

    real_train = model_module.train

    def train_recording(**kwargs):
        kwargs["callbacks"] = {**kwargs["callbacks"], "on_train_start": [record]}
        return real_train(**kwargs)

    monkeypatch.setattr(model_module, "train", train_recording)
    said = []
    # One rule for both absent-class options: a class the rehearsal frames show is not absent
    # (neither ignored nor restored), one only the pretraining set shows is.
    for k, (ignore, rehearsal) in enumerate(((True, 0.0), (False, 0.0), (True, 1.0))):
        config = DetectorConfig(image_size=64, pretrain_epochs=0, retrain_epochs=1, batch=4,
                                retrain_ignore_absent_classes=ignore,
                                retrain_restore_absent_classes=ignore,
                                retrain_rehearsal=rehearsal)
        det = Detector(config, ["a", "b"], tmp_path / f"work{k}", progress=said.append)
        det.pretrain(lambda root: one_box_dataset(Path(root), 4, cls=1))
        det.retrain(one_box_dataset(tmp_path / f"ann{k}", 4, cls=0), "r1")  # "b" is not annotated
    # Nothing absent (the rehearsal shows "b"): ultralytics' own loss.
    assert seen[0].tolist() == [1.0, 0.0] and seen[1] is None and seen[2] is None
    restored = [line for line in said if "no training frame shows" in line]
    assert restored == ["  r1: 1 of 2 classes no training frame shows: left out of the loss, "
                        "initial head rows kept"]

    def cls_grads(class_weights):
        torch.manual_seed(0)
        net = build_network(architecture_of("yolov5nu.yaml"), 2, ["a", "b"], verbose=False)
        net.args = get_cfg()
        if class_weights is not None:
            net.class_weights = torch.tensor(class_weights)
        net.train()
        batch = {"img": torch.rand(2, 3, 64, 64), "batch_idx": torch.tensor([0.0, 1.0]),
                 "cls": torch.tensor([[0.0], [0.0]]),
                 "bboxes": torch.tensor([[0.4, 0.4, 0.3, 0.3], [0.5, 0.5, 0.4, 0.4]])}
        loss, _ = net.loss(batch)
        loss.sum().backward()
        head = net.model[-1]
        return [conv[-1].bias.grad.clone() for conv in head.cv3]

    masked, plain = cls_grads([1.0, 0.0]), cls_grads(None)
    for m, p in zip(masked, plain, strict=True):
        assert m[1].item() == 0.0 and p[1].item() != 0.0  # the missed class
        assert m[0].item() == pytest.approx(p[0].item())  # the class shown: unchanged


def _bench(name: str):
    """A module of ``benches/`` (not a package: its scripts import each other by name)."""
    import importlib
    import sys

    folder = str(Path(__file__).resolve().parents[1] / "benches")
    if folder not in sys.path:
        sys.path.insert(0, folder)
    return importlib.import_module(name)


def _finished_run(folder: Path, house: int, picks: list[list[tuple]]) -> Path:
    """A run folder as a finished run leaves what the bench reads: config, metrics, and each
    round's selected states."""
    import json

    (folder / "selections").mkdir(parents=True)
    (folder / "config.json").write_text(json.dumps({"env": "house", "house": house,
                                                    "rounds": len(picks)}))
    (folder / "metrics.json").write_text(json.dumps(
        {"rounds": [{"round": r} for r in range(len(picks) + 1)]}))
    for r, states in enumerate(picks, start=1):
        (folder / "selections" / f"round_{r:02d}.json").write_text(json.dumps(
            {"round": r, "selected": [{"frame": k, "state": list(s)}
                                      for k, s in enumerate(states)]}))
    return folder


def test_every_option_of_the_adaptation_bench_is_a_valid_detector_configuration():
    """Each row of the bench's grid is the quick detector with that option's settings: a
    misspelt field or a combination DetectorConfig refuses fails here, not an hour into a
    bench."""
    from dataclasses import replace

    from eal.config import QUICK_DETECTOR

    bench = _bench("adaptation")
    for name, option in bench.OPTIONS.items():
        config = replace(QUICK_DETECTOR, **option)
        assert all(getattr(config, k) == v for k, v in option.items()), name
    both = replace(QUICK_DETECTOR, **bench.OPTIONS["distill-background-pseudo1"])
    assert both.retrain_pseudo_labels == 1.0 and both.retrain_distill_background_only


def test_the_adaptation_bench_retrains_on_a_runs_selections_in_round_order(tmp_path):
    from eal.envs.suite import suite_env

    bench = _bench("adaptation")
    with suite_env(1003, image_size=64) as env:
        reachable = env.lattice.reachable_states()
        states = [tuple(int(v) for v in env.lattice.state(int(s))) for s in reachable[[0, 7, 19]]]
        expected = []
        for state in states:
            expected.append((env.teleport(state).rgb.copy(), env.ground_truth()))
    run = _finished_run(tmp_path / "run", 1003, [states[:2], states[2:]])
    house, frames, truths, sizes = bench._selected_views(run, 64)
    assert house == 1003 and sizes == [2, 3]
    for (rgb, truth), frame, got in zip(expected, frames, truths, strict=True):
        np.testing.assert_array_equal(frame, rgb)
        np.testing.assert_array_equal(got.classes, truth.classes)
        np.testing.assert_allclose(got.boxes, truth.boxes)

    sweep_house = _finished_run(tmp_path / "sweep", 1000, [states[:1]])
    with pytest.raises(SystemExit, match="sweeps'"):
        bench._selected_views(sweep_house, 64)
    unfinished = _finished_run(tmp_path / "unfinished", 1003, [states[:1]])
    (unfinished / "metrics.json").write_text('{"rounds": [{"round": 0}]}')
    with pytest.raises(SystemExit, match="not a finished run"):
        bench._selected_views(unfinished, 64)


def test_the_adaptation_bench_compares_rows_only_on_the_same_frames():
    bench = _bench("adaptation")
    a = [np.zeros((4, 4, 3), np.uint8), np.ones((4, 4, 3), np.uint8)]
    assert bench.frames_digest(a) == bench.frames_digest([f.copy() for f in a])
    assert bench.frames_digest(a) != bench.frames_digest(a[::-1])

    def row(digest, frames=40):
        return {"house": 1003, "views": "selections of run", "frames": frames,
                "frames_sha256": digest}

    bench.check_same_frames([row("x"), row("x"), row("y", 80), row(None), {"house": 1003,
                             "views": "selections of run", "frames": 40}])
    with pytest.raises(SystemExit, match="different frames"):
        bench.check_same_frames([row("x"), row("y")])


def _targets_run(folder: Path, score: str, house: int, ap50: tuple[list, list],
                 labelled: list[int]) -> None:
    """A finished two-round run as ``benches/adaptation_targets.py`` reads it: config,
    metrics with per-class AP50 at round 0 and the last round, and annotation labels."""
    import json

    run = folder / f"{score}-adaptive-h{house}-s0"
    (run / "annotations" / "labels").mkdir(parents=True)
    (run / "annotations" / "data.yaml").write_text("names: [a, b, c]\n")
    (run / "annotations" / "labels" / "f0.txt").write_text(
        "".join(f"{c} 0.5 0.5 0.1 0.1\n" for c in labelled))
    (run / "config.json").write_text(json.dumps(
        {"score": score, "agent": "adaptive", "house": house, "seed": 0, "rounds": 2,
         "detector": {"model": "yolov5nu.yaml"}}))
    first, last = ap50
    middle = ((np.array(first) + np.array(last)) / 2).tolist()
    rounds = [{"round": k, "map50": float(np.nanmean(ap)), "ap50": ap,
               "object_annotations": 3 * k, "class_entropy_bits": 1.0,
               "f1_annot": 0.5 if k else None}
              for k, ap in enumerate([first, middle, last])]
    (run / "metrics.json").write_text(json.dumps({"class_names": ["a", "b", "c"],
                                                  "rounds": rounds}))


def test_the_targets_bench_pools_folders_and_keeps_each_runs_row(tmp_path, monkeypatch):
    import json
    import sys

    # House 1000 annotates classes 0 and 1: class 2 (AP 0.6 -> 0.2) is missed, loss -0.4.
    # House 1001, in a second folder, annotates every class: nothing missed.
    _targets_run(tmp_path / "a", "discrepancy", 1000, ([0.5, 0.5, 0.6], [0.7, 0.7, 0.2]),
                 [0, 1])
    _targets_run(tmp_path / "b", "discrepancy", 1001, ([0.5, 0.5, 0.6], [0.8, 0.8, 0.8]),
                 [0, 1, 2])
    out = tmp_path / "targets.json"
    monkeypatch.setattr(sys, "argv", ["adaptation_targets.py", str(tmp_path / "a"),
                                      str(tmp_path / "b"), "--out", str(out)])
    _bench("adaptation_targets").main()
    result = json.loads(out.read_text())
    assert result["runs"] == 2
    rows = {row["house"]: row for row in result["per_run"]}
    assert rows[1000]["missed_classes"] == 1 and rows[1001]["missed_classes"] == 0
    assert rows[1000]["held_out_classes"] == 3
    assert rows[1000]["absent_classes"] == 1 and rows[1001]["absent_classes"] == 0
    assert rows[1000]["missed_class_loss"] == pytest.approx(-0.4)
    assert rows[1000]["missed"] == [{"class": "c", "ap50_round0": pytest.approx(0.6),
                                     "ap50_last": pytest.approx(0.2)}]
    assert rows[1001]["missed"] == []
    assert rows[1001]["missed_class_loss"] is None
    assert rows[1001]["gain"] == pytest.approx(0.8 - np.mean([0.5, 0.5, 0.6]))
    assert result["missed_class_loss"] == {"runs_with_missed": 1,
                                           "mean": pytest.approx(-0.4)}
    assert result["missed_classes_vs_gain_spearman"] == pytest.approx(-1.0)
    # The gain split by class: house 1000's shown classes gain 0.2 each; had class 2 kept
    # its AP it would have gained (0.2 + 0.2) / 3, still below house 1001's whole gain.
    assert rows[1000]["shown_class_gain"] == pytest.approx(0.2)
    assert rows[1000]["gain_if_missed_kept"] == pytest.approx(0.4 / 3)
    assert rows[1001]["gain_if_missed_kept"] == pytest.approx(rows[1001]["gain"])
    assert result["missed_classes_vs_gain_if_missed_kept_spearman"] == pytest.approx(-1.0)


def test_the_targets_bench_pools_a_runs_table_with_its_earlier_rows(tmp_path, monkeypatch):
    import json
    import sys

    from eal.experiments.runs import find_runs, write_runs_table

    bench = _bench("adaptation_targets")
    _targets_run(tmp_path / "a", "discrepancy", 1000, ([0.5, 0.5, 0.6], [0.7, 0.7, 0.2]),
                 [0, 1])
    _targets_run(tmp_path / "b", "discrepancy", 1001, ([0.5, 0.5, 0.6], [0.8, 0.8, 0.8]),
                 [0, 1, 2])
    earlier = tmp_path / "earlier.json"
    monkeypatch.setattr(sys, "argv", ["t", str(tmp_path / "a"), "--out", str(earlier)])
    bench.main()
    table = tmp_path / "runs.csv"  # house 1000 as a report keeps it, without its folder
    write_runs_table(find_runs(tmp_path / "a"), table)

    both = tmp_path / "both.json"
    monkeypatch.setattr(sys, "argv", ["t", str(table), str(tmp_path / "b"), "--earlier",
                                      str(earlier), "--out", str(both)])
    bench.main()
    pooled = json.loads(both.read_text())
    monkeypatch.setattr(sys, "argv", ["t", str(tmp_path / "a"), str(tmp_path / "b"),
                                      "--out", str(tmp_path / "folders.json")])
    bench.main()
    from_folders = json.loads((tmp_path / "folders.json").read_text())
    assert pooled == from_folders  # the table with its earlier rows reads as its folders

    # Without the earlier rows, or with rows of another run under that name: a clear stop.
    monkeypatch.setattr(sys, "argv", ["t", str(table), str(tmp_path / "b")])
    with pytest.raises(SystemExit, match="--earlier"):
        bench.main()
    wrong = json.loads(earlier.read_text())
    wrong["per_run"][0]["gain"] += 0.1
    earlier.write_text(json.dumps(wrong))
    monkeypatch.setattr(sys, "argv", ["t", str(table), "--earlier", str(earlier)])
    with pytest.raises(SystemExit, match="does not match"):
        bench.main()
    # One run given twice (its folder and its table) would count twice.
    monkeypatch.setattr(sys, "argv", ["t", str(table), str(tmp_path / "a"), "--earlier",
                                      str(earlier)])
    with pytest.raises(SystemExit, match="more than once"):
        bench.main()


def test_the_pseudo_label_bench_counts_boxes_by_what_the_annotations_and_held_out_set_have(
        tmp_path, monkeypatch):
    import json
    import sys

    # Held-out classes a and b (c has no AP: not in the held-out set); the annotations show
    # a only. Round 1's pseudo-labels: one frame with a box of a and two of b; round 2's:
    # two frames, one box of b and one of c.
    nan = float("nan")
    _targets_run(tmp_path, "random", 1000, ([0.5, 0.6, nan], [0.7, 0.5, nan]), [0])
    run = tmp_path / "random-adaptive-h1000-s0"
    for tag, frames in {"round01": ["0 .5 .5 .1 .1\n1 .2 .2 .1 .1\n1 .7 .7 .1 .1\n"],
                        "round02": ["1 .5 .5 .1 .1\n", "2 .5 .5 .1 .1\n"]}.items():
        folder = run / "detector" / "pseudo-labels" / tag / "frames"
        (folder / "images").mkdir(parents=True)
        (folder / "labels").mkdir()
        (folder / "data.yaml").write_text("names: [a, b, c]\n")
        for k, labels in enumerate(frames):
            (folder / "images" / f"f{k}.png").write_bytes(b"")
            (folder / "labels" / f"f{k}.txt").write_text(labels)
    out = tmp_path / "pseudo.json"
    monkeypatch.setattr(sys, "argv", ["pseudo_label_classes.py", str(tmp_path),
                                      "--out", str(out)])
    _bench("pseudo_label_classes").main()
    result = json.loads(out.read_text())
    assert result["retrains"] == 2
    first, last = result["per_retrain"]
    assert (first["frames"], last["frames"]) == (1, 2)
    assert first["boxes"] == {"shown": 1, "missed_held_out": 2, "not_held_out": 0}
    assert last["boxes"] == {"shown": 0, "missed_held_out": 1, "not_held_out": 1}
    assert {k: v for k, v in result["last_retrain_boxes"].items()
            if k != "house_lacks"} == last["boxes"]
    assert result["frames_per_retrain"] == {"min": 1, "max": 2, "mean": 1.5}
    # The missed held-out class b (AP50 0.6 -> 0.5) has a pseudo-label box on a frame of
    # each retrain.
    missed = result["missed_held_out_classes"]
    assert missed["per_class"] == [{"run": run.name, "class": "b", "ap50_round0": 0.6,
                                    "ap50_last": 0.5, "pseudo_labelled_frames": 2}]
    assert missed["pseudo_labelled"]["pairs"] == 1
    assert missed["pseudo_labelled"]["mean_ap50_change"] == pytest.approx(-0.1)
    assert missed["never_pseudo_labelled"] == {"pairs": 0, "mean_ap50_change": None}
    # An environment not the embedded suite's: which classes the house has is unknown.
    assert first["house_lacks"] is None and result["last_retrain_boxes"]["house_lacks"] is None
    # House 1000 of the embedded suite places objects of classes 1 and 2 (b, c), not of 0 (a):
    # round 1's box of a is a class the house lacks.
    from eal.envs.house.generator import generate_house

    placed = generate_house(1000).class_ids
    assert 0 not in placed and {1, 2} <= placed
    config = json.loads((run / "config.json").read_text())
    (run / "config.json").write_text(json.dumps({**config, "env": "house"}))
    _bench("pseudo_label_classes").main()
    result = json.loads(out.read_text())
    assert [row["house_lacks"] for row in result["per_retrain"]] == [1, 0]
    assert result["last_retrain_boxes"]["house_lacks"] == 0
    # The unshown classes b and c, by frames: b on round 1's one frame, b and c on one
    # frame each of round 2's; house 1000 has both.
    assert [row["unshown_class_frames"] for row in result["per_retrain"]] == [
        {"house_has": [1], "house_lacks": []}, {"house_has": [1, 1], "house_lacks": []}]
    assert result["unshown_class_frames"] == {
        "house_has": {"classes": 3, "median_frames": 1.0,
                      "with_at_least": {"1": 3, "2": 0, "3": 0, "4": 0, "5": 0}},
        "house_lacks": {"classes": 0, "median_frames": None,
                        "with_at_least": {"1": 0, "2": 0, "3": 0, "4": 0, "5": 0}}}
    # House 1001 has neither b nor c: the same frames count as the house's lacks.
    assert not {1, 2} & generate_house(1001).class_ids
    (run / "config.json").write_text(json.dumps({**config, "env": "house", "house": 1001}))
    _bench("pseudo_label_classes").main()
    result = json.loads(out.read_text())
    assert result["unshown_class_frames"]["house_lacks"]["classes"] == 3
    assert result["unshown_class_frames"]["house_has"]["classes"] == 0
    (run / "config.json").write_text(json.dumps({**config, "env": "house"}))
    # A last retrain that found no frame to label adds no box; round 1's are not its.
    shutil.rmtree(run / "detector" / "pseudo-labels" / "round02")
    _bench("pseudo_label_classes").main()
    result = json.loads(out.read_text())
    assert result["retrains"] == 1
    assert result["missed_held_out_classes"]["per_class"][0]["pseudo_labelled_frames"] == 1
    assert result["last_retrain_boxes"] == {"shown": 0, "missed_held_out": 0, "not_held_out": 0,
                                            "house_lacks": 0}
    # A folder of runs without pseudo-labels says so rather than writing zeros.
    (run / "detector").rename(run / "gone")
    with pytest.raises(SystemExit, match="no run here has pseudo-labelled frames"):
        _bench("pseudo_label_classes").main()


def test_the_confusion_bench_sorts_each_box_as_kept_relabelled_or_lost():
    from eal.detections import Detections
    from eal.envs.protocol import GroundTruth

    bench = _bench("missed_class_confusion")
    box = [[0, 0, 10, 10], [20, 20, 30, 30], [40, 40, 50, 50]]
    # Frame 0: three boxes of class 2. The first is found as class 2 (and, overlapping
    # more, as class 0: still kept, as AP50 counts it); the second only as class 1, best
    # overlapping, and class 0, less; the third only at IoU 0.25, which is not a find.
    truths = [GroundTruth(np.array(box, np.float32), np.array([2, 2, 2])),
              GroundTruth(np.array(box[:1], np.float32), np.array([0]))]
    predictions = [Detections(np.array([[0, 0, 10, 9], [0, 0, 10, 10], [20, 20, 30, 29],
                                        [20, 20, 30, 27], [40, 40, 50, 42.5]], np.float32),
                              np.array([2, 0, 1, 0, 2]), np.full(5, 0.5)),
                   Detections(np.zeros((0, 4)), np.zeros(0), np.zeros(0))]
    out = bench.box_outcomes(predictions, truths, [2, 0])
    assert out[2] == [("kept", None), ("relabelled", 1), ("lost", None)]
    assert out[0] == [("lost", None)]  # frame 1's box, with no prediction on that frame
    assert bench.box_outcomes(predictions, truths, [5]) == {5: []}
    with pytest.raises(ValueError, match="frames"):
        bench.box_outcomes(predictions[:1], truths, [2])

    rows = [{"run": "r", "class": "tomato", "boxes": 3,
             "round0": {"ap50": 0.7, "kept": 3, "relabelled": 0, "lost": 0,
                        "relabelled_as": {}, "relabelled_as_shown": 0},
             "last": {"ap50": 0.4, "kept": 1, "relabelled": 1, "lost": 1,
                      "relabelled_as": {"apple": 1}, "relabelled_as_shown": 1},
             "transitions": {"kept -> kept": 1, "kept -> relabelled": 1, "kept -> lost": 1}}]
    total = bench.summary(rows)
    assert total["outcomes"]["last"] == {"kept": 1, "relabelled": 1, "lost": 1}
    assert total["top_relabellings_last"] == {"tomato -> apple": 1}
    assert total["transitions"]["kept -> lost"] == 1
    assert total["relabelled_as_shown"] == {"round0": 0, "last": 1}
    tomato = total["by_class"]["tomato"]
    assert tomato["ap50_change"] == pytest.approx(-0.3)
    assert (tomato["kept_round0"], tomato["kept_last"], tomato["most_given_last"]) == (
        3, 1, "apple")


def test_the_cost_bench_runs_the_baseline_and_the_recipe_as_given(tmp_path, monkeypatch):
    import json
    import sys

    import eal
    from eal.run import RunResult

    bench = _bench("adaptation_cost")
    calls = []

    def fake_run_experiment(preset, out, *, settings, progress):  # a double for the two runs
        calls.append((preset, settings))
        metrics = [{"map50": 0.5, "time_retrain_s": 2.0 if settings.get("detector", {}).get(
            "retrain_distill_absent_classes") else 1.0}]
        return RunResult(Path(out), None, metrics)

    monkeypatch.setattr(eal, "run_experiment", fake_run_experiment)
    monkeypatch.setattr(bench, "warm_caches", lambda: calls.append("warm"))
    out = tmp_path / "cost.json"
    monkeypatch.setattr(sys, "argv", [
        "adaptation_cost.py", "--work", str(tmp_path / "work"), "--out", str(out),
        "--baseline", "retrain_interpolation=0.25",
        "--recipe", "retrain_interpolation=0.25", "retrain_distill_absent_classes=true"])
    bench.main()
    assert calls == [
        "warm",  # the shared caches filled before either run is timed
        ("quick", {"detector": {"retrain_interpolation": 0.25}}),
        ("quick", {"detector": {"retrain_interpolation": 0.25,
                                "retrain_distill_absent_classes": True}})]
    record = json.loads(out.read_text())
    assert [r["run"] for r in record["runs"]] == ["baseline", "recipe"]
    assert [r["phases_s"]["time_retrain_s"] for r in record["runs"]] == [1.0, 2.0]
    assert all(r["outside_phases_s"] < 0 for r in record["runs"])  # a double takes no time
    assert record["ratio_recipe_over_baseline"] > 0

    calls.clear()  # without --baseline the baseline is the paper's protocol: no settings
    monkeypatch.setattr(sys, "argv", ["adaptation_cost.py", "--work", str(tmp_path / "work")])
    bench.main()
    assert calls == ["warm", ("quick", {}),
                     ("quick", {"detector": {"retrain_interpolation": 0.35}})]


def test_the_paired_bench_pairs_runs_and_their_gain_by_class(tmp_path, monkeypatch):
    import csv
    import json
    import sys

    def runs_csv(path: Path, map50: dict[tuple[str, int], list[float]]) -> None:
        with path.open("w", newline="") as fh:
            w = csv.DictWriter(fh, ["run", "method", "house", "seed", "round", "map50"])
            w.writeheader()
            for (method, house), values in map50.items():
                for k, v in enumerate(values):
                    w.writerow({"run": f"{method}-{house}", "method": method, "house": house,
                                "seed": 1, "round": k, "map50": v})

    def targets(path: Path, rows: list[tuple[str, int, float, int, float | None]]) -> None:
        path.write_text(json.dumps({"per_run": [
            {"method": m, "house": h, "seed": 1, "shown_class_gain": shown,
             "missed_classes": missed, "missed_class_loss": loss}
            for m, h, shown, missed, loss in rows]}))

    runs_csv(tmp_path / "recipe.csv", {("random / adaptive", 1000): [0.6, 0.65, 0.7],
                                       ("random / adaptive", 1001): [0.6, 0.6, 0.64]})
    runs_csv(tmp_path / "protocol.csv", {("random / adaptive", 1000): [0.6, 0.62, 0.72],
                                         ("random / adaptive", 1001): [0.6, 0.61, 0.6]})
    targets(tmp_path / "rt.json", [("random / adaptive", 1000, 0.10, 1, -0.01),
                                   ("random / adaptive", 1001, 0.05, 0, None)])
    targets(tmp_path / "pt.json", [("random / adaptive", 1000, 0.14, 2, -0.08),
                                   ("random / adaptive", 1001, 0.02, 0, None),
                                   ("count / adaptive", 1000, 0.3, 0, None)])  # unpaired
    out = tmp_path / "paired.json"
    monkeypatch.setattr(sys, "argv", ["p", str(tmp_path / "recipe.csv"),
                                      str(tmp_path / "protocol.csv"), "--by-class",
                                      str(tmp_path / "rt.json"), str(tmp_path / "pt.json"),
                                      "--out", str(out)])
    _bench("adaptation_paired").main()
    result = json.loads(out.read_text())
    assert result["final"]["pairs"] == 2 and result["final"]["recipe_higher"] == 1
    assert result["final"]["mean"] == pytest.approx(((0.7 - 0.72) + (0.64 - 0.6)) / 2)
    by_class = result["by_class"]
    assert by_class["configurations"] == 2
    assert by_class["shown_class_gain"]["mean_difference"] == pytest.approx(
        ((0.10 - 0.14) + (0.05 - 0.02)) / 2)
    assert by_class["shown_class_gain"]["recipe_higher"] == 1
    assert by_class["missed_classes"] == {"recipe": 0.5, "protocol": 1.0}
    assert by_class["missed_class_loss"] == {"recipe": pytest.approx(-0.01),
                                             "protocol": pytest.approx(-0.08)}

    # The last round's pairs split by whether the recipe's run misses a held-out class.
    monkeypatch.setattr(sys, "argv", ["p", str(tmp_path / "recipe.csv"),
                                      str(tmp_path / "protocol.csv"), "--split-by-missed",
                                      str(tmp_path / "rt.json"), "--out", str(out)])
    _bench("adaptation_paired").main()
    split = json.loads(out.read_text())["final_by_missed"]
    assert split["some_missed"]["pairs"] == 1 and split["none_missed"]["pairs"] == 1
    assert split["some_missed"]["mean"] == pytest.approx(0.7 - 0.72)  # house 1000
    assert split["none_missed"]["mean"] == pytest.approx(0.64 - 0.6)  # house 1001
    targets(tmp_path / "rt.json", [("random / adaptive", 1000, 0.10, 1, -0.01)])
    with pytest.raises(SystemExit, match="no row of random / adaptive, house 1001"):
        _bench("adaptation_paired").main()
