"""Repeated evaluation with different seeds: mean and a 95% interval of the mean.

interval = 1.96 * std / sqrt(R) with the sample standard deviation (ddof = 1) of the R
values. ACTOR reports 1.96 * variance / sqrt(R) (its ``conf_interval`` uses ``np.var``),
which is not an interval of anything and shrinks as the metric's scale shrinks; MDM/T2M
use the population std (ddof = 0), which is sqrt(R/(R-1)) ~ 2.6% narrower at R = 20.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Callable, Mapping, Sequence, Union

import torch

from flowkit.checks import check_positive_int


@dataclass(frozen=True)
class Estimate:
    """A metric over repeats: ``mean`` +- ``interval`` (95%), with the raw ``values``."""

    mean: float
    interval: float
    values: tuple[float, ...]

    def as_dict(self) -> dict[str, Any]:
        return {"mean": self.mean, "interval": self.interval, "repeats": len(self.values), "values": list(self.values)}

    def __str__(self) -> str:
        return f"{self.mean:.4g} ± {self.interval:.2g}"


def mean_interval(values: Sequence[float]) -> Estimate:
    """Mean and 95% interval 1.96 * std / sqrt(R) of R values (interval 0 for R = 1).

    Example:
        >>> round(mean_interval([1.0, 2.0, 3.0]).interval, 6)  # 1.96 * 1 / sqrt(3)
        1.131607
    """
    vals = [float(v) for v in values]
    if not vals:
        raise ValueError("values is empty")
    if not all(math.isfinite(v) for v in vals):
        raise ValueError(f"values contain NaN or inf: {vals}")
    r = len(vals)
    mean = sum(vals) / r
    if r == 1:
        return Estimate(mean, 0.0, tuple(vals))
    std = math.sqrt(sum((v - mean) ** 2 for v in vals) / (r - 1))
    return Estimate(mean, 1.96 * std / math.sqrt(r), tuple(vals))


Result = Union[float, Mapping[str, float]]


def repeat(
    fn: Callable[[torch.Generator], Result], repeats: int = 20, seed: int = 0
) -> Union[Estimate, dict[str, Estimate]]:
    """Run ``fn(generator)`` ``repeats`` times with generators seeded seed, seed+1, ...

    Args:
        fn: one evaluation; returns a float or a dict of named floats.
        repeats: R (paper protocol: 20).
        seed: first seed.

    Returns:
        An :class:`Estimate`, or a dict of them when ``fn`` returns a dict.

    Example:
        >>> est = repeat(lambda g: float(torch.rand((), generator=g)), repeats=20)
        >>> 0.3 < est.mean < 0.7
        True
    """
    check_positive_int(repeats, "repeats")
    results = []
    for r in range(repeats):
        g = torch.Generator()
        g.manual_seed(seed + r)
        results.append(fn(g))
    if isinstance(results[0], Mapping):
        keys = list(results[0].keys())
        for i, res in enumerate(results):
            if not isinstance(res, Mapping) or list(res.keys()) != keys:
                raise ValueError(
                    f"repeat {i} returned keys {list(res) if isinstance(res, Mapping) else res!r}, expected {keys}"
                )
        return {k: mean_interval([res[k] for res in results]) for k in keys}
    return mean_interval(results)  # type: ignore[arg-type]
