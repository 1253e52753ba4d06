"""``exact_ot``'s compiled assignment solver: auction prices, then an exact shortest-path finish.

Why it exists: a shortest-augmenting-path solver (scipy's, or the finish here) that starts
from zero duals spends most of its time on clustered or low-dimensional batches
discovering them (8gaussians -> moons, N = 1024: 300-420 ms cold in scipy, 6 ms when
handed the exact duals; docs/performance.md). Bertsekas' forward auction with epsilon
scaling finds epsilon-optimal column prices in a few dozen bids per row. :func:`solve`
subtracts them (row and column constants: the optimal permutation does not change) and
finishes with augmenting paths, so the result is the exact optimum whatever the auction
did; a bid budget bounds the auction's time on inputs where bidding stalls (ties), and
then the prices reached so far are handed on as they are.

The finish is the Jonker-Volgenant / Crouse shortest-augmenting-path method that scipy's
``linear_sum_assignment`` implements, with two changes that matter after the auction:
it starts from the greedy matching of the reduced matrix's zeros (most rows, so only the
conflicting ones need a path search), and it resets only its O(N) work arrays per search.
Measured on the matrices the auction leaves (one thread, N = 256 / 512 / 1024): 0.54-0.63
/ 0.60-0.62 / 0.78-0.81 of scipy's time on 2-D batches and 0.35-0.46 at D = 64 / 960, the
same permutations (docs/performance.md).

The loops are compiled with numba (a dependency of flowkit). Before the first solve,
:func:`status` imports numba and compiles and runs every kernel on a 3 x 3 problem; where
that fails (numba missing, or installed but broken: an import error, an LLVM or typing
error at compile time) ``available()`` is False, one warning line says why on stderr,
and ``exact_ot`` uses scipy alone. The kernels are cached on disk (a few seconds once).

Example:
    >>> import numpy as np
    >>> from flowkit.couplers import auction
    >>> from flowkit.couplers.exact import reduce_costs
    >>> cost = np.array([[4.0, 1.0, 3.0], [2.0, 0.0, 5.0], [3.0, 2.0, 2.0]])
    >>> prices = auction.column_prices(cost) if auction.available() else np.zeros(3)
    >>> reduced = reduce_costs(cost + prices[None, :])   # what exact_ot hands scipy
    >>> bool((reduced >= 0).all()), reduced.shape
    (True, (3, 3))
"""

from __future__ import annotations

import sys
from typing import Any, Callable, Optional

import numpy as np

# First and last epsilon as fractions of the largest reduced cost, and the factor between
# phases. Measured with this module's finish (one thread, N = 256 / 512 / 1024; Gaussian
# D = 2 / 16 / 64 / 960, 8gaussians -> moons, N(0, I) -> 8gaussians; auction + finish,
# six settings interleaved, two seeds; docs/performance.md): 1/20 -> 3/10^4 by 6 (four
# phases) took 0.87-0.90 of the time of 1/10 -> 1/10^4 by 5 (six phases, the best setting
# with scipy's finish, which made a finer end pay) as a geometric mean over the 18 cells.
EPS_START = 5e-2
EPS_END = 3e-4
EPS_FACTOR = 6.0
# Bids per row over all phases before the auction stops (measured 12-47 on continuous
# batches): a cap on its time where ties make bidding crawl, never on its correctness.
BID_BUDGET = 200

_kernels: dict[str, Callable[..., Any]] = {}
# (usable, why): set by the first status() call of the process
_status: Optional[tuple[bool, str]] = None


def status() -> tuple[bool, str]:
    """``(usable, why)``: whether the compiled solver runs here, and a one-line reason.

    The first call imports numba, compiles every kernel and runs each on a 3 x 3 problem
    (a cached compile takes well under a second; the first ever a few seconds). Any
    exception on the way (numba missing, a broken install that fails on import, a compiler
    that fails on the kernels) makes the compiled solver unusable for this process: one
    warning line on stderr names the error, and ``exact_ot`` falls back to scipy alone.

    Example:
        >>> usable, why = status()
        >>> isinstance(usable, bool) and why != ""
        True
    """
    global _status
    if _status is None:
        try:
            _status = (True, _probe())
        except Exception as exc:  # any failure of import or compile: scipy alone, said once
            _kernels.clear()
            name = type(exc).__name__
            first = str(exc).strip().splitlines()[0] if str(exc).strip() else ""
            _status = (False, f"numba unusable ({name}{': ' + first if first else ''})")
            print(
                f"flowkit: warning: {_status[1]}; exact_ot falls back to scipy's solver (slower)",
                file=sys.stderr,
                flush=True,
            )
    return _status


def available() -> bool:
    """True when the compiled solver works in this process (see :func:`status`)."""
    return status()[0]


def describe() -> str:
    """One line naming exact_ot's active assignment solver, for ``flowkit info``.

    Example:
        >>> describe().startswith(("compiled auction", "scipy"))
        True
    """
    usable, why = status()
    if usable:
        return f"compiled auction + shortest-augmenting-path finish ({why})"
    return f"scipy linear_sum_assignment ({why})"


