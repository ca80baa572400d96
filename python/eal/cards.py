"""Model cards (``eal-model-card/1``): what ``eal pretrain`` writes beside a detector's weights
(suite, settings, machine, held-out quality); reading one, finding the one that belongs to a
weights file (by its SHA-256), and a line describing it."""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

from eal.detector import (
    file_sha256,
)
from eal.errors import InputError

__all__ = ["CARD_FORMAT", "card_beside", "describe", "load_card"]


CARD_FORMAT = "eal-model-card/1"


def card_beside(weights: Path) -> dict[str, Any] | None:
    """The model card of a weights file that ``eal pretrain`` wrote (``NAME.json`` or
    ``card.json`` beside it, naming the file's SHA-256), or None."""
    for path in (weights.with_suffix(".json"), weights.parent / "card.json"):
        if path.is_file():
            try:
                card = load_card(path)
            except InputError:
                continue
            if card.get("sha256") == file_sha256(weights):
                return card
    return None


def describe(card: dict[str, Any]) -> str:
    """One line naming a card's detector and its held-out quality."""
    evals = card.get("eval") or {}
    quality = (f", mean held-out mAP50 {evals['mean_map50']:.3f}" if "mean_map50" in evals
               else "")
    return (f"{card.get('model')} at {card.get('image_size')} px, suite "
            f"{card.get('suite_version')}, key {card.get('key')}{quality}")


def load_card(path: str | os.PathLike) -> dict[str, Any]:
    """A model card from its JSON file (an :class:`eal.InputError` when it is not one)."""
    try:
        card = json.loads(Path(path).read_text())
    except (OSError, ValueError) as err:
        raise InputError(f"model card {str(path)!r} is unreadable: {err}") from err
    if not isinstance(card, dict) or card.get("format") != CARD_FORMAT:
        raise InputError(f"model card {str(path)!r} is not an {CARD_FORMAT} card")
    return card
