"""Random draws that mean the same thing in one process and under data parallelism.

Under ``torchrun`` every rank trains on its contiguous slice of the global batch. For a
data-parallel run to train the very model one process trains, every random number
drawn *per row* of the batch (flow times t, the condition-dropout coins, the DSM noise)
must be the number one process draws for that row. :class:`RankGenerator` makes that
possible without communication: it is a ``torch.Generator`` (the rank's own stream)
that also carries the rank, the world size and ``global_stream``, a generator seeded
exactly as the one-process generator of the same step. :func:`draw` (the one helper
flowkit's objectives, ``CondDropout`` and ``randn_like`` go through) draws the GLOBAL
shape from ``global_stream`` and returns this rank's rows; given a plain generator (or
None) it is the plain draw, bitwise what it always was.

Code that calls ``torch.rand(..., generator=g)`` directly with a :class:`RankGenerator`
draws from the rank's own stream: independent across ranks (never the same numbers on
every rank), but not the one-process numbers.

Example:
    >>> import torch
    >>> one = draw(torch.rand, (4, 2), torch.Generator().manual_seed(7))
    >>> ranks = []
    >>> for rank in range(2):
    ...     g = RankGenerator("cpu", rank, 2)
    ...     _ = g.manual_seed(100 + rank)          # own stream: differs per rank
    ...     _ = g.global_stream.manual_seed(7)     # the one-process seed
    ...     ranks.append(draw(torch.rand, (2, 2), g))
    >>> torch.equal(torch.cat(ranks), one)
    True
"""

from __future__ import annotations

from typing import Any, Callable, Optional, Sequence, Union

import torch


class RankGenerator(torch.Generator):
    """A rank's generator that also knows the one-process stream of the global batch.

    Args:
        device: where both streams live.
        rank: this process's index, 0 <= rank < world_size.
        world_size: the number of processes; the global batch is ``world_size`` equal
            contiguous slices, rank r's being the r-th.

    Attributes:
        global_stream: a plain ``torch.Generator`` to seed with the seed one process
            uses; every rank seeds it alike and so draws the same global numbers.
        sliced: True (default) while the batch in use is this rank's equal slice of a
            global batch. Set it False for a batch of the rank's own (data that is
            not one global batch, or slices of unequal length): :func:`draw` then
            draws from the rank's own stream, since the one-process rows are not
            defined and equal global draws would repeat rows across ranks.
    """

    def __new__(cls, device: Union[str, torch.device], rank: int, world_size: int) -> "RankGenerator":
        # torch.Generator takes its device in __new__ (a C type), not in __init__
        return super().__new__(cls, device)

    def __init__(self, device: Union[str, torch.device], rank: int, world_size: int) -> None:
        if not 0 <= rank < world_size:
            raise ValueError(f"rank must lie in 0..{world_size - 1}, got {rank}")
        self.rank = int(rank)
        self.world_size = int(world_size)
        self.global_stream = torch.Generator(device=device)
        self.sliced = True


def draw(
    fn: Callable[..., torch.Tensor], shape: Sequence[int], generator: Optional[torch.Generator], **kwargs: Any
) -> torch.Tensor:
    """``fn(shape, generator=generator, **kwargs)``, or this rank's rows of the global draw.

    Args:
        fn: a torch factory taking a shape and ``generator`` (``torch.rand``,
            ``torch.randn``, ...).
        shape: this rank's shape; its first dimension counts the rank's rows.
        generator: a :class:`RankGenerator` (draw the global batch's numbers from its
            ``global_stream``, keep rows ``rank*n .. (rank+1)*n``; its own stream when
            ``sliced`` is False), a plain generator or None (the plain draw).
        **kwargs: passed to ``fn`` (``device``, ``dtype``).

    Returns:
        A tensor of ``shape``. A 0-dimensional draw is one number shared by the whole
        global batch, so every rank gets the same one.

    Example:
        >>> draw(torch.rand, (3,), torch.Generator().manual_seed(0)).shape
        torch.Size([3])
    """
    shape = tuple(int(s) for s in shape)
    if not isinstance(generator, RankGenerator) or not generator.sliced:
        return fn(shape, generator=generator, **kwargs)
    if not shape:
        return fn(shape, generator=generator.global_stream, **kwargs)
    n = shape[0]
    full = fn((n * generator.world_size, *shape[1:]), generator=generator.global_stream, **kwargs)
    return full[generator.rank * n : (generator.rank + 1) * n]


__all__ = ["RankGenerator", "draw"]
