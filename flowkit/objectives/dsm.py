"""Denoising score matching (Song et al. 2021, eq. 7) for the VP and VE score-SDE baselines.

For t ~ U[eps, 1], xi ~ N(0, I) and ``p_t(z | z0) = N(mean(t, z0), std(t)^2 I)``:

    z_t = mean + std * xi,     target score = -xi / std
    "song"       (default):  lambda(t) = std^2  ->  E || std * s(z_t, t) + xi ||^2
    "likelihood":            lambda(t) = g(t)^2 ->  E g(t)^2 || s(z_t, t) + xi / std ||^2

as means over elements (see flowkit.objectives.base). The model's output is the score;
wrap an eps-predictor with :func:`flowkit.sde.noise_to_score` (then "song" is exactly
the eps-prediction loss ||eps_hat - xi||^2).

Noise and coupling: the noise xi is ``batch.z1`` when the batch has one, so the trainer's
noise stream (and seed) is used; otherwise it is drawn from ``generator``. DSM needs xi
independent of z0, so train it with no coupler or the ``random`` one -- an OT coupler
would correlate xi with z0 and bias the score.

Example:
    >>> import torch
    >>> from flowkit.objectives import DenoisingScoreMatching
    >>> from flowkit.sde import VPSDE
    >>> from flowkit.types import Batch
    >>> obj = DenoisingScoreMatching(VPSDE())
    >>> score = lambda z, t, cond=None: -z              # exact for data N(0, I)
    >>> out = obj(score, Batch(torch.randn(64, 2), torch.randn(64, 2)), torch.Generator().manual_seed(0))
    >>> sorted(out.metrics)
    ['dsm', 'total']
"""

from __future__ import annotations

from typing import Callable, Literal, Optional

import torch

from flowkit.checks import check_positive
from flowkit.objectives._registry import register
from flowkit.objectives.base import as_float, call_model, check_batch, draw_uniform
from flowkit.samplers.base import randn_like
from flowkit.sde.base import SDE, expand_as_batch
from flowkit.sde.song import VESDE, VPSDE
from flowkit.types import Batch, LossOutput


class DenoisingScoreMatching:
    """DSM loss for a score model under ``sde``.

    Args:
        sde: forward SDE (:class:`flowkit.sde.VPSDE`, :class:`flowkit.sde.VESDE`, ...).
        eps: smallest training time (t ~ U[eps, 1]).
        weighting: "song" (lambda = std^2) or "likelihood" (lambda = g^2).
    """

    predicts = "score"  # the model outputs grad log p_t under ``self.sde`` (see flowkit.fit)

    def __init__(self, sde: SDE, eps: float = 1e-5, weighting: Literal["song", "likelihood"] = "song") -> None:
        if not isinstance(sde, SDE):
            raise TypeError(f"sde must be a flowkit.sde.SDE, got {type(sde).__name__}")
        self.sde = sde
        self.eps = check_positive(eps, "eps")
        if self.eps >= 1.0:
            raise ValueError(f"eps must be < 1, got {eps!r}")
        if weighting not in ("song", "likelihood"):
            raise ValueError(f"weighting must be 'song' or 'likelihood', got {weighting!r}")
        self.weighting = weighting

    def __call__(self, model: Callable, batch: Batch, generator: Optional[torch.Generator] = None) -> LossOutput:
        """Loss on one batch (``batch.z0`` data; ``batch.z1`` used as the noise when present)."""
        z0, xi, cond = check_batch(batch, need_z1=False)
        if xi is None:
            xi = randn_like(z0, generator)
        t = draw_uniform(z0.shape[0], generator, z0.device, z0.dtype, low=self.eps, high=1.0)
        mean, std = self.sde.marginal_prob(z0, t)
        std_b = expand_as_batch(std, z0, "std")
        zt = mean + std_b * xi
        score = call_model(model, zt, t, cond)
        if self.weighting == "song":
            loss = (score * std_b + xi).pow(2).mean()
        else:
            g2 = expand_as_batch(self.sde.sde(zt, t)[1], z0, "diffusion") ** 2
            loss = (g2 * (score + xi / std_b).pow(2)).mean()
        value = as_float(loss)
        return LossOutput(loss, {"dsm": value, "total": value})

    def __repr__(self) -> str:
        return f"{type(self).__name__}(sde={type(self.sde).__name__}, eps={self.eps}, weighting={self.weighting!r})"


@register("dsm_vp")
class VPDenoisingScoreMatching(DenoisingScoreMatching):
    """DSM under :class:`flowkit.sde.VPSDE` (beta_min 0.1, beta_max 20 by default)."""

    def __init__(
        self,
        beta_min: float = 0.1,
        beta_max: float = 20.0,
        eps: float = 1e-5,
        weighting: Literal["song", "likelihood"] = "song",
    ) -> None:
        super().__init__(VPSDE(beta_min=beta_min, beta_max=beta_max), eps=eps, weighting=weighting)


@register("dsm_ve")
class VEDenoisingScoreMatching(DenoisingScoreMatching):
    """DSM under :class:`flowkit.sde.VESDE`; set sigma_max near the largest latent distance."""

    def __init__(
        self,
        sigma_min: float = 0.01,
        sigma_max: float = 50.0,
        eps: float = 1e-5,
        weighting: Literal["song", "likelihood"] = "song",
    ) -> None:
        super().__init__(VESDE(sigma_min=sigma_min, sigma_max=sigma_max), eps=eps, weighting=weighting)
