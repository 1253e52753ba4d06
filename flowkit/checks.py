"""Argument checks shared by every component: each raises ``ValueError`` naming the argument.

Silent broadcasting or NaN propagation in a generative model shows up hours later as a
bad FID; these checks make it fail at the call that received the bad tensor.
"""

from __future__ import annotations

from typing import Any

import torch


def check_tensor(x: Any, name: str, *, min_dim: int = 1, finite: bool = True) -> torch.Tensor:
    """Require a floating tensor with at least ``min_dim`` dims and (by default) finite values."""
    if not isinstance(x, torch.Tensor):
        raise ValueError(f"{name} must be a torch.Tensor, got {type(x).__name__}")
    if x.dim() < min_dim:
        raise ValueError(f"{name} must have at least {min_dim} dim(s) (batch first), got shape {tuple(x.shape)}")
    if not x.is_floating_point():
        raise ValueError(f"{name} must be a floating-point tensor, got dtype {x.dtype}")
    if x.shape[0] == 0:
        raise ValueError(f"{name} is an empty batch (shape {tuple(x.shape)})")
    # aminmax propagates NaN and inf and is ~10x cheaper than isfinite().all() on big
    # batches; count the bad values only when there are some.
    if finite and not _all_finite(x):
        bad = int((~torch.isfinite(x)).sum())
        raise ValueError(f"{name} contains {bad} NaN or inf value(s)")
    return x


def _all_finite(x: torch.Tensor) -> bool:
    if x.numel() == 0:
        return True
    lo, hi = torch.aminmax(x.detach())
    return bool(torch.isfinite(lo)) and bool(torch.isfinite(hi))


def check_same_batch(a: torch.Tensor, b: Any, name_a: str, name_b: str) -> None:
    """Require ``b`` (tensor or sequence) to have as many rows as ``a``."""
    n_b = b.shape[0] if isinstance(b, torch.Tensor) else len(b)
    if a.shape[0] != n_b:
        raise ValueError(f"{name_a} has batch size {a.shape[0]} but {name_b} has {n_b}")


def check_same_shape(a: torch.Tensor, b: torch.Tensor, name_a: str, name_b: str) -> None:
    if a.shape != b.shape:
        raise ValueError(f"{name_a} has shape {tuple(a.shape)} but {name_b} has {tuple(b.shape)}")


def check_positive_int(value: Any, name: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise ValueError(f"{name} must be a positive integer, got {value!r}")
    return value


def check_nonnegative(value: Any, name: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not value >= 0 or value == float("inf"):
        raise ValueError(f"{name} must be a finite number >= 0, got {value!r}")
    return float(value)


def check_positive(value: Any, name: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not value > 0 or value == float("inf"):
        raise ValueError(f"{name} must be a finite number > 0, got {value!r}")
    return float(value)


def check_times(t: Any, batch: int, name: str = "t") -> torch.Tensor:
    """Require per-sample times: a tensor of shape (batch,) with values in [0, 1]."""
    if not isinstance(t, torch.Tensor):
        raise ValueError(f"{name} must be a tensor of shape ({batch},), got {type(t).__name__}")
    if t.shape != (batch,):
        raise ValueError(f"{name} must have shape ({batch},) (one time per sample), got {tuple(t.shape)}")
    if not bool(torch.isfinite(t).all()) or bool((t < 0).any()) or bool((t > 1).any()):
        raise ValueError(f"{name} must lie in [0, 1]")
    return t
