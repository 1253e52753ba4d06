"""Choosing the torch device: one rule for every command and API that takes ``device``.

``None`` and ``"auto"`` mean CUDA when it is available, else the CPU; any other name
(``"cpu"``, ``"cuda"``, ``"cuda:1"``, ``"mps"``) must exist and be usable here, otherwise
:func:`resolve_device` raises a one-line ``ValueError`` naming it.

Example:
    >>> resolve_device("cpu")
    device(type='cpu')
    >>> resolve_device("gpu")
    Traceback (most recent call last):
    ...
    ValueError: device 'gpu' is unknown; use 'auto', 'cpu', 'cuda', 'cuda:N' or 'mps'
"""

from __future__ import annotations

from typing import Optional, Union

import torch

DeviceLike = Union[None, str, torch.device]


def resolve_device(name: DeviceLike = None) -> torch.device:
    """The torch device for ``name``.

    Args:
        name: ``None`` / ``"auto"`` (CUDA when available, else CPU), ``"cpu"``, ``"cuda"``,
            ``"cuda:N"``, ``"mps"`` or a ``torch.device``.

    Returns:
        A ``torch.device`` that exists on this machine.

    Raises:
        ValueError: an unknown name, or a device that this machine does not have.

    Example:
        >>> resolve_device("auto").type in ("cpu", "cuda")
        True
    """
    if name is None or (isinstance(name, str) and name.strip().lower() == "auto"):
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    try:
        device = torch.device(name.strip().lower() if isinstance(name, str) else name)
    except (RuntimeError, TypeError):
        device = None
    if device is None or device.type not in ("cpu", "cuda", "mps"):
        raise ValueError(f"device {str(name)!r} is unknown; use 'auto', 'cpu', 'cuda', 'cuda:N' or 'mps'")
    if device.type == "cuda":
        count = torch.cuda.device_count() if torch.cuda.is_available() else 0
        if count == 0:
            raise ValueError(f"device {str(name)!r} is not available: torch sees no CUDA device here")
        if device.index is not None and device.index >= count:
            raise ValueError(f"device {str(name)!r} is not available: torch sees {count} CUDA device(s)")
    if device.type == "mps" and not (getattr(torch.backends, "mps", None) and torch.backends.mps.is_available()):
        raise ValueError(f"device {str(name)!r} is not available: no MPS backend here")
    return device


def device_option(name: DeviceLike) -> Optional[str]:
    """``name`` checked by :func:`resolve_device`, as the string a config field stores (None stays None).

    For options forwarded to a config that resolves the device later (``TrainConfig.device``):
    a bad name fails here, before any work starts.

    Example:
        >>> device_option("cpu"), device_option(None)
        ('cpu', None)
    """
    if name is None:
        return None
    if isinstance(name, str) and name.strip().lower() == "auto":
        return "auto"
    return str(resolve_device(name))


__all__ = ["DeviceLike", "device_option", "resolve_device"]
