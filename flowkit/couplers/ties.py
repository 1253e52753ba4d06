"""Identical rows in a batch: one canonical choice among the optimal pairings they allow.

Where a batch holds the same row twice (the same pose window drawn twice), swapping the
partners of those rows leaves the cost unchanged, so several permutations are optimal
and which one a solver returns depends on its start. :func:`canonical_ties` picks one by
the indices alone, so ``exact_ot``'s result does not depend on the solver's start.
"""

from __future__ import annotations

from typing import Optional

import numpy as np
import torch


def _void_rows(rows: np.ndarray) -> np.ndarray:
    rows = np.ascontiguousarray(rows)
    return rows.view(np.dtype((np.void, rows.dtype.itemsize * rows.shape[1]))).ravel()


def _row_classes(x: torch.Tensor) -> Optional[np.ndarray]:
    """Class id per row (equal ids: identical rows), or None when all rows differ."""
    x = x.detach()
    n, d = x.shape
    # Identical rows agree in every column: when the first column holds no value twice
    # (every continuous batch) there are none, and sorting one float column is 4-6x
    # cheaper than the void-row unique below (B = 256 - 1024: 0.03-0.06 vs 0.13-0.35 ms).
    first = np.sort(x[:, 0].to("cpu").numpy())
    if (first[1:] != first[:-1]).all():
        return None
    # Three columns sort out the candidates without copying the whole batch (42 ms at
    # 1024 x 7680); + 0.0 makes -0.0 and 0.0 the same bytes.
    probe = x[:, sorted({0, d // 2, d - 1})].to("cpu") + 0.0
    _, key, counts = np.unique(_void_rows(probe.numpy()), return_inverse=True, return_counts=True)
    candidates = np.flatnonzero(counts[key.ravel()] > 1)
    if candidates.size == 0:
        return None
    _, same = np.unique(
        _void_rows((x[torch.from_numpy(candidates).to(x.device)].to("cpu") + 0.0).numpy()), return_inverse=True
    )
    ids = np.arange(n)
    ids[candidates] = n + same.ravel()
    _, ids = np.unique(ids, return_inverse=True)
    ids = ids.ravel()
    return ids if ids.max() + 1 < n else None


def canonical_ties(perm: np.ndarray, z0: torch.Tensor, z1: torch.Tensor) -> np.ndarray:
    """The same pairing with identical rows' partners handed out in index order.

    Where ``z0`` (or ``z1``) holds identical rows, swapping their partners gives another
    optimal assignment of the same cost, and which one a solver returns depends on its
    start. This picks one by the indices alone: rows of one class of identical ``z0`` rows
    take the needed classes of ``z1`` rows in increasing order, and within each class of
    identical ``z1`` rows the columns go to the receiving rows in increasing order.

    Args:
        perm: (N,) assignment, row i to column perm[i].
        z0, z1: the (N, D) batches it pairs.

    Returns:
        A new (N,) assignment with the same pairs of values.

    Example:
        >>> z0 = torch.tensor([[0.0], [0.0], [5.0]]); z1 = torch.tensor([[1.0], [0.0], [6.0]])
        >>> canonical_ties(np.array([0, 1, 2]), z0, z1).tolist(), canonical_ties(np.array([1, 0, 2]), z0, z1).tolist()
        ([0, 1, 2], [0, 1, 2])
    """
    k, l = _row_classes(z0), _row_classes(z1)
    if k is None and l is None:
        return perm
    n = perm.shape[0]
    index = np.arange(n)
    k = index if k is None else k
    l = index if l is None else l
    # which class of z1 each row gets: within a z0 class, classes ascending by row index
    wanted = l[perm]
    got = np.empty(n, dtype=l.dtype)
    got[np.lexsort((index, k))] = wanted[np.lexsort((wanted, k))]
    # which column of that class: ascending columns to ascending receiving rows
    out = np.empty(n, dtype=perm.dtype)
    out[np.lexsort((index, got))] = np.lexsort((index, l))
    return out


__all__ = ["canonical_ties"]
