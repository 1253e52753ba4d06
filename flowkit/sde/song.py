"""VP and VE SDEs of Song et al. 2021 ("Score-Based Generative Modeling through SDEs").

Time runs from t = 0 (data) to t = 1 (prior), as in the paper and everywhere in flowkit.

VP (variance preserving, continuous DDPM), beta(t) = beta_min + t (beta_max - beta_min):
    dz = -beta(t) z / 2 dt + sqrt(beta(t)) dw
    p_t(z | z0) = N(alpha(t) z0, (1 - alpha(t)^2) I),
    alpha(t) = exp(-t^2 (beta_max - beta_min) / 4 - t beta_min / 2); prior N(0, I).

VE (variance exploding, continuous SMLD), sigma(t) = sigma_min (sigma_max / sigma_min)^t:
    dz = sigma(t) sqrt(2 log(sigma_max / sigma_min)) dw
    p_t(z | z0) = N(z0, sigma(t)^2 I); prior N(0, sigma_max^2 I).
    (As in score_sde the std at t = 0 is sigma_min, i.e. the data are taken as already
    perturbed by sigma_min.)

Choosing ``sigma_max``: Song & Ermon (2020, technique 1) advise
sigma_max near the largest pairwise Euclidean distance between training latents, so the
prior covers the data; :func:`suggest_sigma_max` computes it.

Example:
    >>> import torch
    >>> from flowkit.sde import VESDE, suggest_sigma_max
    >>> z0 = torch.randn(100, 8)
    >>> sde = VESDE(sigma_min=0.01, sigma_max=suggest_sigma_max(z0))
"""

from __future__ import annotations

import math

import torch

from flowkit.checks import check_nonnegative, check_positive, check_tensor
from flowkit.sde.base import SDE, expand_as_batch


