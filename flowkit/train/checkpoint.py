"""Checkpoint files: atomic writes, a checksum over the whole content, safe loading.

A checkpoint is an ordinary ``torch.save`` file (``torch.load(path, weights_only=True)``
opens it: zip readers ignore trailing bytes) holding a dict of tensors and plain values,
followed by a one-line trailer ``FLOWKIT-SHA256:<hex>`` over all the bytes before it. A
truncated file (no trailer) and a flipped byte anywhere (the digest differs) are both
detected before a single weight is used.

Writing goes to a temporary file in the same folder, is flushed and fsynced, renamed over
the final name and the folder is fsynced: a kill at any moment leaves either the old
state or the new file, never half a file under a checkpoint name.
"""

from __future__ import annotations

import hashlib
import io
import os
import re
import warnings
from pathlib import Path
from typing import Any, Optional, Union

import torch

from flowkit.checksum import load_failure
from flowkit.fileio import atomic_path, fsync_dir

FORMAT = "flowkit-checkpoint"
FORMAT_VERSION = 1
_NAME = re.compile(r"^ckpt-(\d{8,})\.pt$")


class CheckpointError(RuntimeError):
    """A checkpoint file is unreadable, corrupt, or belongs to another model/config."""


class CheckpointMismatchError(ValueError):
    """A checkpoint belongs to another model or config; the message names the keys."""


def checkpoint_name(step: int) -> str:
    return f"ckpt-{step:08d}.pt"


_TRAILER = b"\nFLOWKIT-SHA256:"
_TRAILER_LEN = len(_TRAILER) + 64 + 1


def _trailer(payload: bytes) -> bytes:
    return _TRAILER + hashlib.sha256(payload).hexdigest().encode() + b"\n"


