"""Example flowkit plug-in: Heun's second-order ODE sampler as ``heun``.

Registered by the entry point ``heun = "flowkit_plugin_example:HeunSampler"`` in the
``flowkit.samplers`` group (see this package's pyproject.toml), so after
``pip install`` it can be built by name::

    import flowkit
    sampler = flowkit.samplers.build("heun", steps=8)
    x0 = sampler.sample(model, torch.randn(16, 2))   # sampler.nfe == 16

The base class owns the time grid, the loop, NFE counting, recording, callbacks and
the progress bar; the plug-in writes one step.
"""

from __future__ import annotations

import torch

from flowkit.checks import check_positive_int
from flowkit.samplers.base import Sampler, StepContext

__version__ = "0.1.0"
__all__ = ["HeunSampler"]


class HeunSampler(Sampler):
    """Heun's method (explicit trapezoid) from t = 1 down to t = 0 with fixed steps.

    Each step from t to s = t - h::

        d1 = v(z, t);  z_e = z - h * d1;  d2 = v(z_e, s);  z <- z - h/2 * (d1 + d2)

    Global error O(h^2) (Euler: O(h)); exact when v is affine in t and independent
    of z. Uses 2 * steps model evaluations.

    Args:
        steps: number of steps (>= 1).

    Example:
        >>> import torch
        >>> s = HeunSampler(steps=4)
        >>> round(s.sample(lambda z, t, cond=None: -z, torch.ones(1, 1)).item(), 4)  # e = 2.7183
        2.6949
    """

    def __init__(self, steps: int = 10) -> None:
        self.steps = check_positive_int(steps, "steps")

    def step(self, ctx: StepContext, z: torch.Tensor, t: float, t_next: float) -> tuple[torch.Tensor, torch.Tensor]:
        h = t - t_next
        d1 = ctx.model(z, t)
        d2 = ctx.model(z - h * d1, t_next)
        return z - 0.5 * h * (d1 + d2), z - t * d1  # (next state, straight-path estimate of z at t = 0)
