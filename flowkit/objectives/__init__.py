"""Training objectives: ``obj(model, batch, generator=None) -> LossOutput``.

::

    import flowkit.objectives as objectives
    obj = objectives.build("derode", lambda_cl=0.3)     # DSDFM's DerODE loss
    out = obj(model, batch)                              # out.loss, out.metrics

Built-in: ``derode`` (drift matching + drift consistency; ``lambda_cl=0`` is plain
OT/flow matching), ``dsm_vp`` and ``dsm_ve`` (denoising score matching, Song et al. 2021).

Random draws: an objective draws its per-row random numbers (times, noise, coins) from
``generator``, through :func:`flowkit.rng.draw` -- directly or via
:func:`flowkit.objectives.base.draw_uniform`, ``draw_logit_normal`` and
:func:`flowkit.samplers.base.randn_like`. Under ``torchrun`` the trainer passes a
:class:`flowkit.rng.RankGenerator` and ``batch`` is the rank's contiguous slice of the
global batch; ``draw`` then returns the rows of the one-process draw, so N ranks train
what one process trains. Direct ``torch.rand(..., generator=generator)`` calls draw
from the rank's own stream: independent across ranks, not the one-process numbers.
"""

from flowkit.objectives._registry import OBJECTIVES, register
from flowkit.objectives.derode import DerODELoss, interpolate
from flowkit.objectives.dsm import DenoisingScoreMatching, VEDenoisingScoreMatching, VPDenoisingScoreMatching

names = OBJECTIVES.names
build = OBJECTIVES.build
get = OBJECTIVES.get

__all__ = [
    "DenoisingScoreMatching",
    "DerODELoss",
    "OBJECTIVES",
    "VEDenoisingScoreMatching",
    "VPDenoisingScoreMatching",
    "build",
    "get",
    "interpolate",
    "names",
    "register",
]
