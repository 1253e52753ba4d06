"""The evaluators a packed pretrained folder carries (``evaluators/action.pt``, ``evaluators/style.pt``).

Example:
    >>> from flowkit_motion.eval.shipped import shipped_evaluator
    >>> shipped_evaluator("action", {"dataset": "none"}) is None
    True
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any, Mapping, Optional, Union

from flowkit_motion.eval.evaluator import MotionEvaluator
from flowkit_motion.method.packed import (
    EVALUATOR_FILES,
    MODEL_CARD,
    PRETRAINED_DIR,
    available_pretrained,
    resolve_pretrained,
    verify_pretrained,
)


def pretrained_evaluators(name_or_path: Union[str, os.PathLike]) -> tuple[Any, Optional[Any]]:
    """(action evaluator, style evaluator or None) shipped with a pretrained model, checksums verified."""
    folder = resolve_pretrained(name_or_path)
    verify_pretrained(folder)
    style = folder / EVALUATOR_FILES["style"]
    return (
        MotionEvaluator.load(folder / EVALUATOR_FILES["action"]),
        MotionEvaluator.load(style) if style.is_file() else None,
    )


def shipped_evaluator(target: str, version: Mapping[str, Any]) -> Optional[tuple[Path, Any]]:
    """The evaluator a shipped pretrained model carries for this dataset version, if any.

    A fresh installation then measures with the very weights the published numbers were
    measured with, instead of training its own (minutes, and on another CPU not bit for
    bit the same weights).

    Args:
        target: "action" or "style".
        version: what the evaluator would be trained from now
            (:func:`flowkit_motion.eval.train.data_version`: dataset, preprocessing,
            split, recipe); only an evaluator whose model card records exactly this is used.

    Returns:
        (file, evaluator) with the pretrained folder's checksums verified, or None.
    """
    for name in available_pretrained():
        folder = PRETRAINED_DIR / name
        file = folder / EVALUATOR_FILES[target]
        try:
            card = json.loads((folder / MODEL_CARD).read_text())
        except (OSError, json.JSONDecodeError):
            continue  # not a usable pretrained folder; load_pretrained reports it when asked for
        described = (card.get("evaluators") or {}).get(target) or {}
        if file.is_file() and described.get("data") == dict(version):
            verify_pretrained(folder)
            return file, MotionEvaluator.load(file)
    return None


__all__ = ["pretrained_evaluators", "shipped_evaluator"]