def _probe() -> str:
    """Compile the kernels and run each once on a small problem; returns numba's version."""
    import numba

    kernels = {
        "auction": numba.njit(cache=True, nogil=True)(_auction),
        "reduce": numba.njit(cache=True, nogil=True)(_reduce),
        "finish": numba.njit(cache=True, nogil=True)(_finish),
    }
    cost = np.array([[4.0, 1.0, 3.0], [2.0, 0.0, 5.0], [3.0, 2.0, 2.0]])
    span = kernels["reduce"](cost, np.zeros(3))
    kernels["auction"](cost, EPS_START * span, EPS_END * span, EPS_FACTOR, 3 * BID_BUDGET)
    perm, feasible = kernels["finish"](cost)
    if not feasible or sorted(perm.tolist()) != [0, 1, 2]:
        raise RuntimeError(f"the compiled finish returned {perm.tolist()} on a 3 x 3 test problem")
    _kernels.update(kernels)
    return f"numba {numba.__version__}"


def _compile(name: str = "auction") -> Callable[..., Any]:
    if not available():
        raise ImportError(f"the compiled solver is unusable here: {status()[1]}")
    return _kernels[name]


def _reduce(cost, price):  # pragma: no cover - runs compiled
    """``cost + price[None]`` reduced by rows, then by columns, in place; returns its maximum.

    numpy's ``reduce_costs`` makes four passes over the matrix (two minima, two
    subtractions); here the row minimum and subtraction share a cached row and the column
    minima are taken in the same pass, so the matrix is read three times.
    """
    n, m = cost.shape
    col = np.full(m, np.inf)
    for i in range(n):
        low = np.inf
        for j in range(m):
            low = min(low, cost[i, j] + price[j])
        for j in range(m):
            v = (cost[i, j] + price[j]) - low
            cost[i, j] = v
            col[j] = min(col[j], v)
    high = 0.0
    for i in range(n):
        for j in range(m):
            v = cost[i, j] - col[j]
            cost[i, j] = v
            high = max(high, v)
    return high


def _auction(cost, eps, eps_end, factor, max_bids):  # pragma: no cover - runs compiled
    """Gauss-Seidel forward auction on ``cost`` (minimised): returns (prices, bids)."""
    n = cost.shape[0]
    price = np.zeros(n)
    owner = np.empty(n, np.int64)
    stack = np.empty(n, np.int64)
    bids = 0
    while True:
        owner[:] = -1
        for k in range(n):
            stack[k] = n - 1 - k
        top = n
        while top > 0:
            if bids >= max_bids:
                return price, bids
            top -= 1
            i = stack[top]
            best = np.inf
            second = np.inf
            j_best = 0
            for j in range(n):
                value = cost[i, j] + price[j]
                if value < best:
                    second = best
                    best = value
                    j_best = j
                elif value < second:
                    second = value
            price[j_best] += (second - best) + eps
            bids += 1
            previous = owner[j_best]
            owner[j_best] = i
            if previous >= 0:
                stack[top] = previous
                top += 1
        if eps <= eps_end:
            return price, bids
        eps = max(eps / factor, eps_end)


def _finish(cost):  # pragma: no cover - runs compiled
    """Optimal assignment of ``cost`` >= 0 (row i to column perm[i]); returns (perm, feasible).

    Invariants (as in scipy's solver): ``cost[i, j] - u[i] - v[j] >= 0`` everywhere, with
    equality on matched pairs. The zero duals and the greedy matching of zeros satisfy
    them; each search is Dijkstra from one free row over the reduced costs to the nearest
    free column, then the duals move by the path lengths and the path flips.
    """
    n = cost.shape[0]
    u = np.zeros(n)
    v = np.zeros(n)
    row4col = np.full(n, -1, np.int64)
    col4row = np.full(n, -1, np.int64)
    free = np.empty(n, np.int64)
    n_free = 0
    for i in range(n):
        placed = False
        for j in range(n):
            if cost[i, j] == 0.0 and row4col[j] < 0:
                row4col[j] = i
                col4row[i] = j
                placed = True
                break
        if not placed:
            free[n_free] = i
            n_free += 1
    distance = np.empty(n)
    path = np.empty(n, np.int64)
    remaining = np.empty(n, np.int64)  # unscanned columns first, scanned ones after ``left``
    rows = np.empty(n, np.int64)
    for f in range(n_free):
        start = free[f]
        for j in range(n):
            distance[j] = np.inf
            remaining[j] = n - 1 - j
        n_rows = 0
        reach = 0.0
        i = start
        left = n
        sink = -1
        while sink < 0:
            rows[n_rows] = i
            n_rows += 1
            index = -1
            lowest = np.inf
            ui = u[i]
            for it in range(left):
                j = remaining[it]
                r = reach + cost[i, j] - ui - v[j]
                if r < distance[j]:
                    path[j] = i
                    distance[j] = r
                d = distance[j]
                # on equal distance prefer a free column: the path ends there
                if d < lowest or (d == lowest and row4col[j] < 0):
                    lowest = d
                    index = it
            reach = lowest
            if not reach < np.inf:
                return col4row, False
            j = remaining[index]
            if row4col[j] < 0:
                sink = j
            else:
                i = row4col[j]
            left -= 1
            remaining[index] = remaining[left]
            remaining[left] = j
        u[start] += reach
        for k in range(1, n_rows):
            i = rows[k]
            u[i] += reach - distance[col4row[i]]
        for it in range(left, n):
            j = remaining[it]
            v[j] -= reach - distance[j]
        j = sink
        while True:
            i = path[j]
            row4col[j] = i
            j, col4row[i] = col4row[i], j
            if i == start:
                break
    return col4row, True


