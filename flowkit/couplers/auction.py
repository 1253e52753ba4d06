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

_kernel: Optional[Callable[..., Any]] = None


def available() -> bool:
    """True when numba can be imported (the auction's compiler)."""
    try:
        return importlib.util.find_spec("numba") is not None
    except ValueError:  # sys.modules["numba"] is None: its import is blocked
        return False


def _compile() -> Callable[..., Any]:
    global _kernel
    if _kernel is None:
        import numba

        _kernel = numba.njit(cache=True, nogil=True)(_auction)
    return _kernel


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
    if not span > 0:
        return np.zeros(cost.shape[0])
    price, _ = _compile()(cost, EPS_START * span, EPS_END * span, EPS_FACTOR, bid_budget * cost.shape[0])
    return price


__all__ = ["available", "column_prices"]
