"""Training objectives: ``obj(model, batch, generator=None) -> LossOutput``.

::

    import flowkit.objectives as objectives
    obj = objectives.build("derode", lambda_cl=0.3)     # DSDFM's DerODE loss
    out = obj(model, batch)                              # out.loss, out.metrics

Built-in: ``derode`` (drift matching + drift consistency; ``lambda_cl=0`` is plain
OT/flow matching), ``dsm_vp`` and ``dsm_ve`` (denoising score matching, Song et al. 2021).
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