def column_prices(cost: np.ndarray, bid_budget: int = BID_BUDGET) -> np.ndarray:
    """Column prices ``p`` with ``cost[i, j] + p[j]`` epsilon-complementary to an assignment.

    Args:
        cost: (N, N) float64 cost matrix, finite, ideally row- and column-reduced
            (:func:`flowkit.couplers.exact.reduce_costs`) so its range is small.
        bid_budget: bids per row over all phases before stopping early.

    Returns:
        (N,) float64 prices (all zero for a constant matrix).

    Raises:
        ImportError: the compiled solver is unusable here (:func:`status` says why).
    """
    if not available():
        raise ImportError(f"the auction is unusable here: {status()[1]}")
    cost = np.ascontiguousarray(cost, dtype=np.float64)
    span = float(cost.max() - cost.min()) if cost.size else 0.0
    return _prices(cost, span, bid_budget)


def _prices(cost: np.ndarray, span: float, bid_budget: int) -> np.ndarray:
    if not span > 0:
        return np.zeros(cost.shape[0])
    price, _ = _compile()(cost, EPS_START * span, EPS_END * span, EPS_FACTOR, bid_budget * cost.shape[0])
    return price


def reduce_by_prices(cost: np.ndarray, bid_budget: int = BID_BUDGET) -> np.ndarray:
    """What :func:`solve` finishes on: ``cost`` row- and column-reduced, the auction's column
    prices added, and reduced again, all in place (compiled passes); returns ``cost``.

    Every step adds row or column constants only, so the optimal assignment of the result
    is that of the input.

    Args:
        cost: (N, N) C-contiguous float64 cost matrix, finite; overwritten.
        bid_budget: bids per row over all phases before the auction stops early.

    Raises:
        ImportError: the compiled solver is unusable here (:func:`status` says why).
        ValueError: ``cost`` is not a square C-contiguous float64 matrix.

    Example:
        >>> import numpy as np
        >>> from flowkit.couplers import auction
        >>> c = np.array([[4.0, 1.0], [2.0, 0.0]])
        >>> r = auction.reduce_by_prices(c) if auction.available() else c
        >>> bool((r >= 0).all() and (r == 0).any(0).all() and (r == 0).any(1).all())
        True
    """
    _check_cost(cost)
    reduce = _compile("reduce")
    span = reduce(cost, np.zeros(cost.shape[1]))
    if bid_budget > 0 and span > 0:  # without bids the prices are zero: nothing to reduce again
        reduce(cost, _prices(cost, span, bid_budget))
    return cost


def solve(cost: np.ndarray, bid_budget: int = BID_BUDGET) -> np.ndarray:
    """The exact assignment minimising ``sum_i cost[i, perm[i]]``: :func:`reduce_by_prices`,
    then the compiled shortest-augmenting-path finish (module docstring).

    Args:
        cost: (N, N) C-contiguous float64 cost matrix, finite; overwritten.
        bid_budget: bids per row over all phases before the auction stops early (0: no
            auction; the finish alone is still exact, only slower).

    Returns:
        (N,) int64 array: row i goes to column ``perm[i]``.

    Raises:
        ImportError: the compiled solver is unusable here (:func:`status` says why).
        ValueError: ``cost`` is not a square C-contiguous float64 matrix, or not finite.

    Example:
        >>> import numpy as np
        >>> from flowkit.couplers import auction
        >>> cost = np.array([[4.0, 1.0, 3.0], [2.0, 0.0, 5.0], [3.0, 2.0, 2.0]])
        >>> auction.solve(cost).tolist() if auction.available() else [1, 0, 2]
        [1, 0, 2]
    """
    perm, feasible = _compile("finish")(reduce_by_prices(cost, bid_budget))
    if not feasible:  # only NaN or inf entries can leave a row without a finite path
        raise ValueError("cost must be finite: the assignment found no finite path")
    return perm


def _check_cost(cost: np.ndarray) -> None:
    if not available():
        raise ImportError(f"the auction is unusable here: {status()[1]}")
    if (
        not isinstance(cost, np.ndarray)
        or cost.dtype != np.float64
        or cost.ndim != 2
        or cost.shape[0] != cost.shape[1]
        or not cost.flags.c_contiguous
    ):
        raise ValueError(
            f"cost must be a square C-contiguous float64 matrix, got {getattr(cost, 'dtype', type(cost))} "
            f"{getattr(cost, 'shape', '')}"
        )


__all__ = ["available", "column_prices", "describe", "reduce_by_prices", "solve", "status"]
