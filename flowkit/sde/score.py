"""Turn a noise-prediction (eps) network into a score model for an SDE.

For ``z_t = mean(t) + std(t) * eps`` the score of ``p_t(z | z0)`` is ``-eps / std(t)``, so
an eps-predictor ``eps_hat(z, t)`` gives the score model ``-eps_hat(z, t) / std(t)``.
Trained with :class:`flowkit.objectives.DenoisingScoreMatching` under Song's weighting
lambda(t) = std(t)^2 the loss becomes the familiar ``||eps_hat - eps||^2``.

Example:
    >>> import torch
    >>> from flowkit.sde import VPSDE, noise_to_score
    >>> eps_net = lambda z, t, cond=None: torch.zeros_like(z)
    >>> score = noise_to_score(eps_net, VPSDE())
    >>> score(torch.randn(3, 2), torch.full((3,), 0.5)).shape
    torch.Size([3, 2])
"""

from __future__ import annotations

from typing import Optional

import torch
from torch import nn

from flowkit.sde.base import SDE, expand_as_batch
from flowkit.types import DriftModel


class NoiseToScore(nn.Module):
    """``score(z, t, cond) = -model(z, t, cond) / std(t)``; ``model`` is kept as a submodule."""

    def __init__(self, model: DriftModel, sde: SDE) -> None:
        super().__init__()
        if not callable(model):
            raise TypeError(f"model must be callable, got {type(model).__name__}")
        if not isinstance(sde, SDE):
            raise TypeError(f"sde must be a flowkit.sde.SDE, got {type(sde).__name__}")
        self.model = model  # an nn.Module is registered as a submodule (its parameters train)
        self.sde = sde

    def forward(self, z: torch.Tensor, t: torch.Tensor, cond: Optional[torch.Tensor] = None) -> torch.Tensor:
        std = self.sde.marginal_std(t)
        return -self.model(z, t, cond) / expand_as_batch(std, z, "std")


def noise_to_score(model: DriftModel, sde: SDE) -> NoiseToScore:
    """Wrap eps-predictor ``model(z, t, cond)`` as a score model for ``sde``.

    Args:
        model: network predicting the standard normal noise added at time t.
        sde: the SDE whose ``marginal_prob`` std divides the prediction.

    Returns:
        A module with the DriftModel signature whose output is grad log p_t(z).
    """
    return NoiseToScore(model, sde)
