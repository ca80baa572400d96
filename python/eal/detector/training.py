"""One ultralytics training whose inputs and outputs are eal weights files, never pickles.

ultralytics' own trainer reads its start model and its resume checkpoint by unpickling
``.pt`` files and writes ``last.pt`` as a pickle. :class:`SafeTrainer` keeps its training
loop (optimiser, EMA, augmentation, schedule: the numbers are ultralytics') and replaces the
three places that touch pickles:

- the network is built from a checked architecture (:mod:`eal.detector.weights`) and the
  start tensors copied in, in the order ultralytics builds and loads it (so a seeded training
  draws the same random numbers);
- each epoch's checkpoint is ``weights/last.safetensors`` (the EMA weights, rounded through
  float16 as ultralytics' own checkpoint rounds them) beside ``weights/resume.safetensors``
  (the optimiser's tensors, the EMA's update count and the epoch, in the header);
- a resume reads those two files (tensors and JSON only) instead of ``last.pt``.

It also sets what the classification loss does with the classes no training frame shows
(:class:`AbsentClasses`): ultralytics' class weights, or the start network's probabilities
as their targets.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Mapping, Sequence
from copy import deepcopy
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from eal.detector.architecture import build_network
from eal.detector.weights import FORMAT, network_state, write_weights
from eal.errors import EalError, InputError

__all__ = ["LAST", "RESUME", "AbsentClasses", "read_resume", "train"]

LAST = "last.safetensors"
RESUME = "resume.safetensors"
RESUME_FORMAT = "eal-training-resume/1"


@dataclass(frozen=True)
class AbsentClasses:
    """What a training's classification loss does with the classes none of its frames shows
    (:func:`eal.detector.dataset.absent_classes`). On fully labelled frames its target for
    such a class is 0 at every anchor: the frames teach only "never this class".

    Attributes:
        classes: the class indices.
        loss: ``"ignore"``: their loss is left out (class weight 0: their logits get no
            gradient and move only through the layers they share with the others);
            ``"distill"``: their targets are the start network's probabilities on the same
            augmented batch instead of 0 (learning without forgetting, for these classes
            only), so that the shared layers keep how the start network answered for them.
        background_only: with ``"distill"``, the start network's probabilities replace the
            zeros only at the anchors the loss assigns no labelled object to; at a labelled
            object's anchors the 0 stays, for it is a label there (the object is of a class
            the frames show), not a missing one.
    """

    classes: tuple[int, ...]
    loss: str
    background_only: bool = False

    def __post_init__(self) -> None:
        if self.loss not in ("ignore", "distill"):
            raise InputError(f"training: absent classes' loss must be 'ignore' or 'distill', "
                             f"got {self.loss!r}")
        if self.background_only and self.loss != "distill":
            raise InputError("training: background_only applies to the 'distill' loss only")


class _DistilledAbsentClasses:
    """ultralytics' detection loss with a teacher's probabilities as the targets of some
    classes. ultralytics computes the classification loss as ``bce(logits, targets)`` over
    ``(batch, anchors, classes)``, normalised by the sum of the assigned targets; the
    teacher's sigmoid outputs replace the targets of ``classes`` inside that call, so they
    carry the normalisation of the zeros they replace. With ``background_only`` they replace
    them only at the anchors whose targets are all 0 (those the assigner gives no labelled
    object: an assigned anchor's target is positive for its object's class). Every other
    attribute is the loss's."""

    def __init__(self, criterion, teacher, classes: Sequence[int],
                 background_only: bool = False) -> None:
        import torch

        self._criterion = criterion
        self._teacher = teacher
        self._classes = torch.as_tensor(list(classes), dtype=torch.long)
        self._background_only = background_only
        self._soft = None
        plain_bce = criterion.bce

        def soft_bce(logits, targets):
            soft = self._soft.to(targets.dtype)
            if self._background_only:
                background = targets.amax(dim=-1, keepdim=True) <= 0  # (B, anchors, 1)
                soft = soft * background
            targets = targets.clone()
            targets[..., self._classes] = soft
            return plain_bce(logits, targets)

        criterion.bce = soft_bce

    def __call__(self, preds, batch):
        import torch

        with torch.no_grad():
            raw = self._teacher(batch["img"])
            scores = (raw[1] if isinstance(raw, tuple) else raw)["scores"]  # (B, C, anchors)
            self._soft = scores.permute(0, 2, 1)[..., self._classes].sigmoid()
        return self._criterion(preds, batch)

    def __getattr__(self, name: str):
        return getattr(self._criterion, name)


def _optimizer_tensors(state: dict) -> tuple[dict, dict]:
    """An optimiser's ``state_dict()`` as (tensors, JSON-able rest)."""
    import torch

    tensors, scalars = {}, {}
    for index, entry in state["state"].items():
        for key, value in entry.items():
            if isinstance(value, torch.Tensor):
                tensors[f"optimizer.{index}.{key}"] = value.detach().to("cpu").contiguous()
            else:
                scalars[f"{index}.{key}"] = value
    return tensors, {"param_groups": state["param_groups"], "scalars": scalars}


