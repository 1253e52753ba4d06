"""OT beyond one step's batch: over every rank's share at once, and over k steps' batches.

Minibatch OT pairs only the points of one batch, so its plan is further from the full
OT plan the smaller the batch. Two ways to pair more points at once:

* **The global batch under torchrun** (``exact_ot(global_batch=True)``, or
  :func:`pair_global` with any coupler). Each rank holds its own share of z0 and z1;
  every share is gathered to every rank (``all_gather``), rank 0 solves the one
  assignment over the whole global batch and broadcasts the permutation, and each rank
  keeps its own z0 rows with the noise rows they were matched to (rows that may come
  from any rank). The pairs are those of a single-process solve of the concatenated
  batch, in rank order. This is for loops where each rank draws its own batch: flowkit's
  :class:`flowkit.train.Trainer` with map-style data already couples the whole global
  batch on every rank (:mod:`flowkit.train.data`) and needs no gather.
* **A pool of k steps** (:class:`OTPool`): k consecutive batches are coupled in one
  solve over ``k * B`` points, then handed out one batch per step (each batch's data rows
  with the noise matched to them). The solve is O((kB)^3) in the worst case but runs once
  per k steps. :class:`flowkit.train.Trainer` pools its own batches this way with
  ``TrainConfig(pool_steps=k)`` (:mod:`flowkit.train.pool`).

Example:
    >>> import torch, flowkit
    >>> batches = [(torch.randn(16, 2) + 4, torch.randn(16, 2)) for _ in range(4)]
    >>> pool = OTPool(flowkit.couplers.build("exact_ot"), batches, k=4)
    >>> [tuple(z1.shape) for z0, z1 in pool]
    [(16, 2), (16, 2), (16, 2), (16, 2)]
"""

from __future__ import annotations

from typing import Any, Iterable, Iterator, Optional

import torch
import torch.distributed as dist

from flowkit.couplers.base import Coupler, Paired


def world(group: Any = None) -> tuple[int, int]:
    """``(rank, world size)`` of ``group`` under torch.distributed; ``(0, 1)`` without it.

    Example:
        >>> world()
        (0, 1)
    """
    if not (dist.is_available() and dist.is_initialized()):
        return 0, 1
    return dist.get_rank(group), dist.get_world_size(group)


def _gather_rows(x: torch.Tensor, sizes: list[int], device: torch.device, group: Any) -> torch.Tensor:
    """Every rank's ``x`` (its first dim ``sizes[rank]``), concatenated in rank order."""
    pad = max(sizes)
    buf = torch.zeros((pad, *x.shape[1:]), dtype=x.dtype, device=device)
    buf[: x.shape[0]] = x.to(device)
    parts = [torch.empty_like(buf) for _ in sizes]
    dist.all_gather(parts, buf, group=group)
    return torch.cat([p[:n] for p, n in zip(parts, sizes)])


