"""Fixed-step Euler integration of dz/dt = v(z, t) from t = 1 (noise) down to t = 0 (data).

    z_{t - h} = z_t - h v(z_t, t),   h = 1 / steps

With ``steps=1`` this is DerODE's one-step generator z0_hat = z1 - v(z1, 1).

Example:
    >>> import torch, flowkit
    >>> sampler = flowkit.samplers.build("euler", steps=1)
    >>> v = lambda z, t, cond=None: z - 3.0            # z0 = 3 for every z1
    >>> sampler.sample(v, torch.zeros(2, 1)).flatten().tolist(), sampler.nfe
    ([3.0, 3.0], 1)
"""
from __future__ import annotations

from typing import Optional

import torch

from flowkit.checks import check_positive_int
from flowkit.samplers._registry import register
from flowkit.samplers.base import CountingModel, RunOutput, Sampler


def time_grid(steps: int, t_end: float = 0.0) -> list[float]:
    """``steps + 1`` equally spaced times from 1 down to ``t_end`` (exact end points)."""
    check_positive_int(steps, "steps")
    grid = [1.0 - (1.0 - t_end) * k / steps for k in range(steps + 1)]
    grid[-1] = t_end  # no round-off at the data end
    return grid


@register("euler")
class EulerSampler(Sampler):
    """Fixed-step Euler ODE sampler.

    Args:
        steps: number of equal steps from t = 1 to t = 0 (= model evaluations).
    """

    def __init__(self, steps: int = 10) -> None:
        self.steps = check_positive_int(steps, "steps")

    def _run(self, model: CountingModel, z1: torch.Tensor, generator: Optional[torch.Generator], record: bool) -> RunOutput:
        grid = time_grid(self.steps)
        z = z1
        states = [z1] if record else None
        for t, t_next in zip(grid[:-1], grid[1:]):
            z = z - (t - t_next) * model(z, t)
            if states is not None:
                states.append(z)
        return z, states, (grid if record else None)