def _optimizer_state(tensors: Mapping, meta: dict) -> dict:
    state: dict[int, dict] = {}
    for name, value in tensors.items():
        if name.startswith("optimizer."):
            _, index, key = name.split(".", 2)
            state.setdefault(int(index), {})[key] = value
    for name, value in meta.get("scalars", {}).items():
        index, key = name.split(".", 1)
        state.setdefault(int(index), {})[key] = value
    return {"state": state, "param_groups": meta["param_groups"]}


def read_resume(folder: Path, architecture: Mapping, class_names: Sequence[str]) -> dict | None:
    """The resume state an interrupted :func:`train` left in ``folder/weights`` (None when
    there is none): ``{"state": EMA tensors, "optimizer": state dict, "epoch", "updates",
    "best_fitness"}``, read without unpickling.

    Raises:
        eal.InputError: the file is unreadable or of another network or other classes.
    """
    from eal.detector.weights import read_safetensors

    path = folder / "weights" / RESUME
    if not path.is_file():
        return None
    tensors, header = read_safetensors(path)
    try:
        meta = json.loads(header.get("resume", "null"))
        ok = (isinstance(meta, dict) and meta.get("format") == RESUME_FORMAT
              and json.loads(header["architecture"]) == json.loads(
                  json.dumps(dict(architecture)))
              and json.loads(header["class_names"]) == list(class_names))
    except (KeyError, ValueError, TypeError) as err:
        raise InputError(f"training: {str(path)!r} has no readable header ({err}); delete "
                         f"it to start the training again") from err
    if not ok:
        raise InputError(f"training: {str(path)!r} is the checkpoint of another network or "
                         f"other classes; delete it to start the training again")
    try:
        return {"state": {k.removeprefix("ema."): v for k, v in tensors.items()
                          if k.startswith("ema.")},
                "optimizer": _optimizer_state(tensors, meta), "epoch": int(meta["epoch"]),
                "updates": int(meta["updates"]), "best_fitness": meta.get("best_fitness")}
    except (KeyError, ValueError, TypeError) as err:
        raise InputError(f"training: {str(path)!r} is damaged ({err}); delete it to start "
                         f"the training again") from err


