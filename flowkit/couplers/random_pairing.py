"""``random``: independent pairing, the flow-matching baseline.

Noise is drawn independently of the data, so *any* fixed pairing is already an
independent coupling; we still shuffle with a permutation drawn from ``generator`` so
that the pairing does not depend on the order in which ``z1`` happens to be stored
(e.g. a noise bank re-used across steps) and so that a seeded run is reproducible.
"""

from __future__ import annotations

from typing import Optional

import torch

from flowkit.couplers._registry import register
from flowkit.couplers.base import Coupler


@register("random")
class RandomPairing(Coupler):
    """Pair z0[i] with z1[perm[i]] for a uniformly random permutation ``perm``.

    The permutation is drawn with ``torch.randperm`` from the ``generator`` passed to
    :meth:`pair` (the global torch RNG when ``None``), on the generator's device.

    Example:
        >>> import torch, flowkit
        >>> c = flowkit.couplers.build("random")
        >>> g = torch.Generator().manual_seed(0)
        >>> a, b = c.pair(torch.zeros(4, 2), torch.arange(8.).reshape(4, 2), generator=g)
        >>> sorted(b[:, 0].tolist())
        [0.0, 2.0, 4.0, 6.0]
    """

    def __init__(self) -> None:
        pass

    def assign(self, z0: torch.Tensor, z1: torch.Tensor, generator: Optional[torch.Generator] = None) -> torch.Tensor:
        device = generator.device if generator is not None else z0.device
        return torch.randperm(z0.shape[0], generator=generator, device=device)
