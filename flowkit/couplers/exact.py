"""``exact_ot``: exact squared-Euclidean assignment (uniform marginals, equal sizes).

With N points on each side and weights 1/N the optimal transport plan is a permutation
(Birkhoff), so the OT problem is a linear assignment problem, solved exactly by scipy's
Jonker-Volgenant-style ``linear_sum_assignment``.

Cost matrix. ``sum_i ||a_i - b_p(i)||^2`` differs from ``-2 sum_i a_i . b_p(i)`` only by
terms that do not depend on the permutation, so the solver gets ``-a' b'^T`` -- one
matmul -- where ``a' = a - mean(a)`` and ``b' = b - mean(b)``. Centring changes the
matrix only by row and column constants (same optimal permutation) but removes the
large common offset that would otherwise swamp float32 dot products: with data at
mean 1e3 a float32 ``a @ b.T`` loses every significant digit of the part that decides
the assignment (tests/core/test_couplers.py measures both).
"""
from __future__ import annotations

from typing import Literal, Optional

import numpy as np
import torch
from scipy.optimize import linear_sum_assignment

from flowkit.couplers._registry import register
from flowkit.couplers.base import Coupler

Precision = Literal["auto", "float32", "float64"]

# Up to this many dimensions exact_ot solves on squared distances, above it on the gain.
DISTANCE_FORM_MAX_DIM = 16
_PRECISIONS = ("auto", "float32", "float64")


def check_precision(precision: str) -> str:
    if precision not in _PRECISIONS:
        raise ValueError(f"precision must be one of {', '.join(_PRECISIONS)}, got {precision!r}")
    return precision


def compute_dtype(x: torch.Tensor, precision: str) -> torch.dtype:
    """The dtype the cost matmul runs in: float64 for float64 input or when asked, else float32."""
    if precision == "float64" or (precision == "auto" and x.dtype == torch.float64):
        return torch.float64
    return torch.float32


def centered_inner(a: torch.Tensor, b: torch.Tensor, precision: str = "auto") -> torch.Tensor:
    """``(a - mean a) @ (b - mean b)^T`` on the input device in the chosen precision.

    Maximising ``sum_i G[i, p(i)]`` over permutations ``p`` with this ``G`` is the same
    problem as minimising the squared-Euclidean pairing cost.
    """
    dtype = compute_dtype(a, precision)
    a = a.to(dtype)
    b = b.to(dtype)
    return (a - a.mean(0)) @ (b - b.mean(0)).T


def pairing_cost(a: torch.Tensor, b: torch.Tensor, perm: torch.Tensor) -> float:
    """``sum_i ||a_i - b_perm[i]||^2`` of (N, D) matrices, in float64, without cancellation."""
    diff = a.to(torch.float64) - b.to(torch.float64)[perm.to(a.device)]
    return float((diff * diff).sum())


def reduce_costs(cost: np.ndarray) -> np.ndarray:
    """Subtract each row's minimum, then each column's minimum, in place; returns ``cost``.

    Row and column constants do not change which permutation is optimal, so this is a free
    warm start for scipy's shortest-augmenting-path solver, which starts from zero duals:
    the reduced matrix has a zero in every row and column, and the solver's searches end
    sooner. Measured on one CPU thread (scipy 1.17, N = 1024, ms before -> after):
    D = 16 squared distances 100 -> 48, 2-D 8gaussians -> moons 347 -> 296,
    N(0, I) -> 8gaussians 511 -> 326; D = 64 / 960 gains 55 -> 38 / 45 -> 32
    (docs/performance.md). Reducing columns first is not better on every family.

    Example:
        >>> reduce_costs(np.array([[3.0, 1.0], [4.0, 6.0]])).tolist()
        [[2.0, 0.0], [0.0, 2.0]]
    """
    cost -= cost.min(1, keepdims=True)
    cost -= cost.min(0, keepdims=True)
    return cost


def solve_assignment(gain: torch.Tensor) -> torch.Tensor:
    """Permutation maximising ``sum_i gain[i, p(i)]`` (exact; scipy, float64 on the CPU).

    Example:
        >>> solve_assignment(torch.tensor([[1.0, 5.0], [2.0, 3.0]])).tolist()
        [1, 0]
    """
    # minimise the negated gain: scipy's maximize=True makes its own negated copy, and
    # the float64 copy made here is needed anyway (measured 39 vs 44 ms at N = 1024).
    # (The full distance matrix is 3x slower to solve than the centred gain: 135 ms.)
    g = reduce_costs(gain.detach().to(device="cpu", dtype=torch.float64).neg().numpy())
    rows, cols = linear_sum_assignment(g)
    # rows come back as 0..N-1 in order for a square matrix; scatter anyway to not rely on it
    perm = np.empty(g.shape[0], dtype=np.int64)
    perm[rows] = cols
    return torch.from_numpy(perm)


@register("exact_ot")
class ExactOT(Coupler):
    """Exact minibatch OT: the permutation minimising ``sum_i ||z0_i - z1_p(i)||^2``.

    Args:
        precision: dtype of the cost matmul. ``"auto"`` (default) uses float64 for
            float64 input and float32 otherwise (on centred data, so the relative
            error of the cost stays at float32 epsilon; the assignment solver always
            runs in float64). ``"float64"`` forces float64 (about 1.7x slower matmul
            at D = 7680 on CPU), ``"float32"`` forces float32.

    Example:
        >>> import torch, flowkit
        >>> c = flowkit.couplers.build("exact_ot")
        >>> z0 = torch.tensor([[0.0], [10.0]]); z1 = torch.tensor([[9.0], [1.0]])
        >>> c.pair(z0, z1)[1].flatten().tolist()
        [1.0, 9.0]
    """

    def __init__(self, precision: Precision = "auto") -> None:
        self.precision = check_precision(precision)

    def assign(self, z0: torch.Tensor, z1: torch.Tensor, generator: Optional[torch.Generator] = None) -> torch.Tensor:
        if z0.shape[1] == 1:
            # On a line the sorted pairing is optimal for the squared (any convex) cost:
            # O(N log N), exact, no matrix.
            dtype = compute_dtype(z0, self.precision)
            order0 = torch.argsort(z0[:, 0].to(dtype), stable=True)
            order1 = torch.argsort(z1[:, 0].to(dtype), stable=True)
            perm = torch.empty_like(order0)
            perm[order0] = order1
            return perm
        gain = centered_inner(z0, z1, self.precision)
        if z0.shape[1] > DISTANCE_FORM_MAX_DIM:
            return solve_assignment(gain)
        # Low dimension: hand the solver the (centred) squared distances instead. Same
        # optimal permutation (they differ from -2 * gain by row and column constants),
        # but scipy's solver finishes 3-4x sooner on them at D <= 8 and later at D >= 64
        # (CPU ms, N = 256 / 1024: D = 2: 2.6 / 91 vs 8.0 / 411 for the gain; D = 64:
        # 3.2 / 98 vs 2.0 / 54; docs/couplers.md).
        a = z0.to(gain.dtype) - z0.to(gain.dtype).mean(0)
        b = z1.to(gain.dtype) - z1.to(gain.dtype).mean(0)
        dist = (a * a).sum(1, keepdim=True) + (b * b).sum(1)[None] - 2.0 * gain
        return solve_assignment(dist.neg_())
