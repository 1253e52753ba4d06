"""Device names given on a command line, checked before any work starts.

Example:
    >>> resolve_device("cpu")
    device(type='cpu')
    >>> resolve_device("tpu")
    Traceback (most recent call last):
    ...
    ValueError: --device: unknown device 'tpu'; use cpu, cuda, cuda:N or auto
"""
from __future__ import annotations

import re
from typing import Optional

import torch

_NAME = re.compile(r"^(cpu|auto|cuda(:\d+)?)$")


class DeviceUnavailableError(RuntimeError):
    """A valid device name whose hardware is not present (exit 1 on the command line)."""


def resolve_device(spec: Optional[str], arg: str = "--device") -> torch.device:
    """The torch device of ``spec`` ("cpu", "cuda", "cuda:N", "auto" or None = auto).

    Args:
        spec: the device name.
        arg: the argument name used in messages.

    Returns:
        A ``torch.device``; "auto" and None give cuda when available, else cpu.

    Raises:
        ValueError: an unknown device name.
        DeviceUnavailableError: cuda asked for without a usable GPU, or an index beyond
            the GPUs present.
    """
    if spec is None or spec == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    text = str(spec).strip().lower()
    if not _NAME.match(text):
        raise ValueError(f"{arg}: unknown device {spec!r}; use cpu, cuda, cuda:N or auto")
    if text.startswith("cuda"):
        if not torch.cuda.is_available():
            raise DeviceUnavailableError(f"{arg} {spec}: CUDA is not available on this machine "
                                         "(no GPU or a CPU-only torch); use --device cpu or auto")
        index = int(text.split(":")[1]) if ":" in text else 0
        if index >= torch.cuda.device_count():
            raise DeviceUnavailableError(f"{arg} {spec}: this machine has {torch.cuda.device_count()} GPU(s)")
    return torch.device(text)


__all__ = ["DeviceUnavailableError", "resolve_device"]
