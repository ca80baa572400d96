"""retrain_distill_absent_classes: the initial detector's probabilities as the targets of the
classes no training frame shows. Checked on ultralytics' real detection loss (the targets
replaced, nothing else) and in a real retrain (the teacher is the initial network, every
batch)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import eal
from eal.detector import Detector, DetectorConfig
from eal.detector.training import AbsentClasses, _DistilledAbsentClasses
from tiny_datasets import one_box_dataset

torch = pytest.importorskip("torch")


def _net_and_batch():
    from ultralytics.cfg import get_cfg

    from eal.detector.architecture import architecture_of, build_network

    torch.manual_seed(0)
    net = build_network(architecture_of("yolov5nu.yaml"), 3, ["a", "b", "c"], verbose=False)
    net.args = get_cfg()
    net.train()
    batch = {"img": torch.rand(2, 3, 64, 64), "batch_idx": torch.tensor([0.0, 1.0]),
             "cls": torch.tensor([[0.0], [0.0]]),
             "bboxes": torch.tensor([[0.4, 0.4, 0.3, 0.3], [0.5, 0.5, 0.4, 0.4]])}
    return net, batch


class _Teacher:
    """Stands in for the initial network: given logits ``(B, C, anchors)`` as ultralytics'
    eval-mode head returns them beside its decoded boxes."""

    def __init__(self, scores):
        self.scores = scores
        self.images = []

    def __call__(self, images):
        self.images.append(images)
        return torch.zeros(1), {"scores": self.scores}


def _cls_bias_grads(net, batch, criterion):
    net.zero_grad()
    loss, _ = criterion(net(batch["img"]), batch)
    loss.sum().backward()
    return loss.detach(), [conv[-1].bias.grad.clone() for conv in net.model[-1].cv3]


def test_distilled_targets_replace_the_zeros_of_the_absent_classes_only():
    from ultralytics.utils.loss import v8DetectionLoss

    net, batch = _net_and_batch()
    plain_loss, plain = _cls_bias_grads(net, batch, v8DetectionLoss(net))
    with torch.no_grad():
        own = net(batch["img"])["scores"].detach()  # (B, C, anchors)

    # A teacher sure that the absent classes 1 and 2 are nowhere gives the plain targets.
    sure = _Teacher(torch.full_like(own, -1e4))
    loss, grads = _cls_bias_grads(net, batch, _DistilledAbsentClasses(
        v8DetectionLoss(net), sure, [1, 2]))
    torch.testing.assert_close(loss, plain_loss)
    assert sure.images and sure.images[0] is batch["img"]  # the same augmented batch

    # A teacher that answers as the network does for class 1: its logits get no gradient (the
    # target is its own probability), class 0, shown, learns as before; class 2 is not
    # distilled and pulled to 0 as before.
    agrees = _Teacher(own)
    _, grads = _cls_bias_grads(net, batch, _DistilledAbsentClasses(
        v8DetectionLoss(net), agrees, [1]))
    for g, p in zip(grads, plain, strict=True):
        assert abs(g[1].item()) < 1e-6 < abs(p[1].item())
        assert g[0].item() == pytest.approx(p[0].item(), rel=1e-5, abs=1e-9)
        assert g[2].item() == pytest.approx(p[2].item(), rel=1e-5, abs=1e-9)


def test_background_only_distillation_keeps_the_zeros_at_labelled_objects():
    """With background_only the teacher's probabilities become the targets only where the
    assigner gives no object; at an object's anchors the absent class keeps its 0."""
    from ultralytics.utils.loss import v8DetectionLoss

    net, batch = _net_and_batch()
    with torch.no_grad():
        own = net(batch["img"])["scores"].detach()
    seen = {}
    for background_only in (False, True):
        criterion = v8DetectionLoss(net)
        plain_bce = criterion.bce

        def recording_bce(logits, targets, key=background_only, plain=plain_bce):
            seen[key] = targets.detach().clone()
            return plain(logits, targets)

        criterion.bce = recording_bce  # wrapped in turn by the distilled loss
        sure = _Teacher(torch.full_like(own, 3.0))  # sigmoid(3): 0.953 everywhere
        _cls_bias_grads(net, batch, _DistilledAbsentClasses(criterion, sure, [1],
                                                            background_only))
    everywhere, background = seen[False], seen[True]
    objects = everywhere[..., 0] > 0  # the anchors assigned to the labelled class-0 boxes
    assert objects.any() and (~objects).any()
    p = torch.sigmoid(torch.tensor(3.0))
    torch.testing.assert_close(everywhere[..., 1], torch.full_like(everywhere[..., 1], p))
    assert (background[..., 1][objects] == 0).all()
    torch.testing.assert_close(background[..., 1][~objects],
                               torch.full_like(background[..., 1][~objects], p))
    # The other classes' targets are the plain ones in both.
    torch.testing.assert_close(background[..., [0, 2]], everywhere[..., [0, 2]])
    with pytest.raises(eal.InputError, match="'distill' loss only"):
        AbsentClasses((1,), "ignore", background_only=True)
    with pytest.raises(eal.InputError, match="set retrain_distill_absent_classes too"):
        DetectorConfig(retrain_distill_background_only=True)


