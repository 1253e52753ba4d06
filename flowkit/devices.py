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

import argparse
from typing import Optional, Union

import torch

DeviceLike = Union[None, str, torch.device]

# what every --device option says it takes
DEVICE_HELP = "auto (cuda when available, else cpu), cpu, cuda, cuda:N or mps"


def device_name(name: DeviceLike) -> str:
    """``name`` checked for its form only (no hardware asked), as its canonical string.

    For values stored before the device is used (``TrainConfig.device``): a typo fails at
    once, a device this machine lacks only when :func:`resolve_device` runs.

    Raises:
        ValueError: not ``auto``, ``cpu``, ``cuda``, ``cuda:N`` or ``mps``.

    Example:
        >>> device_name("CUDA:1"), device_name(None)
        ('cuda:1', 'auto')
    """
    if name is None or (isinstance(name, str) and name.strip().lower() == "auto"):
        return "auto"
    try:
        device = torch.device(name.strip().lower() if isinstance(name, str) else name)
    except (RuntimeError, TypeError):
        device = None
    if device is None or device.type not in ("cpu", "cuda", "mps"):
        raise ValueError(f"device {str(name)!r} is unknown; use 'auto', 'cpu', 'cuda', 'cuda:N' or 'mps'")
    return str(device)


def add_device_argument(
    parser: argparse.ArgumentParser, default: Optional[str] = "auto", what: str = "", unset: str = ""
) -> None:
    """The ``--device`` option of a command: any name :func:`resolve_device` takes.

    The name is checked when the command runs (``flowkit.cli_errors.command_device``), so
    an unknown or missing device is one error line, the same in every command.

    Args:
        parser: the command's parser.
        default: the default name (None: unset, the command decides; ``unset`` says how).
        what: what the device runs, for the help text ("training", "the viewer's model").
        unset: for ``default=None``, what the command does then ("the configs' device").

    Example:
        >>> p = argparse.ArgumentParser()
        >>> add_device_argument(p, default="cpu")
        >>> p.parse_args(["--device", "cuda:1"]).device
        'cuda:1'
    """
    shown = default if default is not None else unset or "auto"
    parser.add_argument(
        "--device", default=default, help=f"{what + ': ' if what else ''}{DEVICE_HELP} (default: {shown})"
    )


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
    canonical = device_name(name)
    if canonical == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    device = torch.device(canonical)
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
    if device_name(name) == "auto":
        return "auto"
    return str(resolve_device(name))


__all__ = ["DEVICE_HELP", "DeviceLike", "add_device_argument", "device_name", "device_option", "resolve_device"]