def save_checkpoint(state: dict[str, Any], path: Union[str, os.PathLike]) -> Path:
    """Write ``state`` (plus format, version and checksum) to ``path`` atomically.

    Args:
        state: dict of tensors / plain values (what ``weights_only=True`` can load).
        path: final file name; its folder is created.

    Returns:
        The path written.

    Example:
        >>> import tempfile, torch
        >>> p = save_checkpoint({"w": torch.ones(2)}, tempfile.mkdtemp() + "/c.pt")
        >>> load_checkpoint(p)["w"]
        tensor([1., 1.])
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    full = dict(state)
    full["format"] = FORMAT
    full["format_version"] = FORMAT_VERSION
    buf = io.BytesIO()
    torch.save(full, buf)
    payload = buf.getvalue()
    with atomic_path(path) as tmp:
        tmp.write_bytes(payload + _trailer(payload))
    return path


def load_checkpoint(path: Union[str, os.PathLike], map_location: Union[str, torch.device] = "cpu") -> dict[str, Any]:
    """Load and verify a checkpoint written by :func:`save_checkpoint`.

    Uses ``torch.load(weights_only=True)``, so a crafted file cannot run code.

    Raises:
        CheckpointError: unreadable / truncated file, wrong format, or checksum mismatch;
            the message names the path.
    """
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise CheckpointError(f"checkpoint {path} cannot be read: {exc}") from exc
    if len(data) < _TRAILER_LEN or data[-_TRAILER_LEN:-65] != _TRAILER:
        raise CheckpointError(f"checkpoint {path} is truncated or not a flowkit checkpoint (no checksum trailer)")
    payload, trailer = data[:-_TRAILER_LEN], data[-_TRAILER_LEN:]
    if _trailer(payload) != trailer:
        raise CheckpointError(f"checkpoint {path} is corrupt: its SHA-256 differs from the one stored at its end")
    try:
        state = torch.load(io.BytesIO(payload), map_location="cpu", weights_only=True)
    except Exception as exc:  # zip/pickle errors of a truncated or damaged file
        raise CheckpointError(f"checkpoint {path} is corrupt or truncated ({load_failure(exc)})") from exc
    if not isinstance(state, dict) or state.get("format") != FORMAT:
        raise CheckpointError(f"checkpoint {path} is not a {FORMAT} file")
    version = state.get("format_version")
    if version != FORMAT_VERSION:
        raise CheckpointError(f"checkpoint {path} has format version {version!r}; this flowkit reads {FORMAT_VERSION}")
    if str(map_location) != "cpu":
        state = _to_device(state, map_location)
    return state


def _to_device(obj: Any, device: Union[str, torch.device]) -> Any:
    if isinstance(obj, torch.Tensor):
        return obj.to(device)
    if isinstance(obj, dict):
        return {k: _to_device(v, device) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_to_device(v, device) for v in obj]
    return obj


def list_checkpoints(folder: Union[str, os.PathLike]) -> list[tuple[int, Path]]:
    """(step, path) of the ``ckpt-*.pt`` files in ``folder``, newest step first."""
    folder = Path(folder)
    if not folder.is_dir():
        return []
    found = []
    for p in folder.iterdir():
        m = _NAME.match(p.name)
        if m:
            found.append((int(m.group(1)), p))
    return sorted(found, reverse=True)


def quarantine(path: Path) -> Path:
    """Rename a corrupt checkpoint to ``<name>.corrupt[.N]`` so it is kept for inspection
    and never overwritten by a later save under the same step."""
    target = path.with_name(path.name + ".corrupt")
    n = 1
    while target.exists():
        target = path.with_name(f"{path.name}.corrupt.{n}")
        n += 1
    os.replace(path, target)
    fsync_dir(path.parent)
    return target


def latest_valid_checkpoint(
    folder: Union[str, os.PathLike], quarantine_bad: bool = True
) -> Optional[tuple[Path, dict[str, Any]]]:
    """The newest checkpoint in ``folder`` that loads and verifies, with its state.

    Each bad one met on the way is reported by a warning naming its path (and, when
    ``quarantine_bad``, renamed to ``*.corrupt``); None when no valid one exists.
    """
    for _, path in list_checkpoints(folder):
        try:
            return path, load_checkpoint(path)
        except CheckpointError as exc:
            moved = ""
            if quarantine_bad:
                moved = f"; moved to {quarantine(path)}"
            warnings.warn(f"{exc}; skipping it for the previous checkpoint{moved}", stacklevel=2)
    return None


def load_model_weights(path: Union[str, os.PathLike], model: torch.nn.Module, which: str = "ema") -> torch.nn.Module:
    """Load the ``"ema"`` (default, used for sampling) or ``"model"`` weights of a
    checkpoint into ``model``.

    Args:
        path: a checkpoint file (e.g. ``run/checkpoints/best.pt``) or a run folder (its
            newest valid checkpoint is used).
        model: receives the weights (keys and shapes must match).
        which: "ema" or "model".

    Returns:
        ``model``.

    Raises:
        CheckpointError: no valid checkpoint, or keys/shapes do not match ``model``.
    """
    path = Path(path)
    if path.is_dir():
        folder = path / "checkpoints" if (path / "checkpoints").is_dir() else path
        found = latest_valid_checkpoint(folder, quarantine_bad=False)
        if found is None:
            raise CheckpointError(f"no valid checkpoint in {folder}")
        path, state = found
    else:
        state = load_checkpoint(path)
    if which not in ("ema", "model"):
        raise ValueError(f"which must be 'ema' or 'model', got {which!r}")
    weights = state[which] if state.get(which) is not None else state["model"]
    problems = compare_state_dicts(weights, model.state_dict())
    if problems:
        raise CheckpointError(f"checkpoint {path} does not fit this model: {problems}")
    model.load_state_dict(weights)
    return model


def model_signature(state_dict: dict[str, torch.Tensor]) -> dict[str, list[int]]:
    return {k: list(v.shape) for k, v in state_dict.items()}


def compare_state_dicts(saved: dict[str, Any], current: dict[str, Any]) -> str:
    """Describe key and shape differences ('' when they match)."""
    missing = sorted(set(current) - set(saved))
    unexpected = sorted(set(saved) - set(current))
    shapes = []
    for k in sorted(set(saved) & set(current)):
        a = list(saved[k].shape) if isinstance(saved[k], torch.Tensor) else list(saved[k])
        b = list(current[k].shape) if isinstance(current[k], torch.Tensor) else list(current[k])
        if a != b:
            shapes.append(f"{k} (checkpoint {a}, model {b})")
    parts = []
    if missing:
        parts.append(
            "keys missing from the checkpoint: " + ", ".join(missing[:20]) + (" ..." if len(missing) > 20 else "")
        )
    if unexpected:
        parts.append(
            "unexpected keys in the checkpoint: "
            + ", ".join(unexpected[:20])
            + (" ..." if len(unexpected) > 20 else "")
        )
    if shapes:
        parts.append("shape mismatch: " + ", ".join(shapes[:20]) + (" ..." if len(shapes) > 20 else ""))
    return "; ".join(parts)
