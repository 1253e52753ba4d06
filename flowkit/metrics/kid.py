"""Kernel Inception Distance: unbiased MMD^2 with a cubic polynomial kernel.

k(a, b) = (a . b / d + 1)^3 (gamma = 1/d, coef0 = 1, as Binkowski et al. and
torch-fidelity). For each of ``num_subsets`` subsets, ``subset_size`` rows are drawn
WITHOUT replacement from each set (MoDi's sampler has the replacement flag inverted, so
its subsets repeat rows and bias the estimate), and

    MMD^2_u = sum_{i != j} k(x_i, x_j) / (m (m-1)) + sum_{i != j} k(y_i, y_j) / (m (m-1))
              - 2 sum_{i, j} k(x_i, y_j) / m^2.

All kernel values are computed once; a subset's sums are quadratic forms of its 0/1
indicator vector with the full kernel matrices, so the subsets cost one matrix product.
"""

from __future__ import annotations

from typing import Any, Optional

import torch

from flowkit.checks import check_positive_int
from flowkit.metrics._common import features, int_labels, make_generator, same_dim


def polynomial_kernel(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """(a b^T / d + 1)^3 for (N, d) and (M, d) -> (N, M)."""
    return (a @ b.T / a.shape[1] + 1.0) ** 3


def _indicators(n: int, m: int, s: int, g: torch.Generator) -> torch.Tensor:
    # s independent subsets of size m without replacement: the first m of a random permutation
    idx = torch.rand(s, n, generator=g).argsort(dim=1)[:, :m]
    ind = torch.zeros(s, n, dtype=torch.float64)
    return ind.scatter_(1, idx, 1.0)


def _offdiag_sum(k: torch.Tensor) -> torch.Tensor:
    return k.sum() - torch.diagonal(k).sum()


def stratified_mmd2(x: torch.Tensor, y: torch.Tensor, labels_x: torch.Tensor, labels_y: torch.Tensor) -> float:
    """Unbiased MMD^2 of two sets with the SAME class counts (fixed, not random).

    When both sets are drawn with fixed, equal class counts n_c (label-matched evaluation),
    a distinct pair i != j of one set is of the same class less often than a cross-set pair
    (sum n_c (n_c - 1) / (m (m - 1)) vs sum n_c^2 / m^2), so the usual estimator is biased
    DOWN by about (between-class spread) / m and comes out negative for matching sets.
    Here each within-set same-class block is reweighted by n_c / (n_c - 1), which makes the
    estimate unbiased for the mixtures sum_c (n_c / m) P_c and sum_c (n_c / m) Q_c.
    """
    m = x.shape[0]
    cx, cy = torch.bincount(labels_x), torch.bincount(labels_y)
    if cx.shape != cy.shape or not torch.equal(cx, cy):
        raise ValueError("labels_x and labels_y must have the same class counts for the stratified estimator")
    present = torch.nonzero(cx).flatten()
    if bool((cx[present] < 2).any()):
        raise ValueError("the stratified KID needs at least 2 samples of every class present")

    def within(z: torch.Tensor, lab: torch.Tensor) -> torch.Tensor:
        k = polynomial_kernel(z, z)
        total = _offdiag_sum(k)
        for c in present.tolist():
            rows = lab == c
            n_c = int(cx[c])
            total = total + _offdiag_sum(k[rows][:, rows]) / (n_c - 1)
        return total / (m * m)

    return float(within(x, labels_x) + within(y, labels_y) - 2 * polynomial_kernel(x, y).mean())


def kid(
    x: Any,
    y: Any,
    num_subsets: int = 100,
    subset_size: Optional[int] = None,
    generator: Optional[torch.Generator] = None,
    seed: Optional[int] = None,
    labels_x: Any = None,
    labels_y: Any = None,
) -> float:
    """KID between two feature sets: unbiased MMD^2 averaged over random subsets.

    Args:
        x: (N, D) features (e.g. generated).
        y: (M, D) features (e.g. real).
        num_subsets: number of subsets averaged.
        subset_size: rows per subset drawn from each set; default min(N, M, 1000). Larger
            than N or M is an error (subsets are drawn without replacement).
        generator / seed: randomness for the subsets (default seed 0).
        labels_x / labels_y: class labels of two label-matched sets (equal class counts):
            use :func:`stratified_mmd2` on the full sets instead of random subsets (the
            plain estimator is biased negative for such sets). Both or neither; requires
            subset_size to be the full (equal) set size.

    Returns:
        Mean unbiased MMD^2 (can be slightly negative when the sets match).

    Example:
        >>> g = torch.Generator().manual_seed(0)
        >>> abs(kid(torch.randn(400, 8, generator=g), torch.randn(400, 8, generator=g))) < 0.01
        True
    """
    x = features(x, "x")
    y = features(y, "y")
    same_dim(x, y, "x", "y")
    check_positive_int(num_subsets, "num_subsets")
    n, m_y = x.shape[0], y.shape[0]
    if subset_size is None:
        subset_size = min(n, m_y, 1000)
    check_positive_int(subset_size, "subset_size")
    if subset_size > min(n, m_y):
        raise ValueError(
            f"subset_size={subset_size} exceeds the smaller set ({n} rows in x, {m_y} in y); "
            "subsets are drawn without replacement"
        )
    m = subset_size
    if m < 2:
        raise ValueError("subset_size must be >= 2 for the unbiased estimator")
    if (labels_x is None) != (labels_y is None):
        raise ValueError("pass both labels_x and labels_y, or neither")
    if labels_x is not None:
        if not m == n == m_y:
            raise ValueError(f"the stratified KID uses the full sets: needs N == M == subset_size, got {n}, {m_y}, {m}")
        lx = int_labels(labels_x, n, "labels_x")
        ly = int_labels(labels_y, m_y, "labels_y")
        return stratified_mmd2(x, y, lx, ly)
    g = make_generator(generator, seed)
    if m == n == m_y:
        # every subset without replacement is the whole set: one evaluation is exact
        num_subsets = 1
    kxx, kyy, kxy = polynomial_kernel(x, x), polynomial_kernel(y, y), polynomial_kernel(x, y)
    sx = _indicators(n, m, num_subsets, g)
    sy = _indicators(m_y, m, num_subsets, g)
    # off-diagonal sums: s^T K s minus the selected diagonal entries
    xx = ((sx @ kxx) * sx).sum(1) - sx @ torch.diagonal(kxx)
    yy = ((sy @ kyy) * sy).sum(1) - sy @ torch.diagonal(kyy)
    xy = ((sx @ kxy) * sy).sum(1)
    mmd = xx / (m * (m - 1)) + yy / (m * (m - 1)) - 2 * xy / (m * m)
    return float(mmd.mean())
