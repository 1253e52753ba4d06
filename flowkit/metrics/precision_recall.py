"""Improved precision and recall (Kynkaanniemi et al., 2019) with k-NN manifolds.

The manifold of a set is the union of balls around its points, each with the radius of
the distance to that point's k-th nearest neighbour in the same set (k = 3; the point
itself excluded). Precision: fraction of generated points inside the real manifold.
Recall: fraction of real points inside the generated manifold.

Vectorised: squared distances come from one matrix product per chunk of query rows
(float64, so a point's distance to an identical copy is exactly ~0), never a Python loop
over pairs (MDM's double loop is why it skips these metrics by default).
"""

from __future__ import annotations

from typing import Any

import torch

from flowkit.checks import check_positive_int
from flowkit.metrics._common import features, same_dim


def _sq_dists(a: torch.Tensor, b: torch.Tensor, b_sq: torch.Tensor) -> torch.Tensor:
    return ((a * a).sum(1, keepdim=True) + b_sq[None, :] - 2 * a @ b.T).clamp_min_(0)


def knn_radii(x: torch.Tensor, k: int = 3, chunk: int = 1024) -> torch.Tensor:
    """Squared distance from each row of ``x`` (N, D) to its k-th nearest other row -> (N,)."""
    x = features(x, "x")
    check_positive_int(k, "k")
    if x.shape[0] <= k:
        raise ValueError(f"a k-NN manifold with k={k} needs more than {k} points, got {x.shape[0]}")
    sq = (x * x).sum(1)
    out = torch.empty(x.shape[0], dtype=torch.float64)
    for start in range(0, x.shape[0], chunk):
        d = _sq_dists(x[start : start + chunk], x, sq)
        # k+1 smallest includes the point itself at distance 0
        out[start : start + chunk] = d.topk(k + 1, dim=1, largest=False).values[:, k]
    return out


def _both_coverages(
    fake: torch.Tensor, real: torch.Tensor, r_fake: torch.Tensor, r_real: torch.Tensor, chunk: int
) -> tuple[float, float]:
    """One pass over the fake-real distances gives both directions."""
    sq = (real * real).sum(1)
    fake_inside = 0
    real_covered = torch.zeros(real.shape[0], dtype=torch.bool)
    for start in range(0, fake.shape[0], chunk):
        d = _sq_dists(fake[start : start + chunk], real, sq)
        fake_inside += int((d <= r_real[None, :]).any(1).sum())
        real_covered |= (d <= r_fake[start : start + chunk, None]).any(0)
    return fake_inside / fake.shape[0], float(real_covered.double().mean())


def precision_recall(real: Any, fake: Any, k: int = 3, chunk: int = 1024) -> tuple[float, float]:
    """Improved precision and recall of ``fake`` against ``real``.

    Args:
        real: (N, D) real features.
        fake: (M, D) generated features.
        k: neighbour rank that sets each ball's radius (paper: 3).
        chunk: query rows per distance block (memory ~ chunk * max(N, M) * 8 bytes).

    Returns:
        (precision, recall), each in [0, 1].

    Example:
        >>> x = torch.randn(100, 5)
        >>> precision_recall(x, x)
        (1.0, 1.0)
    """
    real = features(real, "real")
    fake = features(fake, "fake")
    same_dim(real, fake, "real", "fake")
    check_positive_int(chunk, "chunk")
    r_real = knn_radii(real, k, chunk)
    r_fake = knn_radii(fake, k, chunk)
    return _both_coverages(fake, real, r_fake, r_real, chunk)
