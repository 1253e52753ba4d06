"""Input checks shared by the metric functions (each error names the argument)."""

from __future__ import annotations

from typing import Any, Optional

import torch

from flowkit.checks import check_tensor


def features(x: Any, name: str) -> torch.Tensor:
    """Require a finite floating (N, D) feature matrix; return it as float64.

    Metrics work in float64: covariance traces and kernel sums of 1,000 x 1,000 sets lose
    several digits in float32, and the sets are small enough that the cost is negligible.
    """
    x = check_tensor(x, name, min_dim=2)
    if x.dim() != 2:
        raise ValueError(f"{name} must be a (N, D) feature matrix, got shape {tuple(x.shape)}")
    return x.detach().to(torch.float64)


def same_dim(a: torch.Tensor, b: torch.Tensor, name_a: str, name_b: str) -> None:
    if a.shape[1] != b.shape[1]:
        raise ValueError(f"{name_a} has feature dimension {a.shape[1]} but {name_b} has {b.shape[1]}")


def int_labels(labels: Any, n: int, name: str = "labels") -> torch.Tensor:
    """Require integer labels of shape (n,) with values >= 0."""
    if not isinstance(labels, torch.Tensor):
        raise ValueError(f"{name} must be a torch.Tensor of integer class indices, got {type(labels).__name__}")
    if labels.dtype.is_floating_point or labels.dtype == torch.bool or labels.is_complex():
        raise ValueError(f"{name} must hold integer class indices, got dtype {labels.dtype}")
    if labels.shape != (n,):
        raise ValueError(f"{name} must have shape ({n},), got {tuple(labels.shape)}")
    if n and int(labels.min()) < 0:
        raise ValueError(f"{name} contains negative class index {int(labels.min())}")
    return labels.long()


def make_generator(generator: Optional[torch.Generator], seed: Optional[int]) -> torch.Generator:
    """The generator to draw from: the given one, else a fresh one seeded with ``seed`` (default 0)."""
    if generator is not None and seed is not None:
        raise ValueError("pass either generator or seed, not both")
    if generator is not None:
        if not isinstance(generator, torch.Generator):
            raise ValueError(f"generator must be a torch.Generator, got {type(generator).__name__}")
        return generator
    g = torch.Generator()
    g.manual_seed(0 if seed is None else int(seed))
    return g