def pair_global(
    coupler: Coupler,
    z0: torch.Tensor,
    z1: torch.Tensor,
    y0: Optional[torch.Tensor] = None,
    generator: Optional[torch.Generator] = None,
    group: Any = None,
) -> Paired:
    """Pair this rank's ``z0`` over the global batch of every rank of ``group``.

    Every rank must call it at the same step (it is a collective), with batches of the
    same trailing shape and dtype (sizes may differ); either every rank passes labels or
    none does.

    Args:
        coupler: what solves the global pairing (once, on the group's first rank).
        z0, z1, y0, generator: this rank's share, as for :meth:`Coupler.pair`.
        group: the process group (default: the whole world).

    Returns:
        ``(z0, z1_paired)`` or ``(z0, z1_paired, y0)``: this rank's own ``z0`` (and
        labels) in their order, with the global batch's noise rows matched to them.

    Example:
        >>> import torch, flowkit
        >>> z0, z1 = torch.tensor([[0.0], [10.0]]), torch.tensor([[9.0], [1.0]])
        >>> pair_global(flowkit.couplers.build("exact_ot"), z0, z1)[1].flatten().tolist()  # one process
        [1.0, 9.0]
    """
    rank, size = world(group)
    if size == 1:
        perm = coupler.permutation(z0, z1, y0, generator)
        return (z0, z1[perm]) if y0 is None else (z0, z1[perm], y0)
    # NCCL moves CUDA tensors only; gloo moves CPU ones
    device = z0.device if dist.get_backend(group) == "nccl" else torch.device("cpu")
    head = torch.tensor([z0.shape[0], -1 if y0 is None else y0.dim()], dtype=torch.long, device=device)
    heads = [torch.empty_like(head) for _ in range(size)]
    dist.all_gather(heads, head, group=group)
    sizes = [int(h[0]) for h in heads]
    if len({int(h[1]) for h in heads}) != 1:
        raise ValueError("pair_global: labels y0 were given on some ranks but not on others (or with other ranks)")
    g0, g1 = _gather_rows(z0, sizes, device, group), _gather_rows(z1, sizes, device, group)
    gy = None if y0 is None else _gather_rows(y0, sizes, device, group)
    if rank == 0:
        perm = coupler.permutation(g0, g1, gy, generator).to(device)
    else:
        perm = torch.empty(sum(sizes), dtype=torch.long, device=device)
    dist.broadcast(perm, src=dist.get_global_rank(group, 0) if group is not None else 0, group=group)
    start = sum(sizes[:rank])
    mine = g1[perm[start : start + z0.shape[0]]].to(z1.device)
    return (z0, mine) if y0 is None else (z0, mine, y0)


class OTPool:
    """Batches coupled ``k`` at a time: one solve over ``k * B`` points per ``k`` steps.

    Args:
        coupler: e.g. ``flowkit.couplers.build("exact_ot")`` (with ``global_batch=True``
            under torchrun the pool spans every rank's k batches).
        batches: an iterable of ``(z0, z1)`` or ``(z0, z1, y0)`` batches (data, noise,
            labels), all of the same trailing shape.
        k: batches per pool (the last pool may hold fewer).
        generator: passed to the coupler (for couplers that draw).

    Yields:
        ``(z0, z1_paired)`` or ``(z0, z1_paired, y0)`` per input batch, in input order:
        each batch's own data rows, with the pool's noise rows matched to them.
    """

    def __init__(
        self, coupler: Coupler, batches: Iterable[Any], k: int, generator: Optional[torch.Generator] = None
    ) -> None:
        if not isinstance(k, int) or isinstance(k, bool) or k < 1:
            raise ValueError(f"OTPool: k must be a positive integer (batches per pool), got {k!r}")
        self.coupler, self.batches, self.k, self.generator = coupler, batches, k, generator

    def __iter__(self) -> Iterator[Paired]:
        pool: list[tuple[torch.Tensor, ...]] = []
        for batch in self.batches:
            if not isinstance(batch, (tuple, list)) or len(batch) not in (2, 3):
                raise ValueError("OTPool: every batch must be (z0, z1) or (z0, z1, y0)")
            pool.append(tuple(batch))
            if len(pool) == self.k:
                yield from self._solve(pool)
                pool = []
        if pool:
            yield from self._solve(pool)

    def _solve(self, pool: list[tuple[torch.Tensor, ...]]) -> Iterator[Paired]:
        if len({len(b) for b in pool}) != 1:
            raise ValueError("OTPool: batches of one pool must all have labels or all have none")
        z0, z1 = torch.cat([b[0] for b in pool]), torch.cat([b[1] for b in pool])
        y0 = torch.cat([b[2] for b in pool]) if len(pool[0]) == 3 else None
        paired = self.coupler.pair(z0, z1, y0=y0, generator=self.generator)
        sizes = [b[0].shape[0] for b in pool]
        parts = [torch.split(t, sizes) for t in paired]
        yield from zip(*parts)


__all__ = ["OTPool", "pair_global", "world"]
