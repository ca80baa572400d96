"""Adaptation that keeps what the initial detector knew: weight-space interpolation of the
retrained weights with the initial ones (WiSE-FT, Wortsman et al. 2022).

Retrained from its initial weights on a few dozen frames of a new house, a detector forgets
the classes those frames do not show. Interpolating every floating-point tensor between the
initial weights ``theta0`` and the retrained ``theta1``,

    theta = (1 - alpha) * theta0 + alpha * theta1,

keeps most of what was learnt on the new house while the initial weights hold the rest
(docs/benchmarks.md, "The adaptation recipe"). Batch-norm running statistics are
floating-point tensors and are interpolated too; integer tensors (batch norm's step counter)
are the retrained network's.

:func:`restore_classes` goes further for the classes no training frame showed: the head's
per-class tensors (the class-logit convolutions' output rows) get back their initial values,
so that the retrain's "never this class" is undone where it is stored per class, while the
layers shared by all classes keep what the frames taught. (What the retrain's loss does with
those classes, left out or distilled from the initial detector, is
:class:`eal.detector.training.AbsentClasses`.)
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from pathlib import Path
from typing import TYPE_CHECKING

from eal.errors import InputError

if TYPE_CHECKING:
    from eal.detector.training import AbsentClasses

__all__ = ["absent_class_loss", "absent_classes_note", "adapt", "check_alpha", "class_rows",
           "interpolate", "restore_classes"]


def absent_class_loss(config, class_count: int, data_yaml: Path,
                      find: Callable[[list[int]], list[int]]
                      ) -> tuple[list[int], AbsentClasses | None]:
    """The classes no frame of a retrain's dataset shows, and what its loss does with them.

    One rule for every option: a class is absent when no frame the retrain trains on (the
    annotations and any rehearsal or pseudo-labelled frames) shows it.

    Args:
        config: the detector's :class:`eal.detector.DetectorConfig`.
        class_count: the detector's number of classes.
        data_yaml: the retrain's dataset.
        find: ``find(classes)``: those of ``classes`` the initial detector finds in the house
            (:func:`eal.detector.pseudo_labels.classes_found`); asked only when
            ``retrain_distill_min_frames`` narrows the distillation.

    Returns:
        ``(absent, loss)``: the absent class indices (increasing; empty when no option acts
        on them) and the :class:`eal.detector.training.AbsentClasses` of the loss, or None
        for ultralytics' own loss.
    """
    from eal.detector.dataset import absent_classes
    from eal.detector.training import AbsentClasses

    kind = ("ignore" if config.retrain_ignore_absent_classes else
            "distill" if config.retrain_distill_absent_classes else None)
    if not kind and not config.retrain_restore_absent_classes:
        return [], None
    absent = absent_classes(data_yaml, class_count)
    acted_on = absent
    if kind == "distill" and config.retrain_distill_min_frames and absent:
        acted_on = find(absent)
    loss = (AbsentClasses(tuple(acted_on), kind, config.retrain_distill_background_only)
            if kind else None)
    return absent, loss


def absent_classes_note(absent: list[int], class_names: list[str], config,
                        distilled: int | None = None) -> str:
    """The progress line of a retrain whose training frames show none of the classes
    ``absent``: how many, and what the detector ``config``'s options do with them
    (``distilled``: how many of them the loss distils, when not all)."""
    done = [what for what, on in (
        ("left out of the loss", config.retrain_ignore_absent_classes),
        ("the initial detector's probabilities as targets" + (
            "" if distilled is None else
            f" for the {distilled} of them it finds in the house"),
         config.retrain_distill_absent_classes),
        ("initial head rows kept", config.retrain_restore_absent_classes)) if on]
    return (f"{len(absent)} of {len(class_names)} classes no training frame shows: "
            f"{', '.join(done) or 'no option acts on them'}")


def check_alpha(alpha: float) -> float:
    """``alpha`` as a float in ``(0, 1]``, or :class:`eal.InputError`."""
    value = float(alpha)
    if not 0.0 < value <= 1.0:
        raise InputError(f"adaptation: interpolation alpha must be in (0, 1], got {alpha!r}")
    return value


def interpolate(initial: Mapping, retrained: Mapping, alpha: float) -> dict:
    """The state dict ``(1 - alpha) * initial + alpha * retrained``.

    Args:
        initial, retrained: state dicts of one architecture (``name -> torch.Tensor``, the
            same names and shapes).
        alpha: the retrained weights' share, in ``(0, 1]``; 1 returns ``retrained``'s
            tensors (copied).

    Returns:
        A new state dict: floating-point tensors interpolated in float32 and cast back to the
        retrained tensor's dtype, others copied from ``retrained``.

    Raises:
        eal.InputError: the two do not have the same names and shapes, or alpha is outside
            ``(0, 1]``.
    """
    alpha = check_alpha(alpha)
    if set(initial) != set(retrained):
        extra = sorted(set(initial) ^ set(retrained))[:3]
        raise InputError(f"adaptation: the two networks' tensors differ (e.g. {extra})")
    out = {}
    for name, new in retrained.items():
        old = initial[name]
        if tuple(old.shape) != tuple(new.shape):
            raise InputError(f"adaptation: tensor {name!r} has shape {tuple(old.shape)} in the "
                             f"initial network and {tuple(new.shape)} in the retrained one")
        if new.is_floating_point() and alpha < 1.0:
            mixed = old.detach().float().to(new.device).lerp(new.detach().float(), alpha)
            out[name] = mixed.to(new.dtype)
        else:
            out[name] = new.detach().clone()
    return out


def class_rows(net) -> list[str]:
    """The state-dict names of a detection network's per-class tensors: the weight and bias
    of the last convolution of each class branch (``cv3``, and ``one2one_cv3`` where the head
    has one) of its detection head, whose output channel ``c`` is class ``c``'s logit.

    Args:
        net: an ultralytics detection model (``torch.nn.Module`` whose last layer has ``nc``
            and ``cv3``).

    Raises:
        eal.InputError: the network has no such head.
    """
    from torch import nn

    head = net.model[-1] if hasattr(net, "model") else None
    branches = [getattr(head, name, None) for name in ("cv3", "one2one_cv3")]
    if head is None or not hasattr(head, "nc") or branches[0] is None:
        raise InputError("adaptation: the network has no detection head with class branches")
    targets = {id(branch[-1]) for group in branches if group is not None for branch in group}
    names = []
    for name, module in net.named_modules():
        if id(module) in targets:
            if not isinstance(module, nn.Conv2d) or module.out_channels != head.nc:
                raise InputError(f"adaptation: {name!r} is not a class-logit convolution")
            names += [f"{name}.weight"] + ([f"{name}.bias"] if module.bias is not None else [])
    return names


def restore_classes(initial: Mapping, adapted: Mapping, rows: list[str],
                    classes: list[int]) -> dict:
    """``adapted`` with the rows ``classes`` of the tensors ``rows`` set back to ``initial``'s.

    Args:
        initial, adapted: state dicts of one architecture (``name -> torch.Tensor``).
        rows: names of tensors whose first dimension is indexed by class
            (:func:`class_rows`).
        classes: the class indices to restore (those no training frame showed); empty: a
            copy of ``adapted``.

    Returns:
        A new state dict: the tensors of ``rows`` are copies of ``adapted``'s with those
        rows restored; every other tensor is ``adapted``'s own (not copied: neither input
        is changed, and a state dict of a network's size is not copied twice).

    Raises:
        eal.InputError: a name is missing, or a class index is outside a tensor's rows.
    """
    out = dict(adapted)
    for name in rows:
        if name not in out or name not in initial:
            raise InputError(f"adaptation: tensor {name!r} is not in both networks")
        out[name] = out[name].detach().clone()
        n = out[name].shape[0]
        if any(not 0 <= c < n for c in classes):
            raise InputError(f"adaptation: class indices {classes} outside {name!r}'s {n} rows")
        for c in classes:
            out[name][c] = initial[name][c].to(out[name].device, out[name].dtype)
    return out


def adapt(initial, retrained: Path, alpha: float, rows: list[str], restore: list[int],
          class_names: list[str]) -> Path:
    """The adapted weights of a retrain: ``retrained`` (a weights file) interpolated with
    ``initial`` (read weights) at ``alpha`` (:func:`interpolate`), the rows ``restore`` of the
    tensors ``rows`` then set back to the initial ones (:func:`restore_classes`), written as
    ``adapted.safetensors`` beside ``retrained``. Returns that file, or ``retrained`` itself
    when there is nothing to change (alpha 1, no class to restore)."""
    from eal.detector.weights import SUFFIX, read_weights, write_weights

    alpha = check_alpha(alpha)
    if alpha == 1.0 and not restore:
        return Path(retrained)
    trained = read_weights(retrained)
    state = interpolate(initial.state, trained.state, alpha)
    if restore:
        state = restore_classes(initial.state, state, rows, restore)
    return write_weights(Path(retrained).with_name(f"adapted{SUFFIX}"), state,
                         trained.architecture, class_names)
