"""Frechet distance between Gaussian fits of two feature sets (FID).

FID = ||mu1 - mu2||^2 + Tr(S1) + Tr(S2) - 2 Tr((S1 S2)^(1/2)).

``(S1 S2)^(1/2)`` is not symmetric, and ``scipy.linalg.sqrtm`` of it returns complex
parts and loses accuracy when the covariances are rank deficient (N < D, or features that
saturate). We only need its trace, and S1 S2 is similar to the symmetric PSD matrix
``M = S1^(1/2) S2 S1^(1/2)``, so ``Tr((S1 S2)^(1/2)) = sum_i sqrt(lambda_i(M))``: two
symmetric eigen-decompositions in float64, eigenvalues clamped at 0 (round-off only).
"""

from __future__ import annotations

from typing import Any

import torch

from flowkit.metrics._common import features, same_dim


def feature_stats(x: Any, name: str = "x") -> tuple[torch.Tensor, torch.Tensor]:
    """Mean (D,) and unbiased covariance (D, D) of a (N, D) feature set, in float64.

    Args:
        x: (N, D) features, N >= 2.
        name: argument name used in error messages.

    Returns:
        (mu, sigma).

    Example:
        >>> mu, s = feature_stats(torch.randn(100, 3))
    """
    x = features(x, name)
    if x.shape[0] < 2:
        raise ValueError(f"{name} needs at least 2 rows to estimate a covariance, got {x.shape[0]}")
    mu = x.mean(0)
    xc = x - mu
    return mu, xc.T @ xc / (x.shape[0] - 1)


def _psd_sqrt(s: torch.Tensor) -> torch.Tensor:
    w, v = torch.linalg.eigh((s + s.T) / 2)
    return (v * w.clamp_min(0).sqrt()) @ v.T


def trace_sqrt_product(s1: torch.Tensor, s2: torch.Tensor) -> torch.Tensor:
    """Tr((S1 S2)^(1/2)) for symmetric PSD S1, S2 (float64 scalar tensor)."""
    r1 = _psd_sqrt(s1.to(torch.float64))
    m = r1 @ s2.to(torch.float64) @ r1
    return torch.linalg.eigvalsh((m + m.T) / 2).clamp_min(0).sqrt().sum()


def frechet_distance(mu1: Any, sigma1: Any, mu2: Any, sigma2: Any) -> float:
    """Frechet distance between N(mu1, sigma1) and N(mu2, sigma2).

    Args:
        mu1, mu2: (D,) means.
        sigma1, sigma2: (D, D) symmetric PSD covariances.

    Returns:
        The squared 2-Wasserstein distance (>= 0) as a float.

    Example:
        >>> frechet_distance(torch.zeros(2), torch.eye(2), torch.ones(2), torch.eye(2))
        2.0
    """
    tensors = {"mu1": mu1, "sigma1": sigma1, "mu2": mu2, "sigma2": sigma2}
    for name, t in tensors.items():
        if not isinstance(t, torch.Tensor) or not t.is_floating_point():
            raise ValueError(f"{name} must be a floating torch.Tensor")
        if not bool(torch.isfinite(t).all()):
            raise ValueError(f"{name} contains NaN or inf")
    d = mu1.shape[-1] if mu1.dim() == 1 else -1
    if mu1.dim() != 1 or mu2.shape != (d,) or sigma1.shape != (d, d) or sigma2.shape != (d, d):
        raise ValueError(
            f"expected mu1, mu2 of shape (D,) and sigma1, sigma2 of shape (D, D); got {tuple(mu1.shape)}, "
            f"{tuple(mu2.shape)}, {tuple(sigma1.shape)}, {tuple(sigma2.shape)}"
        )
    mu1, mu2, s1, s2 = (t.to(torch.float64) for t in (mu1, mu2, sigma1, sigma2))
    diff = mu1 - mu2
    value = diff @ diff + torch.trace(s1) + torch.trace(s2) - 2 * trace_sqrt_product(s1, s2)
    # round-off can make identical inputs come out at -1e-13
    return max(float(value), 0.0)


def fid(x: Any, y: Any) -> float:
    """FID between two (N, D) feature sets (Gaussian fits, unbiased covariances).

    Args:
        x: (N, D) features of one set (e.g. generated).
        y: (M, D) features of the other (e.g. real).

    Returns:
        Frechet distance between the two Gaussian fits.

    Example:
        >>> g = torch.Generator().manual_seed(0)
        >>> fid(torch.randn(500, 4, generator=g), torch.randn(500, 4, generator=g) + 1) > 3
        True
    """
    x = features(x, "x")
    y = features(y, "y")
    same_dim(x, y, "x", "y")
    mu1, s1 = feature_stats(x, "x")
    mu2, s2 = feature_stats(y, "y")
    return frechet_distance(mu1, s1, mu2, s2)
