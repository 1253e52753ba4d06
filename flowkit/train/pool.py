"""Coupling over k steps' batches: the trainer's side of ``TrainConfig.pool_steps``.

With ``pool_steps = k`` the steps are grouped into pools by their global step number:
pool ``p`` holds steps ``p*k ... p*k + k - 1``. Each step's global batch is the one it
trains on without a pool (the same rows at its data position ``(step // spe, step %
spe)``, so a pool may span an epoch boundary, and the same noise z1 from the batch's own
seed); the pool's ``k`` batches are then paired in ONE solve of the coupler over their
concatenation (:class:`flowkit.couplers.beyond_batch.OTPool`) and handed out one per
step, each batch's data rows with the noise rows matched to them (rows that may have been
drawn for another step of the pool). Couplers that draw (``random``, tie breaking) draw
from the generator of the pool's first batch, so ``k = 1`` is the unpooled coupling
bitwise.

A pool is a pure function of ``(seed, p)``: a run resumed at step ``s`` rebuilds pool
``s // k`` whole and trains on its batches from ``s % k`` on, so it neither repeats nor
skips pooled pairs and ends with the weights of an uninterrupted run. The batches of a
pool that the run does not reach (``max_steps`` not a multiple of ``k``) are solved and
left unused. Under torchrun every rank builds and solves the whole pool of global
batches and keeps its slice of each, as it does for one batch (:mod:`flowkit.train.data`).
"""

from __future__ import annotations

from typing import Any, Iterator

from flowkit.couplers.beyond_batch import OTPool
from flowkit.train.data import (
    BatchSource,
    close_stream,
    noise_seed,
    rank_rows,
    seeded_generator,
    stream_built,
    with_noise,
)
from flowkit.types import Batch


class PooledSource:
    """Builds pool ``p``: its ``k`` steps' global batches coupled in one solve, as this rank's batches.

    Args:
        source: the trainer's :class:`flowkit.train.data.BatchSource` (with a coupler).
        k: steps per pool.

    Example:
        >>> import torch, flowkit
        >>> src = BatchSource(torch.randn(64, 2), 8, coupler=flowkit.couplers.build("exact_ot"))
        >>> [tuple(b.z1.shape) for b in PooledSource(src, 4).build(1)]
        [(8, 2), (8, 2), (8, 2), (8, 2)]
    """

    def __init__(self, source: BatchSource, k: int) -> None:
        if source.coupler is None:
            raise ValueError("a pool of steps needs a coupler: without one the batches are not paired")
        self.source, self.k = source, k

    def build(self, pool: int) -> list[Batch]:
        """The ``k`` batches of pool ``pool`` (steps ``pool*k ...``), in step order, this rank's rows."""
        src, spe = self.source, self.source.steps_per_epoch
        parts, generator = [], None
        for step in range(pool * self.k, (pool + 1) * self.k):
            epoch, index = divmod(step, spe)
            g = seeded_generator(noise_seed(src.seed, epoch, index))
            z0, z1, labels = with_noise(src.gather(src.global_indices(epoch, index)), g)
            parts.append((z0, z1) if labels is None else (z0, z1, labels))
            generator = g if generator is None else generator
        paired = OTPool(src.coupler, parts, k=self.k, generator=generator)
        return [rank_rows(Batch(p[0], p[1], p[2] if len(p) == 3 else None), src.rank, src.world_size) for p in paired]


def check_pool(k: int, coupler: Any, iterable: Any) -> None:
    """Refuse ``pool_steps = k > 1`` where it cannot work (a one-line ``ValueError``).

    Args:
        k: ``TrainConfig.pool_steps``.
        coupler: the trainer's coupler (``None``: nothing is paired, so nothing to pool).
        iterable: the trainer's plain iterable of batches, or ``None`` for map-style data.
            A plain iterable's batches cannot be rebuilt by step number, so neither could
            a resumed run's pool.

    Example:
        >>> check_pool(4, None, None)
        Traceback (most recent call last):
        ...
        ValueError: pool_steps=4 pools the coupling of 4 steps, but the Trainer has no coupler
    """
    if k == 1:
        return
    if coupler is None:
        raise ValueError(f"pool_steps={k} pools the coupling of {k} steps, but the Trainer has no coupler")
    if iterable is not None:
        raise ValueError(
            f"pool_steps={k} needs map-style data (a tensor, tuple of tensors or Dataset), "
            f"got an iterable of batches ({type(iterable).__name__})"
        )


class _Pools:
    """Pool keys ``(p,)`` from ``first`` onwards, forever (a DataLoader sampler)."""

    def __init__(self, first: int) -> None:
        self.first = first

    def __iter__(self) -> Iterator[tuple[int]]:
        p = self.first
        while True:
            yield (p,)
            p += 1


def pooled_batches(source: BatchSource, k: int, start_step: int, mode: str, workers: int, seed: int) -> Iterator[Batch]:
    """This rank's batches from global step ``start_step`` on, coupled ``k`` steps at a time.

    Pools are built ``mode`` (as in :func:`flowkit.train.data.stream_batches`: a worker
    builds and solves a whole pool); the first pool is the one ``start_step`` lies in,
    and its batches before ``start_step`` (used before a resume) are dropped.

    Example:
        >>> import torch, flowkit
        >>> src = BatchSource(torch.randn(64, 2), 8, coupler=flowkit.couplers.build("exact_ot"))
        >>> it = pooled_batches(src, 4, start_step=6, mode="inline", workers=0, seed=0)
        >>> torch.equal(next(it).z1, PooledSource(src, 4).build(1)[2].z1)
        True
    """
    pools = PooledSource(source, k)
    stream = stream_built(pools.build, _Pools(start_step // k), mode, workers, seed)
    skip = start_step % k
    try:
        for batches in stream:
            yield from batches[skip:]
            skip = 0
    finally:
        close_stream(stream)


__all__ = ["PooledSource", "check_pool", "pooled_batches"]
