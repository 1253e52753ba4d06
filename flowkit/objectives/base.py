"""Helpers shared by the objectives: batch checks and per-sample time draws.

Every objective is a callable ``obj(model, batch, generator=None) -> LossOutput``.
Losses are MEANS over all elements (batch and feature dims), so a loss value does not
scale with the latent size; the paper's ||.||^2 is a sum over features, which multiplies
every term by the same D and so changes only the effective learning rate, never the
relative weight of two terms.

The draw helpers go through :func:`flowkit.rng.draw`, so under ``torchrun`` they return
this rank's rows of the one-process draw (see :mod:`flowkit.objectives`).
"""

from __future__ import annotations

from typing import Callable, Optional, Union

import torch

from flowkit.checks import check_same_batch, check_same_shape, check_tensor, check_times
from flowkit.rng import draw
from flowkit.types import Batch

TimeSampler = Callable[[int, Optional[torch.Generator], torch.device, torch.dtype], torch.Tensor]


def draw_uniform(
    n: int,
    generator: Optional[torch.Generator],
    device: torch.device,
    dtype: torch.dtype,
    low: float = 0.0,
    high: float = 1.0,
) -> torch.Tensor:
    """``n`` times from U[low, high], drawn on the generator's device, returned on ``device``."""
    gen_device = generator.device if generator is not None else device
    u = draw(torch.rand, (n,), generator, device=gen_device, dtype=dtype).to(device)
    return low + (high - low) * u


def draw_logit_normal(
    n: int, generator: Optional[torch.Generator], device: torch.device, dtype: torch.dtype
) -> torch.Tensor:
    """``n`` times sigmoid(N(0, 1)) (Esser et al. 2024), which favours mid-path times."""
    gen_device = generator.device if generator is not None else device
    return torch.sigmoid(draw(torch.randn, (n,), generator, device=gen_device, dtype=dtype)).to(device)


TIME_SAMPLERS: dict[str, TimeSampler] = {"uniform": draw_uniform, "logit_normal": draw_logit_normal}


def resolve_time_sampler(time_sampler: Union[str, TimeSampler]) -> TimeSampler:
    """A name from :data:`TIME_SAMPLERS` or a callable ``(n, generator, device, dtype) -> (n,)``."""
    if isinstance(time_sampler, str):
        if time_sampler not in TIME_SAMPLERS:
            raise ValueError(
                f"time_sampler must be one of {', '.join(TIME_SAMPLERS)} or a callable, got {time_sampler!r}"
            )
        return TIME_SAMPLERS[time_sampler]
    if callable(time_sampler):
        return time_sampler
    raise ValueError(f"time_sampler must be a name or a callable, got {type(time_sampler).__name__}")


def check_batch(
    batch: Batch, need_z1: bool = True
) -> tuple[torch.Tensor, Optional[torch.Tensor], Optional[torch.Tensor]]:
    """Validate a :class:`Batch` (a bare tensor counts as ``Batch(z0, None)``); return (z0, z1, cond)."""
    if isinstance(batch, torch.Tensor):
        z0, z1, cond = batch, None, None
    elif isinstance(batch, Batch):
        z0, z1, cond = batch.z0, batch.z1, batch.cond
    else:
        raise TypeError(f"batch must be a flowkit.types.Batch (or a z0 tensor), got {type(batch).__name__}")
    check_tensor(z0, "batch.z0")
    if z1 is None:
        if need_z1:
            raise ValueError("batch.z1 is None: this objective needs the paired noise z1")
    else:
        check_tensor(z1, "batch.z1")
        check_same_shape(z0, z1, "batch.z0", "batch.z1")
    if cond is not None:
        check_same_batch(z0, cond, "batch.z0", "batch.cond")
    return z0, z1, cond


def draw_times(
    sampler: TimeSampler, z: torch.Tensor, generator: Optional[torch.Generator], name: str = "t"
) -> torch.Tensor:
    """Per-sample times (B,) from ``sampler``, checked to lie in [0, 1]."""
    t = sampler(z.shape[0], generator, z.device, z.dtype)
    return check_times(t, z.shape[0], name)


def call_model(model: Callable, z: torch.Tensor, t: torch.Tensor, cond: Optional[torch.Tensor]) -> torch.Tensor:
    """``model(z, t, cond)`` with its output shape checked against ``z``."""
    out = model(z, t, cond)
    if not isinstance(out, torch.Tensor) or out.shape != z.shape:
        shape = tuple(out.shape) if isinstance(out, torch.Tensor) else type(out).__name__
        raise ValueError(f"model returned {shape} for input of shape {tuple(z.shape)}")
    return out


def as_float(x: torch.Tensor) -> float:
    """A scalar tensor as a Python float for metrics (detached)."""
    return float(x.detach())
