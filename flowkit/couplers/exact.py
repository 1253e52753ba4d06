"""``exact_ot``: exact squared-Euclidean assignment (uniform marginals, equal sizes).

With N points on each side and weights 1/N the optimal transport plan is a permutation
(Birkhoff), so the OT problem is a linear assignment problem, solved exactly by scipy's
Jonker-Volgenant-style ``linear_sum_assignment``. Where numba works (a dependency; a
missing or broken one falls back to scipy with one warning line) a compiled auction
first finds near-optimal column prices and a compiled shortest-augmenting-path finish of
the same kind as scipy's completes the exact solve (:mod:`flowkit.couplers.auction`);
subtracting the prices changes the matrix by column and row constants only, and the
finish on it is 2-8x sooner than from zero duals.

Cost matrix. ``sum_i ||a_i - b_p(i)||^2`` differs from ``-2 sum_i a_i . b_p(i)`` only by
terms that do not depend on the permutation, so the solver gets ``-a' b'^T`` -- one
matmul -- where ``a' = a - mean(a)`` and ``b' = b - mean(b)``. Centring changes the
matrix only by row and column constants (same optimal permutation) but removes the
large common offset that would otherwise swamp float32 dot products: with data at
mean 1e3 a float32 ``a @ b.T`` loses every significant digit of the part that decides
the assignment (tests/core/couplers/test_couplers.py measures both). Above D = 64 a batch whose
mean is small against its rows' spread (noise, normalised latents: ``UNCENTRED_MEAN_SHARE``)
is paired uncentred, which saves the centring copy (a pass that writes both batches) and
keeps the rounding within 0.5% of the centred one's; the pairing is the same.

Warm start across batches (the scipy solver without the auction). Training batches are i.i.d. draws from the same two
distributions, so the Kantorovich potentials of one batch predict those of the next.
After its first solve at a batch shape, ``exact_ot`` keeps that batch's noise points and
their exact dual potentials (a *reference*); for each later batch it estimates the row
potentials by a c-transform against the reference, subtracts them (and then the column
minima) from the cost matrix and hands the solver that matrix. Row and column constants
never change which permutation is optimal, so the result is still the exact optimum; only
the solver's work shrinks (about 2x on clustered 2-D and real-motion batches, see
docs/performance.md). Where the estimate looks worse than the plain row-then-column
reduction (Gaussian 2-D batches), the plain reduction is used, and after a few such
batches the estimate is not computed any more for that shape.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, Optional

import numpy as np
import torch
from scipy.optimize import linear_sum_assignment

from flowkit.couplers import auction
from flowkit.couplers._registry import register
from flowkit.couplers.base import Coupler, Paired
from flowkit.couplers.beyond_batch import pair_global
from flowkit.couplers.ties import canonical_ties

Precision = Literal["auto", "float32", "float64"]
Solver = Literal["auto", "auction", "scipy"]

# Up to this many dimensions exact_ot solves on squared distances, above it on the gain.
DISTANCE_FORM_MAX_DIM = 16
# Warm start only from this batch size (below it a solve takes about a millisecond) and up
# to this dimension: at D = 960 it measured no faster (real-motion windows and pretrained
# latents, N = 256: 8.5 vs 6.8 ms, N = 1024: 175 vs 173 ms; the c-transform adds a matmul
# the width of the data), at D <= 64 about 2x faster on clustered batches.
WARM_START_MIN_SIZE = 128
WARM_START_MAX_DIM = 64
# Above WARM_START_MAX_DIM a batch whose mean holds at most this fraction of its rows'
# mean square is paired uncentred (ExactOT._centred); -1 centres every batch.
UNCENTRED_MEAN_SHARE = 0.01
# The warm start is taken when its reduced matrix has fewer than this fraction of the
# cold reduction's conflicts (rows whose cheapest column is another row's cheapest): a
# cheap predictor of the solver's work. Measured per batch (conflict ratio -> solve time
# ratio, warm / cold): N = 1024 clustered 2-D and pose windows 0.44-0.53 -> 0.30-0.49,
# Gaussian 0.90-1.30 -> 1.00-1.41; N = 256 8gaussians -> moons 0.66-0.96 -> 0.62-1.07,
# Gaussian D = 16 / 64 0.81-1.15 -> 1.10-1.65.
WARM_START_CONFLICT_RATIO = 0.8
# After this many batches in a row where the cold reduction looked better, stop estimating.
WARM_START_PATIENCE = 8
# References kept, one per (batch size, dimension): label groups of several sizes each get one.
WARM_START_SHAPES = 8
_PRECISIONS = ("auto", "float32", "float64")
_SOLVERS = ("auto", "auction", "scipy")
# From this batch size the auction's prices go first; below it the compiled finish alone is
# fastest (one thread, N = 8 - 48: 0.6-0.75 of scipy's time, 0.4-0.9 of auction + finish).
AUCTION_MIN_SIZE = 64


def check_precision(precision: str) -> str:
    if precision not in _PRECISIONS:
        raise ValueError(f"precision must be one of {', '.join(_PRECISIONS)}, got {precision!r}")
    return precision


def compute_dtype(x: torch.Tensor, precision: str) -> torch.dtype:
    """The dtype the cost matmul runs in: float64 for float64 input or when asked, else float32."""
    if precision == "float64" or (precision == "auto" and x.dtype == torch.float64):
        return torch.float64
    return torch.float32


def centred(
    a: torch.Tensor,
    b: torch.Tensor,
    precision: str = "auto",
    out: Optional[tuple[torch.Tensor, torch.Tensor]] = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """``a - mean a`` and ``b - mean b`` in the dtype :func:`compute_dtype` picks.

    ``out``: two tensors of those shapes and that dtype to write into (no gradient).
    """
    dtype = compute_dtype(a, precision)
    a = a.to(dtype)
    b = b.to(dtype)
    if out is None:
        return a - a.mean(0), b - b.mean(0)
    with torch.no_grad():
        return torch.sub(a, a.mean(0), out=out[0]), torch.sub(b, b.mean(0), out=out[1])


def _mean_is_small(x: torch.Tensor, mean: torch.Tensor) -> bool:
    """Whether ``|mean|^2 <= UNCENTRED_MEAN_SHARE`` x the rows' mean square (from <= 64 rows).

    Uncentred, the float32 rounding error of ``x_i . y_j`` scales with ``|x_i| |y_j|``
    instead of the centred norms: at this share at most 0.5% more. The rows' mean square
    comes from the first 64 rows (at this D their estimate is within a few percent).
    """
    head = x[:64].detach()
    mean_square = float(torch.linalg.vector_norm(head)) ** 2 / head.shape[0]
    return float(mean.square().sum()) <= UNCENTRED_MEAN_SHARE * mean_square


def centered_inner(a: torch.Tensor, b: torch.Tensor, precision: str = "auto") -> torch.Tensor:
    """``(a - mean a) @ (b - mean b)^T`` on the input device in the chosen precision.

    Maximising ``sum_i G[i, p(i)]`` over permutations ``p`` with this ``G`` is the same
    problem as minimising the squared-Euclidean pairing cost.
    """
    a, b = centred(a, b, precision)
    return a @ b.T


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
    return reduce_lines(cost)[0]


def reduce_lines(cost: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`reduce_costs` that also returns what it subtracted: ``(cost, rows, cols)``.

    Afterwards ``cost_before[i, j] == cost[i, j] + rows[i] + cols[j]``.

    Example:
        >>> c, r, k = reduce_lines(np.array([[3.0, 1.0], [4.0, 6.0]]))
        >>> r.tolist(), k.tolist()
        ([1.0, 4.0], [0.0, 0.0])
    """
    rows = cost.min(1)
    cost -= rows[:, None]
    cols = cost.min(0)
    cost -= cols[None, :]
    return cost, rows, cols


