"""``ctransform_ot``: the DSDFM paper's Appendix A -- OT through the c-transform semi-dual.

With uniform weights a_i = b_j = 1/N and cost C_ij = ||z0_i - z1_j||^2 the paper solves

    max_f  F(f) = sum_i a_i f_i + sum_j b_j min_k (C_kj - f_k)

(the dual with g replaced by the c-transform g_j = min_k (C_kj - f_k)) with L-BFGS and
reads the plan off the zero reduced costs s_ij = C_ij - f_i - g_j = 0: column j goes to
its argmin row k_j. F is concave and piecewise linear; a supergradient is
dF/df_i = 1/N - #{j : k_j = i}/N, which is zero exactly when every row receives one
column -- then the read-off is a permutation satisfying complementary slackness, i.e.
an exact optimum. L-BFGS on a non-smooth F usually stops a little short of that, and
the read-off maps some columns to the same row ("conflicts").

Repair. Rows that received exactly one column keep it. The remaining rows (those with
zero or several columns) and the columns that went to them form a square residual
problem, re-solved exactly with the assignment solver. The result is always a
permutation; its cost can exceed the optimum only through the rows that were kept.

Solver choice (option ``solver``): ``torch.optim.LBFGS`` with the strong-Wolfe line
search (default), minimising -F with the analytic supergradient written into ``.grad``;
or scipy's ``L-BFGS-B``. The cost matmul runs on the input device; the (N, N) matrix is
then copied to the host once and F is evaluated in numpy on its transpose (one contiguous
argmin per evaluation): 1.7 ms per evaluation at N = 1024 against 14 ms for the same
reduction in torch on one CPU thread. scipy's
``L-BFGS-B`` gives the same quality and has less per-iteration overhead (CPU time
9.5 vs 66 ms at N = 128, D = 64 with one BLAS thread), but with default BLAS threads on a
busy machine (the usual case beside a training job) it stalls: 4-5x slower wall time on
the shared 2-core box, e.g. N = 1024, D = 7680: 16.4 s vs 3.5 s. Hence the default.
See docs/couplers.md for the measured gap, conflicts and timings.
"""

from __future__ import annotations

from typing import Literal, Optional

import numpy as np
import torch
from scipy.optimize import linear_sum_assignment, minimize

from flowkit.checks import check_nonnegative, check_positive_int
from flowkit.couplers._registry import register
from flowkit.couplers.base import Coupler, Paired
from flowkit.couplers.exact import Precision, centered_inner, check_precision, pairing_cost, solve_assignment


