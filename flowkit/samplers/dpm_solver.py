"""``dpmpp_2m``: DPM-Solver++(2M), the second-order multistep solver, for a velocity model.

On the path ``z_t = (1 - t) z0 + t z1`` (alpha = 1 - t, sigma = t) a velocity model gives the
data estimate ``x0 = z - t v(z, t)``. DPM-Solver++ (Lu et al. 2022) integrates the
probability-flow ODE exactly in its linear part and extrapolates ``x0`` linearly in
``lambda = log(alpha / sigma) = log((1 - t) / t)``; the 2M variant reuses the previous
step's ``x0``, so it is second order at ONE model evaluation per step, the same cost as
Euler. With ``h = lambda(t_next) - lambda(t)`` and ``r = h_prev / h``:

    D      = (1 + 1/(2r)) x0_k - 1/(2r) x0_{k-1}        (x0_k alone on the first step)
    z_next = (t_next / t) z - (1 - t_next) (exp(-h) - 1) D

From t = 1 (lambda = -inf) that is the Euler step (for flows Euler is DDIM), and the step
onto t = 0 returns ``x0`` (both first order, as in diffusers' and k-diffusion's versions).
On a straight path (every ``x0`` estimate the same) it is exact, like Euler.

Whether it beats Euler is a property of the model: on the ``bandai-namco-2`` motion drift
it takes about 15% off Euler's FID at 10 unguided steps and gains nothing under guidance
(docs/quality.md, "Sampling the shipped model"); on the exact velocity of a
Gaussian-to-Gaussian flow its error is 5-10x below Euler's at 8-64 steps
(tests/core/samplers/test_samplers.py). On an equal-time grid the steps next to t = 0 and t = 1 stay
O(1) long in ``lambda``, so the error does not fall by a clean 4x per halving there.

Example:
    >>> import torch, flowkit
    >>> sampler = flowkit.samplers.build("dpmpp_2m", steps=3)
    >>> v = lambda z, t, cond=None: (z - 2.0) / t[:, None]     # every path ends at z0 = 2
    >>> sampler.sample(v, torch.zeros(2, 1)).flatten().tolist(), sampler.nfe
    ([2.0, 2.0], 3)
"""

from __future__ import annotations

import math
from typing import Optional

import torch

from flowkit.checks import check_positive_int
from flowkit.samplers._registry import register
from flowkit.samplers.base import Sampler, StepContext, StepOutput, check_shift


def log_snr(t: float) -> Optional[float]:
    """``lambda(t) = log((1 - t) / t)`` of the straight path; None at the ends (t = 0, 1)."""
    return math.log((1.0 - t) / t) if 0.0 < t < 1.0 else None


@register("dpmpp_2m")
class DPMSolverPP2M(Sampler):
    """DPM-Solver++(2M) on a velocity model (see module docstring).

    Args:
        steps: steps from t = 1 to t = 0 (= model evaluations).
        shift: time shift of the grid, as for ``euler``.
    """

    def __init__(self, steps: int = 10, shift: float = 1.0) -> None:
        self.steps = check_positive_int(steps, "steps")
        self.shift = check_shift(shift)

    def step(self, ctx: StepContext, z: torch.Tensor, t: float, t_next: float) -> StepOutput:
        x0 = z - t * ctx.model(z, t)
        previous = ctx.state.get("previous")
        lam, lam_next = log_snr(t), log_snr(t_next)
        ctx.state["previous"] = (x0, lam)
        if lam_next is None:  # onto t = 0: alpha = 1, sigma = 0
            return x0, x0
        if lam is None:  # from t = 1: alpha = 0, the Euler (DDIM) step
            return t_next * z + (1.0 - t_next) * x0, x0
        h = lam_next - lam
        d = x0
        if previous is not None and previous[1] is not None:
            r = (lam - previous[1]) / h
            d = (1.0 + 1.0 / (2.0 * r)) * x0 - (1.0 / (2.0 * r)) * previous[0]
        return (t_next / t) * z - (1.0 - t_next) * math.expm1(-h) * d, x0
