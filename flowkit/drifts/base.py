"""Shared pieces of drift networks: time embedding and class conditioning with a null class."""
from __future__ import annotations

import math
from typing import Optional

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


class ClassEmbedding(nn.Module):
    """Label embedding with an extra null class (index ``num_classes``) for guidance.

    ``cond=None`` or a label equal to ``null_label`` means unconditional.
    """

    def __init__(self, num_classes: int, dim: int) -> None:
        super().__init__()
        if num_classes < 1:
            raise ValueError(f"num_classes must be >= 1, got {num_classes}")
        self.num_classes = num_classes
        self.null_label = num_classes
        self.table = nn.Embedding(num_classes + 1, dim)

    def forward(self, cond: Optional[torch.Tensor], batch: int, device: torch.device) -> torch.Tensor:
        if cond is None:
            cond = torch.full((batch,), self.null_label, dtype=torch.long, device=device)
        if cond.shape != (batch,):
            raise ValueError(f"cond must have shape ({batch},), got {tuple(cond.shape)}")
        if cond.dtype not in (torch.int64, torch.int32, torch.int16, torch.int8, torch.uint8):
            raise ValueError(f"cond must hold integer class labels, got dtype {cond.dtype}")
        if bool((cond < 0).any()) or bool((cond > self.null_label).any()):
            raise ValueError(f"cond labels must lie in [0, {self.num_classes}] ({self.num_classes} = null class)")
        return self.table(cond.long())


def check_drift_inputs(z: torch.Tensor, t: torch.Tensor, trailing_shape: tuple[int, ...]) -> None:
    """Validate ``model(z, t)`` inputs against the trailing shape a network was built for."""
    if tuple(z.shape[1:]) != tuple(trailing_shape):
        raise ValueError(f"z must have shape (B, {', '.join(map(str, trailing_shape))}), got {tuple(z.shape)}")
    check_times(t, z.shape[0])
