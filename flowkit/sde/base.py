"""Abstract SDE in the style of Song et al. 2021 (score_sde), with flowkit's time convention.

An :class:`SDE` is the forward (noising) process ``dz = f(z, t) dt + g(t) dw`` on
``t in [0, 1]``: t = 0 is data, t = 1 the prior end (as everywhere in flowkit). Times
are per-sample tensors of shape (B,); ``z`` has shape (B, ...).

:meth:`SDE.reverse` turns it into the reverse-time process given a score function
``score_fn(z, t) ~ grad log p_t(z)``:

    dz = [f(z, t) - g(t)^2 score(z, t)] dt + g(t) dw_bar        (reverse SDE)
    dz = [f(z, t) - g(t)^2 score(z, t) / 2] dt                  (probability-flow ODE)

Both are written in forward-time coordinates, as in score_sde: a step from ``t`` down to
``t - h`` (h > 0) is ``z - h * drift + diffusion * sqrt(h) * xi``.

Example:
    >>> import torch
    >>> from flowkit.sde import VPSDE
    >>> sde = VPSDE()
    >>> z0 = torch.zeros(4, 2); t = torch.full((4,), 0.5)
    >>> mean, std = sde.marginal_prob(z0, t)
    >>> mean.shape, std.shape
    (torch.Size([4, 2]), torch.Size([4]))
"""

from __future__ import annotations

import abc
import math
from typing import Callable, Optional, Sequence

import torch

from flowkit.checks import check_positive_int

ScoreFn = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]


def expand_as_batch(t: torch.Tensor, z: torch.Tensor, name: str = "t") -> torch.Tensor:
    """View per-sample values ``t`` (B,) as (B, 1, ..., 1) so they broadcast against ``z``.

    Raises:
        ValueError: ``t`` is not a tensor of shape (B,) with B = ``z.shape[0]``.
    """
    if not isinstance(t, torch.Tensor) or t.shape != (z.shape[0],):
        shape = tuple(t.shape) if isinstance(t, torch.Tensor) else type(t).__name__
        raise ValueError(f"{name} must be a tensor of shape ({z.shape[0]},) (one time per sample), got {shape}")
    return t.reshape((-1,) + (1,) * (z.dim() - 1))


class SDE(abc.ABC):
    """Forward SDE ``dz = f(z, t) dt + g(t) dw`` on t in [0, 1] (t = 1 is the prior end).

    Args:
        N: number of discretisation steps used by :meth:`discretize` (score_sde's ``N``).
    """

    T: float = 1.0

    def __init__(self, N: int = 1000) -> None:
        self.N = check_positive_int(N, "N")

    @abc.abstractmethod
    def sde(self, z: torch.Tensor, t: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Return ``(drift f(z, t) shaped like z, diffusion g(t) of shape (B,))``."""

    @abc.abstractmethod
    def marginal_prob(self, z0: torch.Tensor, t: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Parameters of ``p_t(z | z0) = N(mean, std^2 I)``: ``(mean shaped like z0, std (B,))``."""

    @abc.abstractmethod
    def prior_std(self) -> float:
        """Standard deviation of the (zero-mean Gaussian) prior at t = 1."""

    def marginal_std(self, t: torch.Tensor) -> torch.Tensor:
        """``std(t)`` of ``p_t(z | z0)`` for times ``t`` (B,) (independent of z0 for all built-ins)."""
        dummy = torch.zeros(t.shape[0], 1, dtype=t.dtype, device=t.device)
        return self.marginal_prob(dummy, t)[1]

    def prior_sampling(
        self,
        shape: Sequence[int],
        generator: Optional[torch.Generator] = None,
        device: torch.device | str | None = None,
        dtype: torch.dtype | None = None,
    ) -> torch.Tensor:
        """Draw from the prior ``N(0, prior_std^2 I)`` of the given shape (B, ...)."""
        gen_device = generator.device if generator is not None else device
        z = torch.randn(tuple(shape), generator=generator, device=gen_device, dtype=dtype)
        if device is not None:
            z = z.to(device)
        return self.prior_std() * z

    def prior_from_noise(self, z1: torch.Tensor) -> torch.Tensor:
        """Map standard normal noise ``z1`` to a prior sample (scale by :meth:`prior_std`).

        flowkit samplers take standard normal ``z1`` whatever the SDE; this is where the
        VE prior's ``sigma_max`` enters.
        """
        s = self.prior_std()
        return z1 if s == 1.0 else z1 * s

    def prior_logp(self, z: torch.Tensor) -> torch.Tensor:
        """Log density of the prior at ``z`` (B, ...), summed over non-batch dims -> (B,)."""
        s = self.prior_std()
        d = z[0].numel()
        flat = z.reshape(z.shape[0], -1)
        return -0.5 * d * math.log(2 * math.pi * s * s) - flat.pow(2).sum(1) / (2 * s * s)

    def discretize(self, z: torch.Tensor, t: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """One forward step of size 1/N: ``z_{i+1} = z_i + f_i + G_i * xi``; returns ``(f_i, G_i)``.

        The default is Euler-Maruyama; VP and VE override it with score_sde's DDPM / SMLD
        discretisations.
        """
        dt = 1.0 / self.N
        drift, diffusion = self.sde(z, t)
        return drift * dt, diffusion * math.sqrt(dt)

    def __repr__(self) -> str:
        opts = ", ".join(
            f"{k}={v!r}" for k, v in vars(self).items() if isinstance(v, (int, float)) and not k.startswith("_")
        )
        return f"{type(self).__name__}({opts})"

    def reverse(self, score_fn: ScoreFn, probability_flow: bool = False) -> "ReverseSDE":
        """The reverse-time SDE (or probability-flow ODE) for ``score_fn(z, t)``.

        Args:
            score_fn: ``score_fn(z, t)`` with ``t`` of shape (B,), returning grad log p_t(z).
            probability_flow: return the deterministic probability-flow ODE instead.

        Returns:
            A :class:`ReverseSDE` with ``sde(z, t)`` and ``discretize(z, t)``.
        """
        return ReverseSDE(self, score_fn, probability_flow)


class ReverseSDE:
    """Reverse-time process of ``forward`` for ``score_fn`` (see module docstring)."""

    def __init__(self, forward: SDE, score_fn: ScoreFn, probability_flow: bool = False) -> None:
        if not isinstance(forward, SDE):
            raise TypeError(f"forward must be an SDE, got {type(forward).__name__}")
        if not callable(score_fn):
            raise TypeError(f"score_fn must be callable, got {type(score_fn).__name__}")
        self.forward = forward
        self.score_fn = score_fn
        self.probability_flow = bool(probability_flow)
        self.N = forward.N

    def sde(self, z: torch.Tensor, t: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(f - g^2 score * (1/2 if probability_flow), g or 0)`` at ``(z, t)``."""
        drift, diffusion = self.forward.sde(z, t)
        score = self.score_fn(z, t)
        weight = 0.5 if self.probability_flow else 1.0
        drift = drift - expand_as_batch(diffusion, z, "diffusion") ** 2 * score * weight
        if self.probability_flow:
            diffusion = torch.zeros_like(diffusion)
        return drift, diffusion

    def discretize(self, z: torch.Tensor, t: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Reverse-diffusion step (score_sde): ``z_{i-1} = z_i - rev_f + rev_G * xi``."""
        f, G = self.forward.discretize(z, t)
        weight = 0.5 if self.probability_flow else 1.0
        rev_f = f - expand_as_batch(G, z, "G") ** 2 * self.score_fn(z, t) * weight
        rev_G = torch.zeros_like(G) if self.probability_flow else G
        return rev_f, rev_G
