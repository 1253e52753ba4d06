"""The DSDFM paper's DivSDE (Sec. 4.2.2, Prop. 3): a forward SDE that collapses onto (1-t) z0.

    dz = -z / (1 - t) dt + eta sqrt(2 t / (1 - t)) dw,        t in [0, 1)
    p_t(z | z0) = N((1 - t) z0, eta^2 t^2 I)

Check of the marginal: the mean m = (1-t) z0 solves dm/dt = -m/(1-t); the variance
v = eta^2 t^2 solves dv/dt = -2 v/(1-t) + g^2 = -2 eta^2 t^2/(1-t) + 2 eta^2 t/(1-t)
= 2 eta^2 t. The conditional score is ``((1-t) z0 - z) / (eta^2 t^2)``; in ``g^2 * score``
the eta^2 cancels, which is why Algorithm 1 has no eta in its score term.

The drift is singular at t = 1 and the score at t = 0; the sampler in
:mod:`flowkit.samplers.divsde` evaluates coefficients at each step's destination time,
which avoids both. The prior at t = 1 is N(0, eta^2 I); DSDFM nevertheless starts its
reverse chain from the standard normal z1 that DerODE used (see the sampler).

Example:
    >>> import torch
    >>> from flowkit.sde import DivSDE
    >>> sde = DivSDE(eta=0.1)
    >>> mean, std = sde.marginal_prob(torch.ones(2, 3), torch.tensor([0.5, 0.5]))
    >>> float(mean[0, 0]), round(float(std[0]), 4)
    (0.5, 0.05)
"""

from __future__ import annotations

import torch

from flowkit.checks import check_nonnegative
from flowkit.sde.base import SDE, expand_as_batch


class DivSDE(SDE):
    """DSDFM's DivSDE with noise scale ``eta`` (default 0.1, the paper's setting).

    Args:
        eta: noise scale (>= 0; 0 makes the process deterministic).
        N: steps of the default Euler-Maruyama :meth:`discretize`.
    """

    def __init__(self, eta: float = 0.1, N: int = 1000) -> None:
        super().__init__(N)
        self.eta = check_nonnegative(eta, "eta")

    def sde(self, z: torch.Tensor, t: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        tt = expand_as_batch(t, z)
        return -z / (1.0 - tt), self.eta * torch.sqrt(2.0 * t / (1.0 - t))

    def marginal_prob(self, z0: torch.Tensor, t: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return (1.0 - expand_as_batch(t, z0)) * z0, self.eta * t

    def prior_std(self) -> float:
        return self.eta

    def conditional_score(self, z: torch.Tensor, t: torch.Tensor, z0: torch.Tensor) -> torch.Tensor:
        """grad_z log p_t(z | z0) = ((1 - t) z0 - z) / (eta^2 t^2) (undefined for eta = 0 or t = 0)."""
        tt = expand_as_batch(t, z)
        if self.eta == 0.0:
            raise ValueError("eta = 0: the DivSDE marginal is a point mass and has no score")
        return ((1.0 - tt) * z0 - z) / (self.eta**2 * tt**2)