def _trainer_class():
    from ultralytics.models.yolo.detect import DetectionTrainer

    class SafeTrainer(DetectionTrainer):
        """ultralytics' detection trainer with eal's network, checkpoints and resume."""

        eal_architecture: dict
        eal_class_names: list[str]
        eal_start: Mapping | None
        eal_resume: dict | None
        eal_absent: AbsentClasses | None = None

        def set_class_weights(self):
            if self.eal_absent is None or self.eal_absent.loss != "ignore":
                return super().set_class_weights()
            # ultralytics multiplies each class's classification loss by its weight: 0 for
            # the ignored classes (those no training frame shows), so that their logits get no
            # gradient (the frames would teach only "never this class"), 1 for the others
            # (unchanged).
            import torch
            from ultralytics.utils.torch_utils import unwrap_model

            weights = torch.ones(int(self.data["nc"]), dtype=torch.float32)
            weights[list(self.eal_absent.classes)] = 0.0
            unwrap_model(self.model).class_weights = weights.to(self.device)
            return None

        def setup_model(self):
            net = build_network(self.eal_architecture, self.data["nc"], self.eal_class_names,
                                verbose=False, channels=self.data.get("channels", 3))
            net = self.set_model_names_for_load(net)
            start = self.eal_resume["state"] if self.eal_resume else self.eal_start
            if start is not None:
                try:
                    net.load_state_dict(start, strict=True)
                except RuntimeError as err:
                    raise InputError(f"training: the start weights do not fit the network: "
                                     f"{str(err).splitlines()[0]}") from err
            if self.eal_absent is not None and self.eal_absent.loss == "distill":
                self._distill_from_start(net)
            self.model = net
            return self.eal_resume

        def _distill_from_start(self, net) -> None:
            # The teacher is the start network (a resumed training's too: eal_start stays
            # the initial weights), built when ultralytics first asks the model for its loss,
            # on the model's device by then.
            from eal.detector.ultralytics_glue import inference_network

            if self.eal_start is None:
                raise InputError("training: distillation needs start weights")
            plain_criterion = net.init_criterion

            def init_criterion():
                teacher = build_network(self.eal_architecture, self.data["nc"],
                                        self.eal_class_names, verbose=False,
                                        channels=self.data.get("channels", 3))
                teacher.load_state_dict(self.eal_start, strict=True)
                teacher = teacher.to(next(net.parameters()).device).eval()
                for p in teacher.parameters():
                    p.requires_grad_(False)
                return _DistilledAbsentClasses(plain_criterion(), inference_network(teacher),
                                               self.eal_absent.classes,
                                               self.eal_absent.background_only)

            net.init_criterion = init_criterion

        def resume_training(self, ckpt):
            if ckpt is None:
                return
            start_epoch = ckpt["epoch"] + 1
            if not 0 < start_epoch < self.epochs:
                raise EalError(f"training: nothing to resume (epoch {start_epoch} of "
                               f"{self.epochs})")
            groups = ckpt["optimizer"]["param_groups"]
            for saved, group in zip(groups, self.optimizer.param_groups, strict=False):
                saved["fused"] = group.get("fused")
            self.optimizer.load_state_dict(ckpt["optimizer"])
            self.ema.ema.load_state_dict(ckpt["state"], strict=True)
            self.ema.updates = ckpt["updates"]
            self.best_fitness = ckpt["best_fitness"]
            self.start_epoch = start_epoch

        def save_model(self):
            import torch
            from safetensors.torch import save

            from eal.files import atomic_write_bytes

            # What ultralytics' last.pt holds: the EMA, rounded through float16 (overflow
            # clamped), in the default memory layout.
            ema = deepcopy(self.ema.ema).half().to(memory_format=torch.contiguous_format)
            for v in ema.state_dict().values():
                if isinstance(v, torch.Tensor) and v.is_floating_point():
                    torch.nan_to_num_(v)
            state = network_state(ema)
            tensors, meta = _optimizer_tensors(deepcopy(self.optimizer.state_dict()))
            tensors.update({f"ema.{k}": v for k, v in state.items()})
            meta.update(format=RESUME_FORMAT, epoch=self.epoch, updates=self.ema.updates,
                        best_fitness=self.best_fitness)
            header = {"format": FORMAT, "resume": json.dumps(meta),
                      "architecture": json.dumps(self.eal_architecture, sort_keys=True),
                      "class_names": json.dumps(self.eal_class_names)}
            # One file holds everything a resume reads, written atomically: an interruption
            # leaves the previous epoch's whole state or this one's.
            atomic_write_bytes(self.wdir / RESUME, save(tensors, metadata=header))
            write_weights(self.wdir / LAST, state, self.eal_architecture, self.eal_class_names)
            if self.save_period > 0 and self.epoch % self.save_period == 0:
                write_weights(self.wdir / f"epoch{self.epoch}.safetensors", state,
                              self.eal_architecture, self.eal_class_names)
            return True

        def _handle_nan_recovery(self, epoch):
            # ultralytics reloads last.pt here; eal's trainings keep going (as ultralytics
            # does in a first epoch) and a non-finite loss shows in the epoch log.
            return False

    return SafeTrainer


def train(*, architecture: Mapping, class_names: Sequence[str], start: Mapping | None,
          data_yaml: Path, project: Path, tag: str, args: dict[str, Any],
          callbacks: Mapping[str, Sequence[Callable]] | None = None,
          resume: bool = False, absent: AbsentClasses | None = None) -> Path:
    """Trains a network of ``architecture`` from ``start`` (a state dict; None: torch's
    random initialisation) on a YOLO dataset, into ``project/tag``.

    Args:
        args: ultralytics' training arguments (epochs, lr0, imgsz, ...).
        callbacks: extra ultralytics callbacks by event.
        resume: continue an interrupted training found in ``project/tag`` from its last
            epoch (:func:`read_resume`); without one, train from the start.
        absent: what the classification loss does with the classes the training set does
            not show (:class:`AbsentClasses`); None: ultralytics' own loss.

    Returns:
        ``project/tag/weights/last.safetensors``: the final EMA weights.
    """
    from ultralytics.utils import callbacks as ul_callbacks

    folder = Path(project) / tag
    resume_state = read_resume(folder, architecture, class_names) if resume else None
    hooks = ul_callbacks.get_default_callbacks()
    for event, fns in (callbacks or {}).items():
        hooks[event].extend(fns)
    overrides = {"model": str(architecture.get("yaml_file") or "model.yaml"), "task": "detect",
                 "data": str(data_yaml), "mode": "train", "project": str(project), "name": tag,
                 "exist_ok": True, **args}
    trainer_class = _trainer_class()
    trainer = trainer_class(overrides=overrides, _callbacks=hooks)
    trainer.eal_architecture = dict(architecture)
    trainer.eal_class_names = list(class_names)
    trainer.eal_start = start
    trainer.eal_resume = resume_state
    if absent is not None and absent.classes:
        nc = len(class_names)
        bad = [c for c in absent.classes if not 0 <= int(c) < nc]
        if bad:
            raise InputError(f"training: absent classes {bad} are not in 0-{nc - 1}")
        trainer.eal_absent = absent
    trainer.train()
    last = Path(trainer.wdir) / LAST
    if not last.is_file():
        raise EalError(f"detector: training {tag} wrote no weights in {trainer.save_dir}")
    return last
