"""Fixed-step Euler integration of dz/dt = v(z, t) from t = 1 (noise) down to t = 0 (data).

    z_{t - h} = z_t - h v(z_t, t),   h = 1 / steps (or the shifted grid's steps)

The denoised estimate reported to a callback is z_t - t v(z_t, t) (the straight path's).

With ``steps=1`` this is DerODE's one-step generator z0_hat = z1 - v(z1, 1).

Example:
    >>> import torch, flowkit
    >>> sampler = flowkit.samplers.build("euler", steps=1)
    >>> v = lambda z, t, cond=None: z - 3.0            # z0 = 3 for every z1
    >>> sampler.sample(v, torch.zeros(2, 1)).flatten().tolist(), sampler.nfe
    ([3.0, 3.0], 1)
"""

from __future__ import annotations

import torch

from flowkit.checks import check_positive_int
from flowkit.samplers._registry import register
from flowkit.samplers.base import Sampler, StepContext, StepOutput, check_shift


@register("euler")
class EulerSampler(Sampler):
    """Fixed-step Euler ODE sampler.

    Args:
        steps: number of steps from t = 1 to t = 0 (= model evaluations).
        shift: time shift of the grid (:func:`flowkit.samplers.time_grid`): 1 = equal
            steps, > 1 smaller steps near the noise end.
    """

    def __init__(self, steps: int = 10, shift: float = 1.0) -> None:
        self.steps = check_positive_int(steps, "steps")
        self.shift = check_shift(shift)

    def step(self, ctx: StepContext, z: torch.Tensor, t: float, t_next: float) -> StepOutput:
        v = ctx.model(z, t)
        return z - (t - t_next) * v, (z - t * v if ctx.want_denoised else None)
