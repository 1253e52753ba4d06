"""Score-SDE samplers ``vp_sde`` and ``ve_sde`` (Song et al. 2021) for a model whose output
is the score grad log p_t(z) at time t (t = 1 the prior end, as everywhere in flowkit).

The time grid is ``steps + 1`` equal points from 1 down to ``eps`` (score models are not
trained at t = 0 where the VP std vanishes). Each step from t to t - h evaluates the
reverse process at its start t (Euler-Maruyama):

    z_mean = z - h * (f(z, t) - g(t)^2 score(z, t))
    z      = z_mean + g(t) sqrt(h) xi,   xi ~ N(0, I)

With ``probability_flow=True`` the step is the Euler step of the probability-flow ODE,
``z - h * (f - g^2 score / 2)``, with no noise. As in score_sde's samplers, the LAST step
returns ``z_mean`` (noise-free, "denoise" at the end), unless ``noise_last=True``.

The input ``z1`` is standard normal noise, as for every flowkit sampler; the VE sampler
scales it by ``sigma_max`` to get a prior sample (so the first trajectory row is
``sigma_max * z1``). For a noise-prediction network wrap it first with
:func:`flowkit.sde.noise_to_score`.

Example:
    >>> import torch, flowkit
    >>> sampler = flowkit.samplers.build("vp_sde", steps=200)
    >>> score = lambda z, t, cond=None: -z                 # data N(0, I): p_t = N(0, I)
    >>> x = sampler.sample(score, torch.randn(1000, 2), generator=torch.Generator().manual_seed(0))
    >>> bool(abs(float(x.std()) - 1.0) < 0.1), sampler.nfe
    (True, 200)
"""
from __future__ import annotations

import math
from typing import Optional

import torch

from flowkit.checks import check_positive, check_positive_int
from flowkit.samplers._registry import register
from flowkit.samplers.base import CountingModel, RunOutput, Sampler, randn_like
from flowkit.samplers.euler import time_grid
from flowkit.sde.base import SDE, expand_as_batch
from flowkit.sde.song import VESDE, VPSDE


class ReverseSDESampler(Sampler):
    """Euler-Maruyama on the reverse SDE (or Euler on the probability-flow ODE) of ``sde``.

    Args:
        sde: the forward :class:`flowkit.sde.SDE` the score model was trained for.
        steps: number of steps from t = 1 to t = eps (= model evaluations).
        probability_flow: integrate the deterministic probability-flow ODE instead.
        eps: final time (> 0, < 1).
        noise_last: add noise on the last step too (default: noise-free last step).
    """

    def __init__(
        self,
        sde: SDE,
        steps: int = 1000,
        probability_flow: bool = False,
        eps: float = 1e-3,
        noise_last: bool = False,
    ) -> None:
        if not isinstance(sde, SDE):
            raise TypeError(f"sde must be a flowkit.sde.SDE, got {type(sde).__name__}")
        self.sde = sde
        self.steps = check_positive_int(steps, "steps")
        self.probability_flow = bool(probability_flow)
        self.eps = check_positive(eps, "eps")
        if self.eps >= 1.0:
            raise ValueError(f"eps must be < 1 (the final time of the reverse process), got {eps!r}")
        self.noise_last = bool(noise_last)

    def _run(self, model: CountingModel, z1: torch.Tensor, generator: Optional[torch.Generator], record: bool) -> RunOutput:
        rsde = self.sde.reverse(model, probability_flow=self.probability_flow)
        grid = time_grid(self.steps, t_end=self.eps)
        z = self.sde.prior_from_noise(z1)
        states = [z] if record else None
        for i, (t, t_next) in enumerate(zip(grid[:-1], grid[1:])):
            h = t - t_next
            tt = torch.full((z.shape[0],), t, dtype=z.dtype, device=z.device)
            drift, diffusion = rsde.sde(z, tt)
            z = z - h * drift
            noisy = not self.probability_flow and (self.noise_last or i < self.steps - 1)
            if noisy:
                z = z + expand_as_batch(diffusion, z, "diffusion") * math.sqrt(h) * randn_like(z, generator)
            if states is not None:
                states.append(z)
        return z, states, (grid if record else None)


@register("vp_sde")
class VPSDESampler(ReverseSDESampler):
    """Reverse VP-SDE sampler (score model; Song et al. 2021 schedule).

    Args:
        steps: Euler-Maruyama steps (paper baselines: 100 / 500 / 1000).
        probability_flow: Euler on the probability-flow ODE instead.
        eps: final time.
        beta_min: VP beta(0).
        beta_max: VP beta(1).
        noise_last: add noise on the last step too.
    """

    def __init__(
        self,
        steps: int = 1000,
        probability_flow: bool = False,
        eps: float = 1e-3,
        beta_min: float = 0.1,
        beta_max: float = 20.0,
        noise_last: bool = False,
    ) -> None:
        super().__init__(VPSDE(beta_min=beta_min, beta_max=beta_max), steps, probability_flow, eps, noise_last)


@register("ve_sde")
class VESDESampler(ReverseSDESampler):
    """Reverse VE-SDE sampler (score model; Song et al. 2021 schedule).

    Args:
        steps: Euler-Maruyama steps.
        probability_flow: Euler on the probability-flow ODE instead.
        eps: final time.
        sigma_min: VE sigma(0).
        sigma_max: VE sigma(1); near the largest pairwise latent distance
            (:func:`flowkit.sde.suggest_sigma_max`), and equal to the one used in training.
        noise_last: add noise on the last step too.
    """

    def __init__(
        self,
        steps: int = 1000,
        probability_flow: bool = False,
        eps: float = 1e-3,
        sigma_min: float = 0.01,
        sigma_max: float = 50.0,
        noise_last: bool = False,
    ) -> None:
        super().__init__(VESDE(sigma_min=sigma_min, sigma_max=sigma_max), steps, probability_flow, eps, noise_last)