def conflicts(reduced: np.ndarray) -> int:
    """Rows whose cheapest column is also the cheapest of an earlier row.

    Zero means the row minima already form the optimal assignment; the more conflicts,
    the more augmenting paths the solver has to search.

    Example:
        >>> conflicts(np.array([[0.0, 1.0], [0.0, 2.0]]))
        1
    """
    return reduced.shape[0] - np.unique(reduced.argmin(1)).size


def assignment_duals(cost: np.ndarray, perm: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Dual potentials of an optimal assignment: ``u[i] + v[j] <= cost[i, j]``, with
    equality on every pair ``(i, perm[i])``.

    Complementary slackness turns the search into shortest paths: ``v[j] <= v[perm[i]] +
    cost[i, j] - cost[i, perm[i]]`` for all ``i, j``, and ``u[i] = cost[i, perm[i]] -
    v[perm[i]]``. Bellman-Ford relaxations over the whole matrix (one vectorised pass
    each, at most N passes, each O(N^2)) find the largest ``v <= 0`` that satisfies them.

    Args:
        cost: (N, N) float64 cost matrix.
        perm: (N,) integer array, an optimal assignment of ``cost`` (row i to column perm[i]).

    Returns:
        ``(u, v)``, float64 arrays of length N; ``u.sum() + v.sum()`` equals the optimal cost
        (strong duality) up to rounding.

    Raises:
        ValueError: ``perm`` is not an optimal assignment (a negative cycle remains).

    Example:
        >>> u, v = assignment_duals(np.array([[1.0, 5.0], [2.0, 3.0]]), np.array([0, 1]))
        >>> u.tolist(), v.tolist(), float(u.sum() + v.sum())
        ([2.0, 3.0], [-1.0, 0.0], 4.0)
    """
    n = cost.shape[0]
    tight = cost[np.arange(n), perm]
    step = cost - tight[:, None]  # the edge perm[i] -> j of the residual graph
    # rounding can leave cycles of a few ulps of the costs' size that would never settle
    tol = 1e-12 * max(1.0, float(np.abs(cost).max()))
    v = np.zeros(n)
    for _ in range(n + 1):
        relaxed = np.minimum(v, (step + v[perm][:, None]).min(0))
        settled = float((v - relaxed).max()) <= tol
        v = relaxed
        if settled:
            return tight - v[perm], v
    raise ValueError("perm is not an optimal assignment of cost: a negative cycle remains after N relaxations")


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
    return torch.from_numpy(_solve_reduced(g))


def _solve_reduced(cost: np.ndarray) -> np.ndarray:
    rows, cols = linear_sum_assignment(cost)
    # rows come back as 0..N-1 in order for a square matrix; scatter anyway to not rely on it
    perm = np.empty(cost.shape[0], dtype=np.int64)
    perm[rows] = cols
    return perm


def _shape_key(a: torch.Tensor) -> tuple:
    return (*a.shape, a.dtype, str(a.device))


@dataclass
class _Reference:
    """Noise points of an earlier batch (centred) and their exact column potentials for the
    cost ``-<x, y>`` (the gain's negation), plus how often in a row the cold start won."""

    points: torch.Tensor
    potentials: torch.Tensor
    cold_wins: int = 0


@register("exact_ot")
class ExactOT(Coupler):
    """Exact minibatch OT: the permutation minimising ``sum_i ||z0_i - z1_p(i)||^2``.

    Args:
        precision: dtype of the cost matmul. ``"auto"`` (default) uses float64 for
            float64 input and float32 otherwise (on centred data, so the relative
            error of the cost stays at float32 epsilon; the assignment solver always
            runs in float64). ``"float64"`` forces float64 (about 1.7x slower matmul
            at D = 7680 on CPU), ``"float32"`` forces float32.
        solver: how the exact assignment is found. ``"auction"``: column prices from a
            compiled auction (:mod:`flowkit.couplers.auction`, needs a working numba)
            are subtracted first, then a compiled shortest-augmenting-path finish
            solves exactly; 1.2-3.8x faster than scipy alone on clustered and real-data
            batches (docs/performance.md).
            Below N = 64 the finish runs alone (the auction gains nothing there).
            ``"scipy"``: scipy alone, with the cross-batch ``warm_start``. ``"auto"``
            (default): the compiled solver where numba works, else scipy (one warning
            line says why; ``flowkit info`` names the active solver).
        warm_start: with the scipy solver, start from dual potentials estimated from an
            earlier batch of the same shape (module docstring). The pairing stays exactly
            optimal; it can differ from the cold start's only where two pairings have
            the same cost to rounding (not seen on continuous data: docs/performance.md).
            ``False`` makes every call independent of earlier ones (the auction keeps no
            state either way).
        global_batch: under torch.distributed, pair each rank's batch over every rank's
            batches at once (gathered, one solve on rank 0, the permutation broadcast:
            :func:`flowkit.couplers.beyond_batch.pair_global`); a no-op in one process.

    Example:
        >>> import torch, flowkit
        >>> c = flowkit.couplers.build("exact_ot")
        >>> z0 = torch.tensor([[0.0], [10.0]]); z1 = torch.tensor([[9.0], [1.0]])
        >>> c.pair(z0, z1)[1].flatten().tolist()
        [1.0, 9.0]
    """

    def __init__(
        self,
        precision: Precision = "auto",
        warm_start: bool = True,
        solver: Solver = "auto",
        global_batch: bool = False,
    ) -> None:
        self.precision = check_precision(precision)
        for name, flag in (("warm_start", warm_start), ("global_batch", global_batch)):
            if not isinstance(flag, bool):
                raise ValueError(f"{name} must be True or False, got {flag!r}")
        self.global_batch = global_batch
        if solver not in _SOLVERS:
            raise ValueError(f"solver must be one of {', '.join(_SOLVERS)}, got {solver!r}")
        if solver == "auction" and not auction.available():
            raise ValueError(
                f"solver='auction' needs a working numba, but {auction.status()[1]} (valid without it: auto, scipy)"
            )
        self.solver = solver
        self.warm_start = warm_start
        self._references: dict[tuple, _Reference] = {}
        self._workspace: Optional[tuple[tuple, torch.Tensor, torch.Tensor]] = None
        self._costs: Optional[tuple[tuple, torch.Tensor, torch.Tensor]] = None

    def pair(self, z0: torch.Tensor, z1: torch.Tensor, y0: Optional[torch.Tensor] = None, generator=None) -> Paired:
        """As :meth:`Coupler.pair`; with ``global_batch``, over every rank's batch at once."""
        if self.global_batch:
            return pair_global(self, z0, z1, y0, generator)
        return super().pair(z0, z1, y0=y0, generator=generator)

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
        a, b = self._centred(z0, z1)
        perm = self._solve(self._cost_matrix(a, b), a, b)
        return torch.from_numpy(canonical_ties(perm, z0, z1))

    def _centred(self, z0: torch.Tensor, z1: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """:func:`centred` into buffers kept from the previous call of the same shape.

        Fresh buffers of a wide batch cost more than the centring itself: the allocator
        maps new pages for them on every call and the kernel faults each one in (B = 256,
        D = 7680: 15.8 ms per call fresh, 2.6 ms into kept buffers; B = 1024: 60 vs 13 ms).
        """
        dtype = compute_dtype(z0, self.precision)
        means = None
        if z0.shape[1] > WARM_START_MAX_DIM and z0.dtype == dtype and z1.dtype == dtype:
            # Centring changes the gain by row and column constants only (the same optimum);
            # it is kept for the float32 rounding, which it improves only where a mean is not
            # small against the rows' spread. Noise and normalised latents skip its copy:
            # B = 256 / 1024, D = 7680, 3.3 / 12.1 ms for both sides against 1.1 / 4.8 for the
            # means alone (matmul 14.6 / 184; CPU ms, loaded machine).
            means = (z0.detach().mean(0), z1.detach().mean(0))
            if all(_mean_is_small(z, m) for z, m in zip((z0, z1), means)):
                return z0.detach(), z1.detach()
        key = (tuple(z0.shape), tuple(z1.shape), dtype, z0.device)
        if self._workspace is None or self._workspace[0] != key:
            self._workspace = (
                key,
                torch.empty(z0.shape, dtype=dtype, device=z0.device),
                torch.empty(z1.shape, dtype=dtype, device=z0.device),
            )
        if means is None:
            return centred(z0.detach(), z1.detach(), self.precision, out=self._workspace[1:])
        with torch.no_grad():
            a, b = self._workspace[1:]
            return torch.sub(z0, means[0], out=a), torch.sub(z1, means[1], out=b)

    def _cost_matrix(self, a: torch.Tensor, b: torch.Tensor) -> np.ndarray:
        """The solver's float64 (N, N) cost matrix of centred ``a``, ``b``, in a kept buffer.

        High dimension: the negated gain ``-a b^T``. Low dimension: the (centred) squared
        distances instead; same optimal permutation (they differ from -2 * gain by row and
        column constants), but scipy's solver finishes 3-4x sooner on them at D <= 8 and
        later at D >= 64 (CPU ms, N = 256 / 1024: D = 2: 2.6 / 91 vs 8.0 / 411 for the
        gain; D = 64: 3.2 / 98 vs 2.0 / 54; docs/couplers.md). Built in place in buffers
        kept from the previous call of the same size, like the centring: fresh (N, N)
        matrices page-fault on every call (docs/performance.md). The solver may overwrite it.
        """
        n, d = a.shape
        key = (n, a.dtype, a.device)
        if self._costs is None or self._costs[0] != key:
            gain = torch.empty((n, n), dtype=a.dtype, device=a.device)
            host = (
                gain
                if gain.dtype == torch.float64 and gain.device.type == "cpu"
                else torch.empty((n, n), dtype=torch.float64)
            )
            self._costs = (key, gain, host)
        _, gain, host = self._costs
        with torch.no_grad():
            torch.mm(a, b.T, out=gain)
            if d > DISTANCE_FORM_MAX_DIM:
                gain.neg_()
            else:
                gain.mul_(-2.0).add_((a * a).sum(1, keepdim=True)).add_((b * b).sum(1)[None])
            if host is not gain:
                host.copy_(gain)
        return host.numpy()

    def _solve(self, cost: np.ndarray, a: torch.Tensor, b: torch.Tensor) -> np.ndarray:
        n, d = a.shape
        if self.solver == "auction" or (self.solver == "auto" and auction.available()):
            return auction.solve(cost, bid_budget=auction.BID_BUDGET if n >= AUCTION_MIN_SIZE else 0)
        if not (self.warm_start and n >= WARM_START_MIN_SIZE and d <= WARM_START_MAX_DIM):
            return _solve_reduced(reduce_costs(cost))
        ref = self._references.get(_shape_key(a))
        if ref is None:
            return self._solve_and_keep(cost, a, b)
        if ref.cold_wins >= WARM_START_PATIENCE:
            return _solve_reduced(reduce_costs(cost))
        warm = cost - self._row_potentials(ref, a)[:, None]
        # columns first: a row reduction now would replace the estimate by the row minima
        warm = reduce_costs(np.subtract(warm, warm.min(0, keepdims=True), out=warm))
        cold = reduce_costs(cost)
        if conflicts(warm) < WARM_START_CONFLICT_RATIO * conflicts(cold):
            ref.cold_wins = 0
            return _solve_reduced(warm)
        ref.cold_wins += 1
        return _solve_reduced(cold)

    def _row_potentials(self, ref: _Reference, a: torch.Tensor) -> np.ndarray:
        """Row potentials of this batch's solver matrix, by a c-transform against ``ref``."""
        # u(x) = min_j -<x, y_j> - v_j, the c-transform for the cost -<x, y>
        u = (a @ ref.points.T).neg_().sub_(ref.potentials.to(a.dtype)[None]).amin(1)
        u = u.detach().to(device="cpu", dtype=torch.float64).numpy()
        if a.shape[1] > DISTANCE_FORM_MAX_DIM:
            return u
        # the distance form is 2 * (-<a, b>) + |a|^2 + |b|^2: its potentials scale and shift alike
        return 2.0 * u + (a * a).sum(1).detach().to(device="cpu", dtype=torch.float64).numpy()

    def _solve_and_keep(self, cost: np.ndarray, a: torch.Tensor, b: torch.Tensor) -> np.ndarray:
        """Cold solve, then keep this batch's noise side and its exact potentials as the reference."""
        reduced, _, cols = reduce_lines(cost)
        perm = _solve_reduced(reduced)
        try:
            _, v = assignment_duals(reduced, perm)
            usable = True
        except ValueError:  # rounding beyond the tolerance: keep the shape on the cold start
            v, usable = np.zeros(len(perm)), False
        # reduced potentials plus the subtracted column minima: potentials of ``cost``
        v = torch.from_numpy(v + cols)
        if a.shape[1] <= DISTANCE_FORM_MAX_DIM:
            v = (v - (b * b).sum(1).detach().to(device="cpu", dtype=torch.float64)) / 2.0
        if len(self._references) >= WARM_START_SHAPES:
            self._references.pop(next(iter(self._references)))
        # a copy: ``b`` is the workspace the next call centres into
        ref = _Reference(b.clone(), v.to(b.device), cold_wins=0 if usable else WARM_START_PATIENCE)
        self._references[_shape_key(a)] = ref
        return perm
