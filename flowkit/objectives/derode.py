"""DSDFM's DerODE objective (Sec. 4.2.1): drift matching plus drift consistency.

On the path z_t = (1-t) z0 + t z1 (t = 0 data, t = 1 noise) with target u = z1 - z0:

    J_drift = E || v(z_t, t) - (z1 - z0) ||^2
    J_CL    = E || v(z_t, t) - v(z_t', t') ||^2     same pair (z0, z1), t, t' independent
    J       = J_drift + lambda_cl * J_CL

Expectations are means over batch AND feature elements (see flowkit.objectives.base).
``lambda_cl = 0`` is plain (OT-)flow-matching drift regression and skips the second
forward pass.

Stop-gradient (ambiguous in the paper): with ``consistency="stopgrad"`` (default) the t'
branch is a target -- computed without a graph, so gradients flow only through v(z_t, t);
this halves the backward cost and cannot drag the t' prediction away from its own drift
target. ``consistency="both"`` lets the gradient flow through both branches (one
concatenated forward of 2B rows).

Example:
    >>> import torch
    >>> from flowkit.objectives import DerODELoss
    >>> from flowkit.types import Batch
    >>> z0, z1 = torch.randn(8, 2), torch.randn(8, 2)
    >>> exact = lambda z, t, cond=None: (z1 - z0)      # straight paths of this very batch
    >>> out = DerODELoss()(exact, Batch(z0, z1), generator=torch.Generator().manual_seed(0))
    >>> out.metrics["drift"], out.metrics["consistency"]
    (0.0, 0.0)
"""

from __future__ import annotations

from typing import Callable, Literal, Optional, Union

import torch

from flowkit.checks import check_nonnegative
from flowkit.objectives._registry import register
from flowkit.objectives.base import (
    TimeSampler,
    as_float,
    call_model,
    check_batch,
    draw_times,
    resolve_time_sampler,
)
from flowkit.sde.base import expand_as_batch
from flowkit.types import Batch, LossOutput


def interpolate(z0: torch.Tensor, z1: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
    """z_t = (1 - t) z0 + t z1 for per-sample times ``t`` (B,)."""
    tt = expand_as_batch(t, z0)
    return (1.0 - tt) * z0 + tt * z1


@register("derode")
class DerODELoss:
    """J_drift + lambda_cl * J_CL.

    Args:
        lambda_cl: weight of the drift-consistency term (paper: 0.3; 0 = plain drift matching).
        consistency: "stopgrad" (t' branch detached) or "both" (gradients through both).
        time_sampler: "uniform" (t ~ U[0, 1], the paper's), "logit_normal", or a callable
            ``(n, generator, device, dtype) -> (n,)`` times in [0, 1]; used for t and t'.

    Returns (when called): :class:`LossOutput` with metrics ``drift``, ``consistency``
    (0.0 when lambda_cl = 0: not computed) and ``total``.
    """

    predicts = "drift"  # the model outputs the velocity (see flowkit.fit)

    def __init__(
        self,
        lambda_cl: float = 0.3,
        consistency: Literal["stopgrad", "both"] = "stopgrad",
        time_sampler: Union[str, TimeSampler] = "uniform",
    ) -> None:
        self.lambda_cl = check_nonnegative(lambda_cl, "lambda_cl")
        if consistency not in ("stopgrad", "both"):
            raise ValueError(f"consistency must be 'stopgrad' or 'both', got {consistency!r}")
        self.consistency = consistency
        self._time_sampler = resolve_time_sampler(time_sampler)
        self.time_sampler = time_sampler

    def __call__(self, model: Callable, batch: Batch, generator: Optional[torch.Generator] = None) -> LossOutput:
        """Loss on one coupled batch; ``model(z, t, cond)`` outputs the velocity."""
        z0, z1, cond = check_batch(batch)
        target = z1 - z0
        t = draw_times(self._time_sampler, z0, generator, "t")
        zt = interpolate(z0, z1, t)
        if self.lambda_cl == 0.0:
            v = call_model(model, zt, t, cond)
            drift = (v - target).pow(2).mean()
            return LossOutput(drift, {"drift": as_float(drift), "consistency": 0.0, "total": as_float(drift)})

        t2 = draw_times(self._time_sampler, z0, generator, "t'")
        zt2 = interpolate(z0, z1, t2)
        if self.consistency == "both":
            cond2 = None if cond is None else torch.cat([cond, cond])
            v, v2 = call_model(model, torch.cat([zt, zt2]), torch.cat([t, t2]), cond2).chunk(2)
        else:
            v = call_model(model, zt, t, cond)
            with torch.no_grad():
                v2 = call_model(model, zt2, t2, cond)
        drift = (v - target).pow(2).mean()
        cons = (v - v2).pow(2).mean()
        total = drift + self.lambda_cl * cons
        return LossOutput(total, {"drift": as_float(drift), "consistency": as_float(cons), "total": as_float(total)})

    def __repr__(self) -> str:
        return f"DerODELoss(lambda_cl={self.lambda_cl}, consistency={self.consistency!r},"
        f" time_sampler={self.time_sampler!r})"
