"""SDEs for score-based models (Song et al. 2021) and the DSDFM paper's DivSDE.

::

    from flowkit.sde import VPSDE, VESDE, DivSDE, noise_to_score
    sde = VPSDE(beta_min=0.1, beta_max=20)
    mean, std = sde.marginal_prob(z0, t)           # t: (B,), t = 1 is the prior end
    rsde = sde.reverse(score_fn, probability_flow=False)
    drift, diffusion = rsde.sde(z, t)

See docs/math.md for the formulas.
"""

from flowkit.sde.base import SDE, ReverseSDE, expand_as_batch
from flowkit.sde.divsde import DivSDE
from flowkit.sde.score import NoiseToScore, noise_to_score
from flowkit.sde.song import VESDE, VPSDE, suggest_sigma_max

__all__ = [
    "DivSDE",
    "NoiseToScore",
    "ReverseSDE",
    "SDE",
    "VESDE",
    "VPSDE",
    "expand_as_batch",
    "noise_to_score",
    "suggest_sigma_max",
]
