"""The coupler contract: match a batch of data latents z0 with a batch of noise z1.

A coupler returns the same rows re-ordered so that row i of z0 travels to row i of z1.
Subclasses implement one method, :meth:`Coupler.assign`, on flattened float64-safe
matrices; this base class does the checks, the flattening, label-aware grouping and the
re-ordering, so every coupler honours the contract the same way.
"""

from __future__ import annotations

import abc
from typing import Optional, Union

import torch

from flowkit.checks import check_same_batch, check_tensor

Paired = Union[tuple[torch.Tensor, torch.Tensor], tuple[torch.Tensor, torch.Tensor, torch.Tensor]]


def squared_distances(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """(N, D) x (M, D) -> (N, M) squared Euclidean distances, clamped at zero."""
    a2 = (a * a).sum(1, keepdim=True)
    b2 = (b * b).sum(1, keepdim=True).T
    return (a2 + b2 - 2.0 * a @ b.T).clamp_min_(0.0)


class Coupler(abc.ABC):
    """Base class of all couplers.

    Example:
        >>> import torch, flowkit
        >>> c = flowkit.couplers.build("exact_ot")
        >>> z0, z1 = torch.randn(8, 2), torch.randn(8, 2)
        >>> a, b = c.pair(z0, z1)
        >>> a.shape, b.shape
        (torch.Size([8, 2]), torch.Size([8, 2]))
    """

    @abc.abstractmethod
    def assign(self, z0: torch.Tensor, z1: torch.Tensor, generator: Optional[torch.Generator] = None) -> torch.Tensor:
        """Return ``perm`` (LongTensor, shape (N,)) so that z0[i] is paired with z1[perm[i]].

        ``z0`` and ``z1`` are (N, D) matrices on the caller's device; ``perm`` must be a
        permutation of range(N).
        """

    def pair(
        self,
        z0: torch.Tensor,
        z1: torch.Tensor,
        y0: Optional[torch.Tensor] = None,
        generator: Optional[torch.Generator] = None,
    ) -> Paired:
        """Pair rows of ``z0`` with rows of ``z1``.

        Args:
            z0: data batch (B, ...).
            z1: noise batch, same shape as ``z0``.
            y0: optional labels (B,) of ``z0``, or (B, K) label rows for K factors; when
                given, rows are paired only within the same label (the same whole row:
                conditional OT) and the labels are returned too.
            generator: random source for couplers that draw (``random``).

        Returns:
            ``(z0, z1_paired)``, or ``(z0, z1_paired, y0)`` when labels are given. ``z0``
            and ``y0`` keep their order; ``z1`` is permuted.

        Raises:
            ValueError: shapes differ, a batch is empty or holds NaN/inf, labels mismatch.
        """
        perm = self.permutation(z0, z1, y0, generator)
        return (z0, z1[perm]) if y0 is None else (z0, z1[perm], y0)

    def permutation(
        self,
        z0: torch.Tensor,
        z1: torch.Tensor,
        y0: Optional[torch.Tensor] = None,
        generator: Optional[torch.Generator] = None,
    ) -> torch.Tensor:
        """The permutation :meth:`pair` applies: ``z0[i]`` goes with ``z1[perm[i]]``.

        Args and Raises: as for :meth:`pair`.

        Returns:
            (B,) LongTensor on ``z0``'s device.

        Example:
            >>> import torch, flowkit
            >>> c = flowkit.couplers.build("exact_ot")
            >>> c.permutation(torch.tensor([[0.0], [10.0]]), torch.tensor([[9.0], [1.0]])).tolist()
            [1, 0]
        """
        check_tensor(z0, "z0")
        check_tensor(z1, "z1")
        if z0.shape != z1.shape:
            raise ValueError(f"z0 has shape {tuple(z0.shape)} but z1 has {tuple(z1.shape)}; couplers need equal shapes")
        n = z0.shape[0]
        a, b = z0.reshape(n, -1), z1.reshape(n, -1)
        if y0 is None:
            return self._checked_assign(a, b, generator)
        if not isinstance(y0, torch.Tensor) or y0.dim() not in (1, 2):
            raise ValueError(
                f"y0 must be a 1-D tensor of labels or a 2-D (B, K) tensor of label rows, got "
                f"{type(y0).__name__} {tuple(getattr(y0, 'shape', ()))}"
            )
        check_same_batch(z0, y0, "z0", "y0")
        # several label columns (e.g. action and style): rows pair only within equal rows
        groups = y0 if y0.dim() == 1 else torch.unique(y0, dim=0, return_inverse=True)[1]
        perm = torch.empty(n, dtype=torch.long, device=z0.device)
        # z1 is label-free noise, so any split of its rows into groups of the right sizes
        # is as good as another; take them in order so the result is deterministic.
        start = 0
        for label in torch.unique(groups):
            rows = (groups == label).nonzero(as_tuple=True)[0]
            cols = torch.arange(start, start + rows.numel(), device=z0.device)
            start += rows.numel()
            local = self._checked_assign(a[rows], b[cols], generator)
            perm[rows] = cols[local]
        return perm

    def _checked_assign(self, a: torch.Tensor, b: torch.Tensor, generator: Optional[torch.Generator]) -> torch.Tensor:
        if a.shape[0] == 1:
            return torch.zeros(1, dtype=torch.long, device=a.device)
        perm = self.assign(a, b, generator)
        return perm.to(device=a.device, dtype=torch.long)

    def __repr__(self) -> str:
        opts = ", ".join(f"{k}={v!r}" for k, v in vars(self).items() if not k.startswith("_"))
        return f"{type(self).__name__}({opts})"
