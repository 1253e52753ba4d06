"""DSDFM's DivSDE sampler: Algorithm 1 of the paper, step for step.

One model evaluation gives DerODE's estimate ``z0_hat = z1 - v(z1, 1)``. The reverse
chain then starts from the SAME standard normal ``z1`` and runs N - 1 steps of size
dt = 1/N to the destination times t = (N-1)/N, ..., 1/N:

    z_t = z_{t+dt} + dt/(1-t) * z_{t+dt}
                   + (2 t dt/(1-t)) * ((1-t) z0_hat - z_{t+dt}) / t^2
                   + eta * eps * sqrt(2t/(1-t)) * sqrt(dt),        eps ~ N(0, I)

Coefficients are taken at the destination time t, which avoids the 1/(1-t) singularity
at t = 1 and the 1/t^2 one at t = 0. The state after the t = 1/N step is the output
(for N = 1 there is no step and the output is z0_hat itself). The denoised estimate
reported to a callback is z0_hat at every step.

What it measurably does (tests/core/samplers/test_samplers.py measures it): the output
differs from z0_hat by a standard deviation of about 0.29*eta at N = 10, 0.025*eta at
N = 100 and 0.0025*eta at N = 1000 -- the reverse chain contracts onto z0_hat, so at the
paper's settings (eta = 0.1, N = 100) a latent moves by about 0.0025. For small N the
eta = 0 chain does not land on z0_hat either (N = 3 amplifies z1 - z0_hat by several
units). This is reported, not tuned away; ``drift_sde`` is the diversity-keeping sampler.

Example:
    >>> import torch, flowkit
    >>> sampler = flowkit.samplers.build("divsde", steps=100, eta=0.0)
    >>> v = lambda z, t, cond=None: z - 1.0            # z0_hat = 1
    >>> out = sampler.sample(v, torch.randn(4, 2))
    >>> bool((out - 1.0).abs().max() < 1e-4), sampler.nfe
    (True, 1)
"""

from __future__ import annotations

import math

import torch

from flowkit.checks import check_nonnegative, check_positive_int
from flowkit.samplers._registry import register
from flowkit.samplers.base import Sampler, StepContext, StepOutput, randn_like


@register("divsde")
class DivSDESampler(Sampler):
    """Algorithm 1 of the DSDFM paper.

    Args:
        steps: N, the number of intervals of size 1/N (N - 1 reverse updates).
        eta: DivSDE noise scale (0 = deterministic).
    """

    def __init__(self, steps: int = 100, eta: float = 0.1) -> None:
        self.steps = check_positive_int(steps, "steps")
        self.eta = check_nonnegative(eta, "eta")

    def grid(self) -> list[float]:
        # destination times (N-1)/N, ..., 1/N; for N = 1 one "step" to t = 0 hands back z0_hat
        n = self.steps
        return [1.0] + [k / n for k in range(n - 1, 0, -1)] if n > 1 else [1.0, 0.0]

    def start(self, ctx: StepContext, z1: torch.Tensor) -> torch.Tensor:
        ctx.state["z0_hat"] = z1 - ctx.model(z1, 1.0)  # DerODE one step: the only model evaluation
        return z1

    def step(self, ctx: StepContext, z: torch.Tensor, t: float, t_next: float) -> StepOutput:
        z0_hat = ctx.state["z0_hat"]
        if self.steps == 1:
            return z0_hat, z0_hat  # no reverse step to take: the chain's output is DerODE's estimate
        dt = 1.0 / self.steps
        s = t_next  # coefficients at the destination time
        z_new = z + dt / (1 - s) * z + (2 * s * dt / (1 - s)) * ((1 - s) * z0_hat - z) / s**2
        if self.eta > 0:
            eps = randn_like(z, ctx.generator)
            z_new = z_new + self.eta * eps * math.sqrt(2 * s / (1 - s)) * math.sqrt(dt)
        return z_new, z0_hat
