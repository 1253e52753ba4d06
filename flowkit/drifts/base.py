"""Shared pieces of drift networks: time embedding and class conditioning with a null class."""

from __future__ import annotations

import math
from typing import Any, Optional, Union

import torch
from torch import nn

from flowkit.checks import check_times


class SinusoidalTimeEmbedding(nn.Module):
    """t in [0, 1] -> (B, dim) sinusoidal features (Transformer-style frequencies)."""

    def __init__(self, dim: int, max_period: float = 10_000.0) -> None:
        super().__init__()
        if dim < 2 or dim % 2:
            raise ValueError(f"time embedding dim must be an even integer >= 2, got {dim}")
        half = dim // 2
        freqs = torch.exp(-math.log(max_period) * torch.arange(half, dtype=torch.float32) / half)
        self.register_buffer("freqs", freqs, persistent=False)

    def forward(self, t: torch.Tensor) -> torch.Tensor:
        # scale t so that [0, 1] spans many periods of the fastest frequency
        args = (1000.0 * t.float())[:, None] * self.freqs[None]
        return torch.cat([torch.sin(args), torch.cos(args)], dim=-1).to(t.dtype)


NumClasses = Union[int, tuple[int, ...]]

_INT_DTYPES = (torch.int64, torch.int32, torch.int16, torch.int8, torch.uint8)


def normalize_num_classes(num_classes: Any, name: str = "num_classes") -> Optional[NumClasses]:
    """None, a positive int (one factor) or a tuple of positive ints (several factors).

    Args:
        num_classes: the value to check; a list becomes a tuple.
        name: the argument name used in error messages.

    Returns:
        ``None``, an ``int`` or a ``tuple`` of ints.

    Raises:
        ValueError: anything else (the message names ``name``).

    Example:
        >>> normalize_num_classes([10, 7])
        (10, 7)
    """
    if num_classes is None:
        return None
    if isinstance(num_classes, (list, tuple)):
        if not num_classes:
            raise ValueError(f"{name} must hold at least one factor, got {num_classes!r}")
        for k in num_classes:
            if isinstance(k, bool) or not isinstance(k, int) or k < 1:
                raise ValueError(f"{name} must be positive integers, got {num_classes!r}")
        return tuple(int(k) for k in num_classes)
    if isinstance(num_classes, bool) or not isinstance(num_classes, int) or num_classes < 1:
        raise ValueError(f"{name} must be a positive integer or a tuple of them, got {num_classes!r}")
    return int(num_classes)


def null_condition(num_classes: NumClasses, batch: int, device: Any = None) -> torch.Tensor:
    """The all-null condition for ``batch`` rows: (B,) for an int, (B, K) for K factors.

    Each factor's null index is its class count.

    Example:
        >>> null_condition((10, 7), 2).tolist()
        [[10, 7], [10, 7]]
    """
    if isinstance(num_classes, tuple):
        row = torch.tensor(num_classes, dtype=torch.long, device=device)
        return row.expand(batch, len(num_classes)).clone()
    return torch.full((batch,), int(num_classes), dtype=torch.long, device=device)


class ClassEmbedding(nn.Module):
    """Label embedding with an extra null class per factor for classifier-free guidance.

    ``num_classes`` an int: ``cond`` is (B,) with labels in [0, num_classes], where
    ``num_classes`` is the null class. A tuple ``(C_1, ..., C_K)``: ``cond`` is (B, K),
    column k in [0, C_k] with C_k its null index, and the factors' embeddings are summed,
    so each factor can be dropped on its own. ``cond=None`` means null for every factor.
    """

    def __init__(self, num_classes: NumClasses, dim: int) -> None:
        super().__init__()
        num_classes = normalize_num_classes(num_classes)
        if num_classes is None:
            raise ValueError("num_classes must be given for a class embedding")
        self.num_classes = num_classes
        if isinstance(num_classes, int):
            self.null_label: Any = num_classes
            self.table = nn.Embedding(num_classes + 1, dim)  # parameter name kept: old checkpoints load
        else:
            self.null_label = num_classes
            self.tables = nn.ModuleList(nn.Embedding(k + 1, dim) for k in num_classes)

    def forward(self, cond: Optional[torch.Tensor], batch: int, device: torch.device) -> torch.Tensor:
        if cond is None:
            cond = null_condition(self.num_classes, batch, device)
        multi = isinstance(self.num_classes, tuple)
        want = (batch, len(self.num_classes)) if multi else (batch,)
        if tuple(cond.shape) != want:
            raise ValueError(f"cond must have shape {want}, got {tuple(cond.shape)}")
        if cond.dtype not in _INT_DTYPES:
            raise ValueError(f"cond must hold integer class labels, got dtype {cond.dtype}")
        if not multi:
            if bool((cond < 0).any()) or bool((cond > self.null_label).any()):
                raise ValueError(f"cond labels must lie in [0, {self.num_classes}] ({self.num_classes} = null class)")
            return self.table(cond.long())
        top = torch.tensor(self.num_classes, device=cond.device)
        if bool((cond < 0).any()) or bool((cond > top).any()):
            raise ValueError(
                f"cond column k must lie in [0, num_classes[k]] (that index = null) with num_classes={self.num_classes}"
            )
        cond = cond.long()
        return sum(table(cond[:, k]) for k, table in enumerate(self.tables))


def check_drift_inputs(z: torch.Tensor, t: torch.Tensor, trailing_shape: tuple[int, ...]) -> None:
    """Validate ``model(z, t)`` inputs against the trailing shape a network was built for."""
    if tuple(z.shape[1:]) != tuple(trailing_shape):
        raise ValueError(f"z must have shape (B, {', '.join(map(str, trailing_shape))}), got {tuple(z.shape)}")
    check_times(t, z.shape[0])