def test_the_two_absent_class_losses_exclude_each_other():
    with pytest.raises(eal.InputError, match="exclude each other"):
        DetectorConfig(retrain_ignore_absent_classes=True, retrain_distill_absent_classes=True)
    with pytest.raises(eal.InputError, match="retrain_distill_absent_classes"):
        DetectorConfig(retrain_distill_absent_classes="yes")
    with pytest.raises(eal.InputError, match="'ignore' or 'distill'"):
        AbsentClasses((1,), "forget")


def test_a_retrain_distils_the_missed_class_from_the_initial_network(tmp_path, monkeypatch):
    """A real retrain: the loss is the distilled one, for the class the annotations miss, and
    its teacher answers as the initial network (not the trained one); off, the loss is
    ultralytics' own. (What the distilled targets change is checked on the loss above: a
    barely pretrained teacher's probabilities are about 0, as the plain targets.)"""
    from eal.detector.weights import read_weights

    monkeypatch.setenv("EAL_CACHE", str(tmp_path / "cache"))
    import eal.detector.model as model_module

    real_train = model_module.train
    criteria = []

    def record(trainer):
        if trainer.args.name == "r1":  # the retrains, not the pretrainings
            criteria.append(trainer.model.criterion)

    def train_recording(**kwargs):
        kwargs["callbacks"] = {**kwargs["callbacks"], "on_train_end": [record]}
        return real_train(**kwargs)

    monkeypatch.setattr(model_module, "train", train_recording)
    for k, distill in enumerate((True, False)):
        config = DetectorConfig(image_size=64, pretrain_epochs=1, retrain_epochs=2, batch=4,
                                retrain_lr=0.05, retrain_warmup_epochs=0.0,
                                retrain_distill_absent_classes=distill)
        det = Detector(config, ["a", "b"], tmp_path / f"work{k}")
        det.pretrain(lambda root: one_box_dataset(Path(root), 4, cls=1))
        det.retrain(one_box_dataset(tmp_path / f"ann{k}", 4, cls=0), "r1")  # "b" is missed
        if distill:
            det_distilled, initial = det, det.initial_weights
    distilled, plain = criteria
    assert isinstance(distilled, _DistilledAbsentClasses)
    assert distilled._classes.tolist() == [1]
    assert not isinstance(plain, _DistilledAbsentClasses)
    teacher = distilled._teacher
    assert not teacher.training
    # The teacher answers as the initial network does, not as the trained one.
    from eal.detector.ultralytics_glue import inference_network
    from eal.detector.weights import load_network

    image = torch.rand(1, 3, 64, 64)

    def scores(net):
        with torch.no_grad():
            return net(image)[1]["scores"]

    first = load_network(read_weights(initial), ["a", "b"])
    trained = load_network(read_weights(det_distilled.retrained_weights), ["a", "b"])
    torch.testing.assert_close(scores(teacher), scores(inference_network(first)))
    assert not torch.allclose(scores(teacher), scores(inference_network(trained)))


def _detections(classes):
    from eal.detections import Detections

    n = len(classes)
    return Detections(np.tile(np.array([[0, 0, 4, 4]], np.float32), (n, 1)),
                      np.asarray(classes, np.int64), np.full(n, 0.5, np.float32))


@settings(max_examples=60, deadline=None)
@given(frames=st.lists(st.lists(st.integers(0, 5), max_size=6), max_size=8),
       wanted=st.lists(st.integers(0, 5), max_size=6), min_frames=st.integers(1, 4))
