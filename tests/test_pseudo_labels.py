"""Pseudo-labels of the initial detector on unannotated frames (retrain_pseudo_labels): the
frames chosen, the dataset written, and a real retrain that trains on them."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import eal
from eal.detections import Detections
from eal.detector import Detector, DetectorConfig
from eal.detector.dataset import absent_classes, dataset_class_counts, dataset_images
from eal.detector.pseudo_labels import (
    InitialPredictions,
    confident_boxes,
    labels_without,
    pseudo_label_frames,
    write_pseudo_label_dataset,
)
from eal.detector.weights import read_weights
from eal.envs.protocol import GroundTruth
from tiny_datasets import one_box_dataset

pytest.importorskip("torch")


def _prediction(classes, scores):
    n = len(classes)
    return Detections(np.tile(np.array([[2, 2, 20, 20]], np.float32), (n, 1)).reshape(-1, 4),
                      np.asarray(classes, np.int64), np.asarray(scores, np.float32),
                      np.full((n, 3), 1 / 3, np.float32))


def test_confident_boxes_keep_the_boxes_at_the_threshold_or_above():
    kept = confident_boxes(_prediction([0, 1, 2], [0.49, 0.5, 0.9]), 0.5)
    assert kept.classes.tolist() == [1, 2] and kept.boxes.shape == (2, 4)
    assert len(confident_boxes(Detections.empty(), 0.5)) == 0


@settings(max_examples=80, deadline=None)
@given(st.lists(st.lists(st.tuples(st.integers(0, 3), st.floats(0.0, 1.0)), max_size=4),
                max_size=12),
       st.lists(st.integers(0, 3), unique=True, max_size=4), st.integers(0, 15),
       st.integers(0, 2**31))
def test_the_frames_chosen_show_a_missed_class_and_are_a_seeded_sample(frames, missed, count,
                                                                       seed):
    predictions = [_prediction([c for c, _ in f], [s for _, s in f]) for f in frames]
    # The plain reference: a frame is eligible when some box of a missed class has
    # confidence >= 0.5.
    eligible = [k for k, f in enumerate(frames) if any(c in missed and s >= 0.5 for c, s in f)]
    chosen = pseudo_label_frames(predictions, missed, count, 0.5, seed)
    assert chosen == sorted(chosen) and set(chosen) <= set(eligible)
    assert len(chosen) == min(count, len(eligible))
    assert pseudo_label_frames(predictions, missed, count, 0.5, seed) == chosen


def test_bad_counts_and_thresholds_are_refused():
    with pytest.raises(eal.InputError, match="count"):
        pseudo_label_frames([], [0], -1, 0.5, 0)
    with pytest.raises(eal.InputError, match="confidence"):
        pseudo_label_frames([], [0], 1, 1.0, 0)
    for bad in ({"retrain_pseudo_labels": -0.5}, {"retrain_pseudo_label_conf": 0.0}):
        with pytest.raises(eal.InputError, match="retrain_pseudo_label"):
            DetectorConfig(**bad)


def test_the_pseudo_labelled_dataset_adds_its_frames_to_the_training_set(tmp_path):
    ann = one_box_dataset(tmp_path / "ann", 3, cls=0)
    frames = [np.full((32, 32, 3), 7, np.uint8)] * 2
    labels = [GroundTruth(np.array([[1, 1, 9, 9]], np.float32), np.array([1]))] * 2
    data = write_pseudo_label_dataset(tmp_path / "pl", ann, frames, labels, ["a", "b"])
    assert len(dataset_images(data)) == 5
    assert dataset_class_counts(data, 2).tolist() == [3, 2] and absent_classes(data, 2) == []
    empty = write_pseudo_label_dataset(tmp_path / "none", ann, [], [], ["a", "b"])
    assert dataset_images(empty) == dataset_images(ann)


def test_a_retrain_trains_on_the_initial_detectors_pseudo_labels(tmp_path, monkeypatch):
    """A real ultralytics retrain with retrain_pseudo_labels: the frames where the initial
    detector sees the class the annotations miss reach the training set with its boxes, a
    seeded sample of the size asked; off, nothing is added. The initial detector's
    predictions are stood in for (a detector trained for 0 epochs predicts nothing), and
    :func:`eal.detector.pseudo_labels.predict_with` is checked on its own against a
    detector that loads the initial weights."""
    monkeypatch.setenv("EAL_CACHE", str(tmp_path / "cache"))
    unlabelled = [np.full((32, 32, 3), 5 * k, np.uint8) for k in range(6)]
    # Frames 1, 3 and 4 show "b" (missed by the annotations) at 0.8; frame 5 at 0.3 only.
    stand_in = [_prediction([0], [0.9]), _prediction([1], [0.8]), Detections.empty(),
                _prediction([1, 0], [0.8, 0.7]), _prediction([1], [0.95]),
                _prediction([1], [0.3])]
    said = []
    config = DetectorConfig(image_size=64, pretrain_epochs=0, retrain_epochs=1, batch=4,
                            retrain_pseudo_labels=0.5, retrain_pseudo_label_conf=0.5)
    det = Detector(config, ["a", "b"], tmp_path / "work", progress=said.append)
    det.pretrain(lambda root: one_box_dataset(Path(root), 4, cls=1))
    import eal.detector.pseudo_labels as pseudo_labels

    real_predict_with = pseudo_labels.predict_with
    monkeypatch.setattr(pseudo_labels, "predict_with", lambda det, weights, frames, conf: stand_in)
    det.retrain(one_box_dataset(tmp_path / "ann", 4, cls=0), "r1", unlabelled=unlabelled)
    listing = tmp_path / "work" / "pseudo-labels" / "r1" / "data.yaml"
    assert len(dataset_images(listing)) == 4 + 2  # 0.5 per annotated frame, of 3 eligible
    counts = dataset_class_counts(listing, 2)
    assert counts[1] == 2 and counts[0] in (4, 5)  # frame 3 brings its "a" box along
    assert any("pseudo-labels of the initial detector on 2 of 6" in line for line in said)
    again = tmp_path / "again"
    det2 = Detector(config, ["a", "b"], again, progress=None)
    det2.pretrain(lambda root: one_box_dataset(Path(root), 4, cls=1))
    det2.retrain(one_box_dataset(tmp_path / "ann2", 4, cls=0), "r1", unlabelled=unlabelled)
    def written(work):  # the pseudo-labelled frames' pixels, as written
        folder = work / "pseudo-labels" / "r1" / "frames" / "images"
        return [p.read_bytes() for p in sorted(folder.iterdir())]

    # The same sample: the same seed and number of annotated frames.
    assert written(again) == written(tmp_path / "work") and len(written(again)) == 2

    # The initial detector's predictions, after a retrain changed the current model: those
    # of a detector that loads the initial weights, not the current model's (at a threshold
    # low enough for a barely trained network to give boxes).
    fresh = Detector(config, ["a", "b"], tmp_path / "fresh")
    fresh.load(det.initial_weights)
    got = real_predict_with(det, read_weights(det.initial_weights), unlabelled, 1e-6)
    want, current = fresh.predict(unlabelled, conf=1e-6), det.predict(unlabelled, conf=1e-6)
    assert sum(len(g) for g in got) > 0
    for g, w in zip(got, want, strict=True):
        np.testing.assert_array_equal(g.boxes, w.boxes)
        np.testing.assert_array_equal(g.scores, w.scores)
    assert any(len(g) != len(c) or not np.array_equal(g.scores, c.scores)
               for g, c in zip(got, current, strict=True))

    # No unannotated frame shows a missed class: the retrain trains on the annotations alone
    # and no empty pseudo-label dataset is written.
    monkeypatch.setattr(pseudo_labels, "predict_with",
                        lambda det, weights, frames, conf: [Detections.empty()] * len(frames))
    det.retrain(one_box_dataset(tmp_path / "ann4", 4, cls=0), "r2", unlabelled=unlabelled)
    assert not (tmp_path / "work" / "pseudo-labels" / "r2").exists()
    assert any("pseudo-labels of the initial detector on 0 of 6" in line for line in said)

    off = Detector(DetectorConfig(image_size=64, pretrain_epochs=0, retrain_epochs=1, batch=4),
                   ["a", "b"], tmp_path / "off")
    off.pretrain(lambda root: one_box_dataset(Path(root), 4, cls=1))
    monkeypatch.setattr(pseudo_labels, "predict_with",
                        lambda *args: pytest.fail("the initial detector was asked"))
    off.retrain(one_box_dataset(tmp_path / "ann3", 4, cls=0), "r1", unlabelled=unlabelled)
    assert not (tmp_path / "off" / "pseudo-labels").exists()


def test_the_initial_predictions_are_made_once_and_given_at_each_confidence(monkeypatch):
    """One pass of the initial detector, at the lowest confidence asked for, serves each use
    at its own: the boxes (and their probability rows) at or above it, the same as
    confident_boxes keeps; below the lowest is refused (those boxes were never made)."""
    import eal.detector.pseudo_labels as pseudo_labels

    calls = []
    made = [_prediction([0, 1, 1], [0.25, 0.6, 0.9]), Detections.empty(2)]
    made[0] = Detections(made[0].boxes, made[0].classes, made[0].scores,
                         np.eye(3, 2, dtype=np.float32))
    monkeypatch.setattr(pseudo_labels, "predict_with",
                        lambda det, weights, frames, conf: calls.append(conf) or made)
    frames = [np.zeros((8, 8, 3), np.uint8)] * 2
    predictions = InitialPredictions(object(), {}, frames, 0.2)
    assert calls == []  # made when first asked
    assert predictions.at(0.2) is made
    high = predictions.at(0.5)
    assert calls == [0.2]
    np.testing.assert_array_equal(high[0].scores, np.float32([0.6, 0.9]))
    np.testing.assert_array_equal(high[0].probs, np.eye(3, 2, dtype=np.float32)[1:])
    kept = confident_boxes(made[0], 0.5)
    np.testing.assert_array_equal(high[0].boxes, kept.boxes)
    np.testing.assert_array_equal(high[0].classes, kept.classes)
    assert len(high[1]) == 0
    with pytest.raises(eal.EalError, match=r"made at confidence 0\.2, asked at 0\.1"):
        predictions.at(0.1)


def test_pseudo_labels_and_the_distilled_classes_share_one_pass(tmp_path, monkeypatch):
    """A real retrain with pseudo-labels (at 0.5) and distillation of the missed classes the
    initial detector finds (at the detector's 0.2): the initial detector runs over the
    unannotated frames once, at 0.2, and each use reads its own confidence's boxes."""
    monkeypatch.setenv("EAL_CACHE", str(tmp_path / "cache"))
    import eal.detector.pseudo_labels as pseudo_labels

    unlabelled = [np.full((32, 32, 3), 5 * k, np.uint8) for k in range(4)]
    # Both "b" and "c" are missed by the annotations: "b" at 0.8 on frame 2 (pseudo-labelled,
    # so no longer missed), "c" at 0.3 on frames 0, 1 and 3 (found at 0.2 on three frames,
    # too weak to pseudo-label).
    stand_in = [_prediction([2], [0.3]), _prediction([2], [0.3]), _prediction([1], [0.8]),
                _prediction([2], [0.3])]
    calls = []
    monkeypatch.setattr(pseudo_labels, "predict_with",
                        lambda det, weights, frames, conf: calls.append(conf) or stand_in)
    config = DetectorConfig(image_size=64, pretrain_epochs=0, retrain_epochs=1, batch=4,
                            conf=0.2, retrain_pseudo_labels=1.0, retrain_pseudo_label_conf=0.5,
                            retrain_distill_absent_classes=True, retrain_distill_min_frames=3)
    det = Detector(config, ["a", "b", "c"], tmp_path / "work")
    det.pretrain(lambda root: one_box_dataset(Path(root), 4, cls=1))
    det.retrain(one_box_dataset(tmp_path / "ann", 4, cls=0), "r1", unlabelled=unlabelled)
    assert calls == [0.2]
    listing = tmp_path / "work" / "pseudo-labels" / "r1" / "data.yaml"
    assert len(dataset_images(listing)) == 4 + 1  # frame 2 alone has a box at 0.5 or more
    assert det.distilled_classes == ["c"]


def test_labels_without_drop_the_boxes_of_the_classes_named():
    labels = GroundTruth(np.arange(12, dtype=np.float32).reshape(3, 4), np.array([0, 2, 1]))
    kept = labels_without(labels, [2, 5])
    assert kept.classes.tolist() == [0, 1]
    np.testing.assert_array_equal(kept.boxes, labels.boxes[[0, 2]])
    assert len(labels_without(labels, [0, 1, 2])) == 0
    assert labels_without(labels, []).classes.tolist() == [0, 2, 1]


def test_pseudo_label_missed_is_checked():
    with pytest.raises(eal.InputError, match="retrain_pseudo_label_missed must be"):
        DetectorConfig(retrain_pseudo_label_missed="soft")
    for partial in ({"retrain_pseudo_labels": 1.0},
                    {"retrain_distill_absent_classes": True}):
        with pytest.raises(eal.InputError, match="set retrain_pseudo_labels above 0 and"):
            DetectorConfig(retrain_pseudo_label_missed="distill", **partial)
    DetectorConfig(retrain_pseudo_label_missed="distill", retrain_pseudo_labels=1.0,
                   retrain_distill_absent_classes=True)


def test_the_missed_classes_can_be_distilled_on_the_pseudo_labelled_frames(tmp_path,
                                                                          monkeypatch):
    """A real retrain with retrain_pseudo_label_missed = "distill": the frames chosen are
    those of the "boxes" rule, labelled with the initial detector's boxes of the classes the
    annotations show only, so the missed classes stay absent and are distilled."""
    monkeypatch.setenv("EAL_CACHE", str(tmp_path / "cache"))
    import eal.detector.pseudo_labels as pseudo_labels

    unlabelled = [np.full((32, 32, 3), 5 * k, np.uint8) for k in range(4)]
    # "b" (missed) at 0.8 on frames 1 and 3, the latter with an "a" box (shown) at 0.9.
    stand_in = [Detections.empty(3), _prediction([1], [0.8]), Detections.empty(3),
                _prediction([1, 0], [0.8, 0.9])]
    monkeypatch.setattr(pseudo_labels, "predict_with", lambda det, weights, frames, conf: stand_in)
    chosen = {}
    for missed in ("boxes", "distill"):
        config = DetectorConfig(image_size=64, pretrain_epochs=0, retrain_epochs=1, batch=4,
                                retrain_pseudo_labels=1.0, retrain_pseudo_label_conf=0.5,
                                retrain_distill_absent_classes=True,
                                retrain_pseudo_label_missed=missed)
        det = Detector(config, ["a", "b", "c"], tmp_path / missed)
        det.pretrain(lambda root: one_box_dataset(Path(root), 4, cls=1))
        det.retrain(one_box_dataset(tmp_path / f"ann-{missed}", 4, cls=0), "r1",
                    unlabelled=unlabelled)
        listing = tmp_path / missed / "pseudo-labels" / "r1" / "data.yaml"
        chosen[missed] = (len(dataset_images(listing)), dataset_class_counts(listing, 3).tolist(),
                          det.distilled_classes)
    assert chosen["boxes"] == (4 + 2, [5, 2, 0], ["c"])
    assert chosen["distill"] == (4 + 2, [5, 0, 0], ["b", "c"])
