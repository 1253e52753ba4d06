"""Near-optimal column prices for ``exact_ot``: Bertsekas' forward auction with epsilon scaling.

Why it exists: scipy's shortest-augmenting-path solver starts from zero duals and spends
most of its time on clustered or low-dimensional batches discovering them (8gaussians ->
moons, N = 1024: 300-420 ms cold, 6 ms when handed the exact duals; docs/performance.md).
An auction finds epsilon-optimal prices in a few dozen bids per row. ``exact_ot``
subtracts them (row and column constants: the optimal permutation does not change) and
lets scipy finish, so the result is the exact optimum whatever the auction did; a bid
budget bounds the auction's time on inputs where bidding stalls (ties), and then the
prices reached so far are handed on as they are.

The bidding loop is compiled with numba (the ``fast`` extra: ``pip install
flowkit[fast]``); without numba ``available()`` is False and ``exact_ot`` uses scipy
alone. The kernel is compiled on first use and cached on disk (about a second once).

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

import importlib.util
from typing import Any, Callable, Optional

import numpy as np

# First and last epsilon as fractions of the largest reduced cost, and the factor between
# phases. Measured (one thread, N = 256-1024, 2-D toy, Gaussian D = 2 / 16 / 64 batches;
# auction + scipy finish in ms, docs/performance.md): 1/10 -> 1/10^4 by 5 was best or
# within 10% of the best of five settings in every cell; a finer end (1/10^5) moves work
# from scipy to the auction at no gain, a coarser one (1/10^3) leaves scipy 2-3x more.
EPS_START = 1e-1
EPS_END = 1e-4
EPS_FACTOR = 5.0
# Bids per row over all phases before the auction stops (measured 12-47 on continuous
# batches): a cap on its time where ties make bidding crawl, never on its correctness.
BID_BUDGET = 200

_kernels: dict[str, Callable[..., Any]] = {}


def available() -> bool:
    """True when numba can be imported (the auction's compiler)."""
    try:
        return importlib.util.find_spec("numba") is not None
    except ValueError:  # sys.modules["numba"] is None: its import is blocked
        return False


def _compile(name: str = "auction") -> Callable[..., Any]:
    if not _kernels:
        import numba

        _kernels["auction"] = numba.njit(cache=True, nogil=True)(_auction)
        _kernels["reduce"] = numba.njit(cache=True, nogil=True)(_reduce)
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


def column_prices(cost: np.ndarray, bid_budget: int = BID_BUDGET) -> np.ndarray:
    """Column prices ``p`` with ``cost[i, j] + p[j]`` epsilon-complementary to an assignment.

    Args:
        cost: (N, N) float64 cost matrix, finite, ideally row- and column-reduced
            (:func:`flowkit.couplers.exact.reduce_costs`) so its range is small.
        bid_budget: bids per row over all phases before stopping early.

    Returns:
        (N,) float64 prices (all zero for a constant matrix).

    Raises:
        ImportError: numba is not installed (``pip install flowkit[fast]``).
    """
    if not available():
        raise ImportError("the auction needs numba: pip install flowkit[fast]")
    cost = np.ascontiguousarray(cost, dtype=np.float64)
    span = float(cost.max() - cost.min()) if cost.size else 0.0
    return _prices(cost, span, bid_budget)


def _prices(cost: np.ndarray, span: float, bid_budget: int) -> np.ndarray:
    if not span > 0:
        return np.zeros(cost.shape[0])
    price, _ = _compile()(cost, EPS_START * span, EPS_END * span, EPS_FACTOR, bid_budget * cost.shape[0])
    return price


def reduce_by_prices(cost: np.ndarray, bid_budget: int = BID_BUDGET) -> np.ndarray:
    """What ``exact_ot`` hands scipy: ``cost`` row- and column-reduced, the auction's column
    prices added, and reduced again, all in place (compiled passes); returns ``cost``.

    Every step adds row or column constants only, so the optimal assignment of the result
    is that of the input.

    Args:
        cost: (N, N) C-contiguous float64 cost matrix, finite; overwritten.
        bid_budget: bids per row over all phases before the auction stops early.

    Raises:
        ImportError: numba is not installed (``pip install flowkit[fast]``).
        ValueError: ``cost`` is not a square C-contiguous float64 matrix.

    Example:
        >>> import numpy as np
        >>> from flowkit.couplers import auction
        >>> c = np.array([[4.0, 1.0], [2.0, 0.0]])
        >>> r = auction.reduce_by_prices(c) if auction.available() else c
        >>> bool((r >= 0).all() and (r == 0).any(0).all() and (r == 0).any(1).all())
        True
    """
    if not available():
        raise ImportError("the auction needs numba: pip install flowkit[fast]")
    if (not isinstance(cost, np.ndarray) or cost.dtype != np.float64 or cost.ndim != 2
            or cost.shape[0] != cost.shape[1] or not cost.flags.c_contiguous):
        raise ValueError(f"cost must be a square C-contiguous float64 matrix, got {getattr(cost, 'dtype', type(cost))} "
                         f"{getattr(cost, 'shape', '')}")
    reduce = _compile("reduce")
    span = reduce(cost, np.zeros(cost.shape[1]))
    reduce(cost, _prices(cost, span, bid_budget))
    return cost


__all__ = ["available", "column_prices", "reduce_by_prices"]
