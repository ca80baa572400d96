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
"""

from __future__ import annotations

from collections.abc import Mapping

from eal.errors import InputError

__all__ = ["check_alpha", "interpolate"]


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
