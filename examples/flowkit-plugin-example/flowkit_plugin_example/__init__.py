"""Example flowkit plug-in: Heun's second-order ODE sampler as ``heun``.

Registered by the entry point ``heun = "flowkit_plugin_example:HeunSampler"`` in the
``flowkit.samplers`` group (see this package's pyproject.toml), so after
``pip install`` it can be built by name::

    import flowkit
    sampler = flowkit.samplers.build("heun", steps=8)
    x0 = sampler.sample(model, torch.randn(16, 2))   # sampler.nfe == 16
"""
from __future__ import annotations

from typing import Optional

import torch

from flowkit.checks import check_positive_int
from flowkit.samplers.base import CountingModel, Sampler

__version__ = "0.1.0"
__all__ = ["HeunSampler"]


class HeunSampler(Sampler):
    """Heun's method (explicit trapezoid) from t = 1 down to t = 0 with fixed steps.

    Each step of size dt from t to s = t - dt::

        d1 = v(z, t);  z_e = z - dt * d1;  d2 = v(z_e, s);  z <- z - dt/2 * (d1 + d2)

    Global error O(dt^2) (Euler: O(dt)); exact when v is affine in t and independent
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

    def _run(
        self,
        model: CountingModel,
        z1: torch.Tensor,
        generator: Optional[torch.Generator],
        record: bool,
    ) -> tuple[torch.Tensor, Optional[list[torch.Tensor]], Optional[list[float]]]:
        z = z1
        dt = 1.0 / self.steps
        states = [z] if record else None
        times = [1.0] if record else None
        for i in range(self.steps):
            t = 1.0 - i * dt
            s = max(0.0, 1.0 - (i + 1) * dt)  # clamp: round-off must not step below t = 0
            d1 = model(z, t)
            d2 = model(z - (t - s) * d1, s)
            z = z - 0.5 * (t - s) * (d1 + d2)
            if record:
                states.append(z)
                times.append(s)
        return z, states, times
