"""Seeded 2-D toy distributions for :mod:`flowkit.bench.toy2d`.

Same shapes as torchcfm's toy data (8 Gaussians on a circle of radius 5 with variance
0.1 per axis; two moons with noise 0.2 scaled by 3 and shifted by -1), generated with a
``torch.Generator`` so that a seed fixes every draw.

Example:
    >>> import torch
    >>> g = torch.Generator().manual_seed(0)
    >>> sample_8gaussians(4, g).shape
    torch.Size([4, 2])
"""

from __future__ import annotations

import math
from typing import Callable, Optional

import torch

from flowkit.checks import check_positive_int

Sampler2D = Callable[[int, Optional[torch.Generator]], torch.Tensor]


def sample_normal(n: int, generator: Optional[torch.Generator] = None) -> torch.Tensor:
    """n draws of N(0, I_2)."""
    check_positive_int(n, "n")
    return torch.randn(n, 2, generator=generator)


def sample_8gaussians(
    n: int, generator: Optional[torch.Generator] = None, scale: float = 5.0, var: float = 0.1
) -> torch.Tensor:
    """n draws of an equal mixture of 8 Gaussians N(scale * (cos k pi/4, sin k pi/4), var I)."""
    check_positive_int(n, "n")
    angles = torch.arange(8, dtype=torch.float32) * (math.pi / 4)
    centers = scale * torch.stack([torch.cos(angles), torch.sin(angles)], dim=1)
    idx = torch.randint(0, 8, (n,), generator=generator)
    return centers[idx] + math.sqrt(var) * torch.randn(n, 2, generator=generator)


def sample_moons(n: int, generator: Optional[torch.Generator] = None, noise: float = 0.2) -> torch.Tensor:
    """n draws of the two-moons set (sklearn's construction), times 3 minus 1."""
    check_positive_int(n, "n")
    upper = torch.rand(n, generator=generator) < 0.5
    theta = math.pi * torch.rand(n, generator=generator)
    x = torch.where(upper, torch.cos(theta), 1.0 - torch.cos(theta))
    y = torch.where(upper, torch.sin(theta), 0.5 - torch.sin(theta))
    pts = torch.stack([x, y], dim=1) + noise * torch.randn(n, 2, generator=generator)
    return pts * 3.0 - 1.0


DISTRIBUTIONS: dict[str, Sampler2D] = {
    "normal": sample_normal,
    "8gaussians": sample_8gaussians,
    "moons": sample_moons,
}
