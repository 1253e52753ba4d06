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
:func:`flowkit.sde.noise_to_score`. The denoised estimate reported to a callback is
Tweedie's ``(z + std(t)^2 score) / alpha(t)`` at the start of each step.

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
from flowkit.samplers.base import Sampler, StepContext, StepOutput, randn_like, time_grid
from flowkit.sde.base import SDE, expand_as_batch
from flowkit.sde.song import VESDE, VPSDE


class ReverseSDESampler(Sampler):
    """Euler-Maruyama on the reverse SDE (or Euler on the probability-flow ODE) of ``sde``.

    A score sampler (``needs = "score"``, see :mod:`flowkit.fit`): subclasses narrow
    ``sde_type`` to the SDE family they integrate.

    Args:
        sde: the forward :class:`flowkit.sde.SDE` the score model was trained for.
        steps: number of steps from t = 1 to t = eps (= model evaluations).
        probability_flow: integrate the deterministic probability-flow ODE instead.
        eps: final time (> 0, < 1).
        noise_last: add noise on the last step too (default: noise-free last step).
    """

    needs = "score"
    sde_type: type = SDE

    def __init__(
        self,
        sde: SDE,
        steps: int = 1000,
        probability_flow: bool = False,
        eps: float = 1e-3,
        noise_last: bool = False,
    ) -> None:
        if not isinstance(sde, self.sde_type):
            raise TypeError(f"sde must be a flowkit.sde.{self.sde_type.__name__}, got {type(sde).__name__}")
        self.sde = sde
        self.steps = check_positive_int(steps, "steps")
        self.probability_flow = bool(probability_flow)
        self.eps = check_positive(eps, "eps")
        if self.eps >= 1.0:
            raise ValueError(f"eps must be < 1 (the final time of the reverse process), got {eps!r}")
        self.noise_last = bool(noise_last)

    def grid(self) -> list[float]:
        return time_grid(self.steps, t_end=self.eps)

    def start(self, ctx: StepContext, z1: torch.Tensor) -> torch.Tensor:
        last: dict[str, torch.Tensor] = {}

        def score(z: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
            last["score"] = out = ctx.model(z, t)  # kept for the denoised estimate
            return out

        ctx.state["rsde"] = self.sde.reverse(score, probability_flow=self.probability_flow)
        ctx.state["last"] = last
        return self.sde.prior_from_noise(z1)

    def step(self, ctx: StepContext, z: torch.Tensor, t: float, t_next: float) -> StepOutput:
        h = t - t_next
        tt = torch.full((z.shape[0],), t, dtype=z.dtype, device=z.device)
        drift, diffusion = ctx.state["rsde"].sde(z, tt)
        z_next = z - h * drift
        if not self.probability_flow and (self.noise_last or not ctx.last):
            z_next = z_next + expand_as_batch(diffusion, z, "diffusion") * math.sqrt(h) * randn_like(z, ctx.generator)
        return z_next, (self._tweedie(z, tt, ctx.state["last"]["score"]) if ctx.want_denoised else None)

    def _tweedie(self, z: torch.Tensor, t: torch.Tensor, score: torch.Tensor) -> torch.Tensor:
        """E[z0 | z_t] = (z + std^2 score) / alpha for p_t(z | z0) = N(alpha z0, std^2 I)."""
        alpha, std = self.sde.marginal_prob(torch.ones_like(z), t)
        return (z + expand_as_batch(std, z, "std") ** 2 * score) / alpha


def _sde_of(cls: type, sde: Optional[SDE], given: dict[str, Optional[float]], defaults: dict[str, float]) -> SDE:
    """``sde`` itself (its parameters must agree with any given), or a new ``cls`` from the parameters."""
    if sde is None:
        return cls(**{k: defaults[k] if v is None else v for k, v in given.items()})
    if not isinstance(sde, cls):
        raise TypeError(f"sde must be a flowkit.sde.{cls.__name__}, got {type(sde).__name__}")
    for key, value in given.items():
        if value is not None and float(value) != float(getattr(sde, key)):
            raise ValueError(
                f"{key}={value!r} contradicts the given sde's {key}={getattr(sde, key)!r}; pass one of them"
            )
    return sde


@register("vp_sde")
class VPSDESampler(ReverseSDESampler):
    """Reverse VP-SDE sampler (score model; Song et al. 2021 schedule).

    Args:
        steps: Euler-Maruyama steps (paper baselines: 100 / 500 / 1000).
        probability_flow: Euler on the probability-flow ODE instead.
        eps: final time.
        beta_min: VP beta(0) (default 0.1, or the ``sde``'s).
        beta_max: VP beta(1) (default 20, or the ``sde``'s).
        noise_last: add noise on the last step too.
        sde: the trained objective's :class:`flowkit.sde.VPSDE` itself
            (:func:`flowkit.fit.build_sampler` passes it).
    """

    sde_type = VPSDE

    def __init__(
        self,
        steps: int = 1000,
        probability_flow: bool = False,
        eps: float = 1e-3,
        beta_min: Optional[float] = None,
        beta_max: Optional[float] = None,
        noise_last: bool = False,
        sde: Optional[VPSDE] = None,
    ) -> None:
        sde = _sde_of(VPSDE, sde, {"beta_min": beta_min, "beta_max": beta_max}, {"beta_min": 0.1, "beta_max": 20.0})
        super().__init__(sde, steps, probability_flow, eps, noise_last)


@register("ve_sde")
class VESDESampler(ReverseSDESampler):
    """Reverse VE-SDE sampler (score model; Song et al. 2021 schedule).

    Args:
        steps: Euler-Maruyama steps.
        probability_flow: Euler on the probability-flow ODE instead.
        eps: final time.
        sigma_min: VE sigma(0) (default 0.01, or the ``sde``'s).
        sigma_max: VE sigma(1) (default 50, or the ``sde``'s); near the largest pairwise
            latent distance (:func:`flowkit.sde.suggest_sigma_max`), and equal to the one
            used in training.
        noise_last: add noise on the last step too.
        sde: the trained objective's :class:`flowkit.sde.VESDE` itself
            (:func:`flowkit.fit.build_sampler` passes it).
    """

    sde_type = VESDE

    def __init__(
        self,
        steps: int = 1000,
        probability_flow: bool = False,
        eps: float = 1e-3,
        sigma_min: Optional[float] = None,
        sigma_max: Optional[float] = None,
        noise_last: bool = False,
        sde: Optional[VESDE] = None,
    ) -> None:
        sde = _sde_of(
            VESDE, sde, {"sigma_min": sigma_min, "sigma_max": sigma_max}, {"sigma_min": 0.01, "sigma_max": 50.0}
        )
        super().__init__(sde, steps, probability_flow, eps, noise_last)
