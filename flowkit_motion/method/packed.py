"""A packed pretrained folder (written by :func:`flowkit_motion.pretrained.pack_pretrained`): find, verify, load.

The folder layout is described in :mod:`flowkit_motion.pretrained`; this module reads it, on
the method floor, so that the evaluation floor can use a shipped model and its evaluators
without importing the packer above it.

Example:
    >>> from flowkit_motion.method.packed import resolve_pretrained
    >>> resolve_pretrained("no-such-model")
    Traceback (most recent call last):
    ...
    ValueError: pretrained: unknown model 'no-such-model'; valid: ...
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any, Optional, Union

from flowkit.checksum import sha256_file
from flowkit_motion.method.pipeline import load

PRETRAINED_DIR = Path(__file__).resolve().parents[1] / "pretrained"
FORMAT = "flowkit-motion-pretrained"
FORMAT_VERSION = 1
MANIFEST = "manifest.json"
MODEL_CARD = "model_card.json"
LICENCE_FILE = "LICENCE"
EVALUATOR_DIR = "evaluators"
EVALUATOR_FILES = {"action": Path(EVALUATOR_DIR) / "action.pt", "style": Path(EVALUATOR_DIR) / "style.pt"}
# a pretrained folder is a run folder (file names from flowkit_motion.method.rundir) plus the evaluators


def available_pretrained() -> list[str]:
    """Names of the pretrained models shipped in the package (folders with a manifest)."""
    if not PRETRAINED_DIR.is_dir():
        return []
    return sorted(p.name for p in PRETRAINED_DIR.iterdir() if (p / MANIFEST).is_file())


def resolve_pretrained(name_or_path: Union[str, os.PathLike]) -> Path:
    """The folder of a shipped name or an explicit folder path.

    Raises:
        ValueError: neither a shipped name nor a folder holding a manifest (lists the names).
    """
    text = str(name_or_path)
    path = Path(text)
    if path.is_dir() and (path / MANIFEST).is_file():
        return path
    shipped = PRETRAINED_DIR / text
    if os.sep not in text and (shipped / MANIFEST).is_file():
        return shipped
    names = available_pretrained()
    valid = ", ".join(names) if names else "none shipped in this installation"
    if path.is_dir():
        raise ValueError(f"pretrained: folder {path} has no {MANIFEST} (not a packed model); shipped models: {valid}")
    raise ValueError(f"pretrained: unknown model {text!r}; valid: {valid} (or a folder written by pack-pretrained)")


def verify_pretrained(folder: Union[str, os.PathLike]) -> dict[str, Any]:
    """Check every file of a pretrained folder against its manifest; return the manifest.

    Raises:
        ValueError: unreadable manifest, a missing file or a checksum mismatch (names the file).
    """
    folder = Path(folder)
    path = folder / MANIFEST
    try:
        manifest = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise ValueError(f"{path}: unreadable manifest ({exc})") from None
    if manifest.get("format") != FORMAT or int(manifest.get("format_version", 0)) > FORMAT_VERSION:
        raise ValueError(f"{path}: not a {FORMAT} manifest of version <= {FORMAT_VERSION}")
    for rel, entry in manifest["files"].items():
        file = folder / rel
        if not file.is_file():
            raise ValueError(f"{file}: listed in {MANIFEST} but missing")
        digest = sha256_file(file)
        if digest != entry["sha256"]:
            raise ValueError(
                f"{file}: sha256 {digest[:16]}... does not match the manifest's {entry['sha256'][:16]}... "
                "(file corrupted or edited)"
            )
    return manifest


def load_pretrained(name_or_path: Union[str, os.PathLike], device: Optional[str] = None) -> Any:
    """A pretrained model as a :class:`flowkit_motion.method.pipeline.MotionPipeline`, checksums verified.

    Args:
        name_or_path: a shipped name (:func:`available_pretrained`) or a folder written by
            :func:`pack_pretrained`.
        device: "cpu", "cuda" or None (cuda when available).

    Returns:
        The pipeline; ``pipe.model_card`` holds the model card (recommended sampling
        settings under ``"recommended_sampling"``). The recommended guidance and snap
        setting are the pipeline's defaults, so ``pipe.sample(n)`` samples as the card's
        numbers were measured.

    Raises:
        ValueError: unknown name (valid ones listed) or a file whose checksum does not match.
    """
    folder = resolve_pretrained(name_or_path)
    verify_pretrained(folder)
    pipe = load(folder, device=device)
    pipe.model_card = json.loads((folder / MODEL_CARD).read_text())
    rec = pipe.model_card.get("recommended_sampling", {})
    if pipe.conditional and "guidance" in rec:
        pipe.config["stage2"]["guidance"] = float(rec["guidance"])
    if "snap" in rec:
        pipe.config["stage2"]["snap_to_codebook"] = bool(rec["snap"])
    return pipe


def recommended_sampling(
    pipe: Any,
    guidance: Optional[float] = None,
    snap: Optional[bool] = None,
) -> tuple[Optional[float], Optional[bool]]:
    """``(guidance, snap)``: the given values, or the model card's recommendation where None.

    A run without a model card, or an unconditional one (no guidance), keeps the values given.

    Example:
        >>> class Pipe: conditional, model_card = True, {"recommended_sampling": {"guidance": 2.0, "snap": False}}
        >>> recommended_sampling(Pipe()), recommended_sampling(Pipe(), 1.5, True)
        ((2.0, False), (1.5, True))
    """
    rec = (getattr(pipe, "model_card", None) or {}).get("recommended_sampling", {})
    if guidance is None and pipe.conditional:
        guidance = rec.get("guidance")
    if snap is None:
        snap = rec.get("snap")
    return guidance, snap


__all__ = [
    "EVALUATOR_FILES",
    "MANIFEST",
    "MODEL_CARD",
    "PRETRAINED_DIR",
    "available_pretrained",
    "load_pretrained",
    "recommended_sampling",
    "resolve_pretrained",
    "verify_pretrained",
]