class VPSDE(SDE):
    """Variance-preserving SDE (Song et al. 2021, eq. 11).

    Args:
        beta_min: beta(0), default 0.1.
        beta_max: beta(1), default 20.
        N: steps of :meth:`discretize` (DDPM discretisation).
    """

    def __init__(self, beta_min: float = 0.1, beta_max: float = 20.0, N: int = 1000) -> None:
        super().__init__(N)
        self.beta_min = check_nonnegative(beta_min, "beta_min")
        self.beta_max = check_positive(beta_max, "beta_max")
        if self.beta_max < self.beta_min:
            raise ValueError(f"beta_max ({beta_max}) must be >= beta_min ({beta_min})")
        if self.beta_max / self.N >= 1.0:
            raise ValueError(f"N ({N}) must exceed beta_max ({beta_max}): the DDPM betas beta_max / N must be < 1")
        # DDPM betas for discretize(): beta_i = beta(t_i) / N on N equal steps.
        self.discrete_betas = torch.linspace(
            self.beta_min / self.N, self.beta_max / self.N, self.N, dtype=torch.float64
        )

    def beta(self, t: torch.Tensor) -> torch.Tensor:
        return self.beta_min + t * (self.beta_max - self.beta_min)

    def log_mean_coeff(self, t: torch.Tensor) -> torch.Tensor:
        """log alpha(t) = -t^2 (beta_max - beta_min) / 4 - t beta_min / 2."""
        return -0.25 * t**2 * (self.beta_max - self.beta_min) - 0.5 * t * self.beta_min

    def sde(self, z: torch.Tensor, t: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        beta = self.beta(t)
        return -0.5 * expand_as_batch(beta, z) * z, torch.sqrt(beta)

    def marginal_prob(self, z0: torch.Tensor, t: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        lmc = self.log_mean_coeff(t)
        mean = torch.exp(expand_as_batch(lmc, z0)) * z0
        # -expm1(2 lmc) = 1 - alpha^2 without the cancellation of 1 - exp(.) at small t
        std = torch.sqrt(-torch.expm1(2.0 * lmc))
        return mean, std

    def prior_std(self) -> float:
        return 1.0

    def discretize(self, z: torch.Tensor, t: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """DDPM step: ``z_{i+1} = sqrt(1 - beta_i) z_i + sqrt(beta_i) xi``."""
        expand_as_batch(t, z)
        idx = torch.round(t * (self.N - 1) / self.T).long().clamp(0, self.N - 1)  # round, not floor: i/(N-1) -> i
        beta = self.discrete_betas.to(device=z.device, dtype=z.dtype)[idx]
        f = torch.sqrt(1.0 - expand_as_batch(beta, z)) * z - z
        return f, torch.sqrt(beta)


class VESDE(SDE):
    """Variance-exploding SDE (Song et al. 2021, eq. 9).

    Args:
        sigma_min: sigma(0), default 0.01.
        sigma_max: sigma(1), default 50; set it near the largest pairwise distance of the
            training latents (see :func:`suggest_sigma_max`).
        N: steps of :meth:`discretize` (SMLD discretisation).
    """

    def __init__(self, sigma_min: float = 0.01, sigma_max: float = 50.0, N: int = 1000) -> None:
        super().__init__(N)
        self.sigma_min = check_positive(sigma_min, "sigma_min")
        self.sigma_max = check_positive(sigma_max, "sigma_max")
        if self.sigma_max <= self.sigma_min:
            raise ValueError(f"sigma_max ({sigma_max}) must be > sigma_min ({sigma_min})")
        self._log_ratio = math.log(self.sigma_max / self.sigma_min)
        self.discrete_sigmas = torch.exp(
            torch.linspace(math.log(self.sigma_min), math.log(self.sigma_max), self.N, dtype=torch.float64)
        )

    def sigma(self, t: torch.Tensor) -> torch.Tensor:
        return self.sigma_min * torch.exp(t * self._log_ratio)

    def sde(self, z: torch.Tensor, t: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        expand_as_batch(t, z)
        return torch.zeros_like(z), self.sigma(t) * math.sqrt(2.0 * self._log_ratio)

    def marginal_prob(self, z0: torch.Tensor, t: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        expand_as_batch(t, z0)
        return z0, self.sigma(t)

    def prior_std(self) -> float:
        return self.sigma_max

    def discretize(self, z: torch.Tensor, t: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """SMLD step: ``z_{i+1} = z_i + sqrt(sigma_{i+1}^2 - sigma_i^2) xi`` (sigma_{-1} = 0)."""
        expand_as_batch(t, z)
        idx = torch.round(t * (self.N - 1) / self.T).long().clamp(0, self.N - 1)  # round, not floor: i/(N-1) -> i
        sigmas = self.discrete_sigmas.to(device=z.device, dtype=z.dtype)
        sigma = sigmas[idx]
        prev = torch.where(idx == 0, torch.zeros_like(sigma), sigmas[(idx - 1).clamp(min=0)])
        return torch.zeros_like(z), torch.sqrt(sigma**2 - prev**2)


def suggest_sigma_max(z0: torch.Tensor, chunk: int = 1024) -> float:
    """Largest pairwise Euclidean distance between rows of ``z0`` (B, ...): a VE ``sigma_max``.

    Args:
        z0: training latents; rows are flattened.
        chunk: rows per distance block (bounds memory at chunk x B).

    Returns:
        The maximum distance as a float (> 0).

    Raises:
        ValueError: fewer than two rows, non-finite values, or all rows identical.
    """
    check_tensor(z0, "z0")
    if z0.shape[0] < 2:
        raise ValueError(f"z0 needs at least 2 rows to measure distances, got {z0.shape[0]}")
    flat = z0.reshape(z0.shape[0], -1).double()
    best = 0.0
    for start in range(0, flat.shape[0], chunk):
        best = max(best, float(torch.cdist(flat[start : start + chunk], flat).max()))
    if best <= 0.0:
        raise ValueError("z0: all rows are identical, no pairwise distance to base sigma_max on")
    return best
