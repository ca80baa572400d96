"""retrain_distill_absent_classes: the initial detector's probabilities as the targets of the
classes no training frame shows. Checked on ultralytics' real detection loss (the targets
replaced, nothing else) and in a real retrain (the teacher is the initial network, every
batch)."""

from __future__ import annotations

from pathlib import Path

import pytest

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