def test_classes_on_frames_counts_each_frame_once(frames, wanted, min_frames):
    from eal.detector.pseudo_labels import classes_on_frames

    # Plain reference: a class qualifies when enough frames have at least one box of it.
    expected = sorted(c for c in set(wanted)
                      if sum(c in frame for frame in frames) >= min_frames)
    got = classes_on_frames([_detections(f) for f in frames], wanted, min_frames)
    assert got == expected


def test_distilling_the_found_classes_only_is_checked():
    from eal.detector.pseudo_labels import classes_on_frames

    with pytest.raises(eal.InputError, match="set retrain_distill_absent_classes too"):
        DetectorConfig(retrain_distill_min_frames=2)
    for bad in (-1, 1.5, True):
        with pytest.raises(eal.InputError, match="retrain_distill_min_frames must be"):
            DetectorConfig(retrain_distill_absent_classes=True, retrain_distill_min_frames=bad)
    with pytest.raises(eal.InputError, match="min_frames must be >= 1"):
        classes_on_frames([], [0], 0)


def test_a_retrain_distils_only_the_missed_classes_the_initial_detector_finds(tmp_path,
                                                                              monkeypatch):
    """A real retrain with ``retrain_distill_min_frames``: the initial detector's predictions
    on the unannotated frames decide which missed classes are distilled (here: the real
    search, then one that finds none), and the round's record says which."""
    monkeypatch.setenv("EAL_CACHE", str(tmp_path / "cache"))
    import eal.detector.model as model_module
    from eal.detector import pseudo_labels

    found_calls, criteria = [], []

    def found(predictions, classes, min_frames):
        out = pseudo_labels.classes_found(predictions, classes, min_frames)
        found_calls.append((len(predictions.frames), list(classes), min_frames, out))
        return out

    real_train = model_module.train

    def train_recording(**kwargs):
        kwargs["callbacks"] = {**kwargs["callbacks"], "on_train_end": [
            lambda trainer: criteria.append(trainer.model.criterion)]}
        return real_train(**kwargs)

    monkeypatch.setattr(model_module, "classes_found", found)
    config = DetectorConfig(image_size=64, pretrain_epochs=1, retrain_epochs=1, batch=4,
                            retrain_lr=0.05, retrain_warmup_epochs=0.0, conf=0.0,
                            retrain_distill_absent_classes=True, retrain_distill_min_frames=2)
    det = Detector(config, ["a", "b"], tmp_path / "work")
    det.pretrain(lambda root: one_box_dataset(Path(root), 4, cls=1))
    monkeypatch.setattr(model_module, "train", train_recording)
    unlabelled = [np.full((32, 32, 3), 40 * k, np.uint8) for k in range(3)]
    det.retrain(one_box_dataset(tmp_path / "ann1", 4, cls=0), "r1", unlabelled=unlabelled)
    (frames, classes, min_frames, out), = found_calls
    assert (frames, classes, min_frames) == (3, [1], 2)
    # At confidence 0 the initial detector gives boxes on every frame: "b", which it was
    # pretrained on, is found (a check that the search ran on real predictions).
    assert out == [1] and det.distilled_classes == ["b"]
    assert isinstance(criteria[-1], _DistilledAbsentClasses)
    assert criteria[-1]._classes.tolist() == [1]

    # No unannotated frame: nothing found, nothing distilled, ultralytics' own loss.
    det.retrain(one_box_dataset(tmp_path / "ann2", 4, cls=0), "r2")
    assert found_calls[-1][3] == [] and det.distilled_classes == []
    assert not isinstance(criteria[-1], _DistilledAbsentClasses)


def test_the_absent_class_loss_follows_the_options(tmp_path):
    from eal.detector.adaptation import absent_class_loss

    data = one_box_dataset(tmp_path / "ann", 2, cls=0)  # classes a, b: "b" is absent
    asked = []

    def find(classes):
        asked.append(list(classes))
        return []

    def plan(**options):
        return absent_class_loss(DetectorConfig(**options), 2, data, find)

    assert plan() == ([], None)
    assert plan(retrain_restore_absent_classes=True) == ([1], None)
    assert plan(retrain_ignore_absent_classes=True) == ([1], AbsentClasses((1,), "ignore"))
    assert plan(retrain_distill_absent_classes=True,
                retrain_distill_background_only=True) == (
        [1], AbsentClasses((1,), "distill", background_only=True))
    assert not asked  # the initial detector is asked only when the option narrows
    assert plan(retrain_distill_absent_classes=True, retrain_distill_min_frames=2) == (
        [1], AbsentClasses((), "distill"))
    assert asked == [[1]]