def semi_dual(cost_t: np.ndarray, f: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """Value of the semi-dual F(f), its supergradient and the read-off rows.

    Args:
        cost_t: (N, N) float64 array holding the TRANSPOSED cost, ``cost_t[j, i] = C_ij``
            (rows: z1, columns: z0), so the min over k runs along contiguous memory.
        f: (N,) row potentials (one per z0).

    Returns:
        ``(F, grad, rows)`` with ``rows[j] = argmin_k C_kj - f_k`` (the row column j goes to).

    Example:
        >>> c = np.array([[0.0, 1.0], [1.0, 0.0]])
        >>> F, g, rows = semi_dual(c.T.copy(), np.zeros(2))
        >>> F, g.tolist(), rows.tolist()
        (0.0, [0.0, 0.0], [0, 1])
    """
    n = cost_t.shape[0]
    reduced = cost_t - f
    rows = reduced.argmin(1)
    g = reduced[np.arange(n), rows]
    value = float(f.sum() + g.sum()) / n
    counts = np.bincount(rows, minlength=n)
    return value, (1.0 - counts) / n, rows


def repair(cost: np.ndarray, rows: np.ndarray) -> tuple[np.ndarray, int]:
    """Turn a read-off ``rows`` (column j -> row rows[j]) into a permutation.

    Rows that got exactly one column keep it; the other rows and the columns mapped to
    them are re-assigned exactly (minimum cost) among themselves.

    Args:
        cost: (N, N) cost ``C_ij`` (rows: z0, columns: z1).
        rows: (N,) read-off row of each column.

    Returns:
        ``(perm, conflicts)`` with z0[i] paired to z1[perm[i]], and ``conflicts`` the number
        of columns that went through the repair.

    Example:
        >>> c = np.array([[0.0, 1.0], [5.0, 9.0]])
        >>> perm, k = repair(c, np.array([0, 0]))   # both columns read off to row 0
        >>> perm.tolist(), k
        ([1, 0], 2)
    """
    n = cost.shape[0]
    bad_row = np.bincount(rows, minlength=n) != 1
    bad_col = bad_row[rows]
    perm = np.empty(n, dtype=np.int64)
    good_cols = np.flatnonzero(~bad_col)
    perm[rows[good_cols]] = good_cols
    r, c = np.flatnonzero(bad_row), np.flatnonzero(bad_col)
    if r.size:
        rr, cc = linear_sum_assignment(cost[np.ix_(r, c)])
        perm[r[rr]] = c[cc]
    return perm, int(c.size)


@register("ctransform_ot")
class CTransformOT(Coupler):
    """Minibatch OT by L-BFGS on the c-transform semi-dual, repaired into a permutation.

    Args:
        max_iter: L-BFGS iterations (each costs one (N, N) min-reduction, sometimes more
            for the line search; at most 1.25 * max_iter evaluations). Fewer iterations
            leave more conflicts to repair.
        tol: ``tolerance_change`` of ``torch.optim.LBFGS``: stop when F or the step
            changes by less. It also stops, with an exact optimum, as soon as no column
            conflicts (zero supergradient).
        history: L-BFGS memory (pairs of correction vectors).
        report_gap: also solve the exact assignment and set :attr:`last_gap` (costs an
            extra exact solve; off by default).
        precision: dtype of the cost matmul, as for ``exact_ot``; L-BFGS runs in float64 on the host.
        solver: ``"torch"`` (default): ``torch.optim.LBFGS`` with strong-Wolfe line search;
            ``"scipy"``: ``scipy.optimize.minimize(method="L-BFGS-B")`` with ``ftol=tol``.
            Same quality; scipy has less per-iteration overhead on an idle machine but its
            BLAS threads stall on a busy one (docs/couplers.md has the numbers).

    Attributes (after each :meth:`pair`; summed over label groups):
        last_cost: squared-Euclidean cost of the returned pairing (float64).
        last_exact_cost: the exact optimum, when ``report_gap``; else ``None``.
        last_gap: relative gap ``(last_cost - last_exact_cost) / last_exact_cost`` when
            ``report_gap``; else ``None``.
        last_conflicts: number of columns (z1 rows) the repair re-assigned.
        last_iterations: L-BFGS iterations used (summed over groups).

    Example:
        >>> import torch, flowkit
        >>> c = flowkit.couplers.build("ctransform_ot", report_gap=True)
        >>> g = torch.Generator().manual_seed(0)
        >>> z0, z1 = torch.randn(64, 3, generator=g), torch.randn(64, 3, generator=g)
        >>> _ = c.pair(z0, z1)
        >>> c.last_gap < 5e-3
        True
    """

    def __init__(
        self,
        max_iter: int = 500,
        tol: float = 1e-10,
        history: int = 10,
        report_gap: bool = False,
        precision: Precision = "auto",
        solver: Literal["torch", "scipy"] = "torch",
    ) -> None:
        self.max_iter = check_positive_int(max_iter, "max_iter")
        self.tol = check_nonnegative(tol, "tol")
        self.history = check_positive_int(history, "history")
        if not isinstance(report_gap, bool):
            raise ValueError(f"report_gap must be a bool, got {report_gap!r}")
        self.report_gap = report_gap
        self.precision = check_precision(precision)
        if solver not in ("torch", "scipy"):
            raise ValueError(f"solver must be 'torch' or 'scipy', got {solver!r}")
        self.solver = solver
        self._in_pair = False
        self._reset()

    def __repr__(self) -> str:  # options only, not the last_* statistics
        opts = ("max_iter", "tol", "history", "report_gap", "precision", "solver")
        return f"{type(self).__name__}({', '.join(f'{k}={getattr(self, k)!r}' for k in opts)})"

    def _reset(self) -> None:
        self.last_cost: float = 0.0
        self.last_exact_cost: Optional[float] = 0.0 if self.report_gap else None
        self.last_gap: Optional[float] = None
        self.last_conflicts: int = 0
        self.last_iterations: int = 0

    def _finish(self) -> None:
        if self.last_exact_cost is not None:
            exact = self.last_exact_cost
            if exact > 0:
                self.last_gap = (self.last_cost - exact) / exact
            else:  # identical point sets: optimum 0, so any positive cost is an infinite gap
                self.last_gap = 0.0 if self.last_cost <= 0 else float("inf")

    def pair(
        self,
        z0: torch.Tensor,
        z1: torch.Tensor,
        y0: Optional[torch.Tensor] = None,
        generator: Optional[torch.Generator] = None,
    ) -> Paired:
        """As :meth:`Coupler.pair`; also sets the ``last_*`` attributes for this call."""
        self._reset()
        self._in_pair = True
        try:
            out = super().pair(z0, z1, y0=y0, generator=generator)
        finally:
            self._in_pair = False
        self._finish()
        return out

    def _checked_assign(self, a: torch.Tensor, b: torch.Tensor, generator: Optional[torch.Generator]) -> torch.Tensor:
        if a.shape[0] == 1:  # the base class pairs a one-row group without assign(): count its cost
            cost = pairing_cost(a, b, torch.zeros(1, dtype=torch.long))
            self.last_cost += cost
            if self.last_exact_cost is not None:
                self.last_exact_cost += cost
        return super()._checked_assign(a, b, generator)

    def assign(self, z0: torch.Tensor, z1: torch.Tensor, generator: Optional[torch.Generator] = None) -> torch.Tensor:
        if not self._in_pair:
            self._reset()
        n = z0.shape[0]
        gain = centered_inner(z0, z1, self.precision)  # one matmul, on the input device
        a = z0.to(gain.dtype)
        a = a - a.mean(0)
        # C_ij = ||a'_i||^2 - 2 a'_i . b'_j: the squared distance between the centred sets
        # up to a column constant (which changes neither the argmin read-off nor the
        # plan), so f = 0 starts from "each z1 to its nearest z0".
        cost = ((a * a).sum(1, keepdim=True) - 2.0 * gain).to(device="cpu", dtype=torch.float64).numpy()
        scale = float(cost.std())
        if scale > 0:
            perm_np, iters = self._solve(cost / scale)
        else:  # all costs equal: every permutation is optimal
            perm_np, iters = np.arange(n), 0
        perm = torch.from_numpy(perm_np)
        self.last_iterations += iters
        self.last_cost += pairing_cost(z0, z1, perm)
        if self.report_gap:
            self.last_exact_cost += pairing_cost(z0, z1, solve_assignment(gain))
        if not self._in_pair:
            self._finish()
        return perm

    def _solve(self, cost: np.ndarray) -> tuple[np.ndarray, int]:
        cost_t = np.ascontiguousarray(cost.T)
        f, iters = (self._lbfgs_torch if self.solver == "torch" else self._lbfgs_scipy)(cost_t)
        _, _, rows = semi_dual(cost_t, f)
        perm, conflicts = repair(cost, rows)
        self.last_conflicts += conflicts
        return perm, iters

    def _lbfgs_scipy(self, cost_t: np.ndarray) -> tuple[np.ndarray, int]:
        def objective(f: np.ndarray) -> tuple[float, np.ndarray]:
            value, grad, _ = semi_dual(cost_t, f)
            return -value, -grad

        res = minimize(
            objective,
            np.zeros(cost_t.shape[0]),
            jac=True,
            method="L-BFGS-B",
            # gtol = 0: the supergradient is a multiple of 1/N, zero only at an exact optimum
            options={"maxiter": self.max_iter, "ftol": self.tol, "gtol": 0.0, "maxcor": self.history},
        )
        return res.x, int(res.nit)

    def _lbfgs_torch(self, cost_t: np.ndarray) -> tuple[np.ndarray, int]:
        f = torch.zeros(cost_t.shape[0], dtype=torch.float64)
        lbfgs = torch.optim.LBFGS(
            [f],
            lr=1.0,
            max_iter=self.max_iter,
            history_size=self.history,
            line_search_fn="strong_wolfe",
            # tolerance_grad = 0: the supergradient is a multiple of 1/N, zero only at an
            # exact optimum, where L-BFGS then stops
            tolerance_grad=0.0,
            tolerance_change=self.tol,
        )

        def closure() -> torch.Tensor:
            # analytic supergradient of -F, written straight into .grad (no autograd)
            value, grad, _ = semi_dual(cost_t, f.detach().numpy())
            f.grad = torch.from_numpy(-grad)
            return torch.tensor(-value, dtype=torch.float64)

        lbfgs.step(closure)
        return f.detach().numpy(), int(lbfgs.state[f].get("n_iter", 0))
