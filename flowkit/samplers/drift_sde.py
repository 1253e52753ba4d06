"""``drift_sde``: a stochastic sampler driven by the learned drift that keeps diversity.

flowkit's extension, not the DSDFM paper's (the paper's sampler is ``divsde``). On the
path z_t = (1-t) z0 + t z1 with z1 ~ N(0, I), a velocity model v(z, t) ~ E[z1 - z0 | z_t]
gives at every step the two posterior-mean estimates

    z0_hat  = z_t - t v(z_t, t)          (re-estimated at every step, unlike divsde)
    eps_hat = z_t + (1-t) v(z_t, t)      (= E[z1 | z_t])

and the score of the path marginal, grad log p_t(z) = -eps_hat / t. For any g(t) the SDE
integrated from t = 1 down to 0

    dz = [v - g^2/2 * grad log p_t] dt + g dw_bar

has the same marginals p_t as the ODE dz = v dt (Fokker-Planck: the extra diffusion
g^2/2 Lap p cancels against the score drift). We take g(t)^2 = 2 eta^2 t, which removes
the 1/t of the score, so one Euler-Maruyama step from t to t - h is

    z_{t-h} = z_t - h v - h eta^2 eps_hat + eta sqrt(2 t h) xi
            = z_t + h z0_hat - h (1 + eta^2) eps_hat + eta sqrt(2 t h) xi,   xi ~ N(0, I).

The extra drift pushes the state away from its noise estimate while fresh noise is added
in proportion, so samples drawn from one z1 with different noise spread out (the larger
eta, the less the output depends on z1) instead of collapsing onto one z0_hat, while the
marginal at t = 0 stays the model's data distribution. eta = 0 is exactly the Euler sampler. The last
step (from t = 1/steps to 0) uses g = 0 on that interval (a valid choice of g(t): the
marginals are unchanged), so the output carries no unresolved step noise. NFE = steps.

Coupling caveat: grad log p_t = -E[z1 | z_t] / t needs z1 ~ N(0, I) INDEPENDENT of z0
(random pairing, plain flow matching). Under an OT coupler z1 depends on z0, the identity
is only approximate and eta trades bias for diversity. Measured on 8 Gaussians at radius
2 (MLP 128x3, 2000 steps of lambda_cl = 0 DerODE, batch 256, 100 sampler steps): mean
radius 1.996 / 1.997 / 2.009 at eta = 0 / 0.3 / 1 with random pairing, but 1.984 / 1.955
/ 1.819 with exact_ot.

Example:
    >>> import torch, flowkit
    >>> sampler = flowkit.samplers.build("drift_sde", steps=50, eta=1.0)
    >>> v = lambda z, t, cond=None: z - 2.0
    >>> sampler.sample(v, torch.randn(8, 2), generator=torch.Generator().manual_seed(0)).shape
    torch.Size([8, 2])
"""

from __future__ import annotations

import math

import torch

from flowkit.checks import check_nonnegative, check_positive_int
from flowkit.samplers._registry import register
from flowkit.samplers.base import Sampler, StepContext, StepOutput, check_shift, randn_like


@register("drift_sde")
class DriftSDESampler(Sampler):
    """Marginal-preserving SDE sampler for a velocity model (see module docstring).

    Args:
        steps: Euler-Maruyama steps from t = 1 to 0 (= model evaluations).
        eta: noise level, g(t)^2 = 2 eta^2 t (0 = Euler ODE sampler).
        shift: time shift of the grid, as for ``euler``.
    """

    def __init__(self, steps: int = 100, eta: float = 1.0, shift: float = 1.0) -> None:
        self.steps = check_positive_int(steps, "steps")
        self.eta = check_nonnegative(eta, "eta")
        self.shift = check_shift(shift)

    def step(self, ctx: StepContext, z: torch.Tensor, t: float, t_next: float) -> StepOutput:
        h = t - t_next
        v = ctx.model(z, t)
        denoised = z - t * v if ctx.want_denoised else None
        if self.eta == 0.0 or ctx.last:
            return z - h * v, denoised
        eps_hat = z + (1.0 - t) * v
        noise = self.eta * math.sqrt(2.0 * t * h) * randn_like(z, ctx.generator)
        return z - h * v - (h * self.eta**2) * eps_hat + noise, denoised
