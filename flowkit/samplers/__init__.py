"""Samplers: integrate from noise (t = 1) to data (t = 0) with one contract for all.

::

    sampler = flowkit.samplers.build("euler", steps=10)
    x0 = sampler.sample(model, torch.randn(16, 2))
    sampler.nfe   # model evaluations used
    sampler.sample(model, z1, callback=lambda s: print(s["i"], s["t"]), progress=True)

Built-in: ``euler``, ``dpmpp_2m`` (second-order multistep), ``adaptive`` (torchdiffeq),
``divsde`` (DSDFM Algorithm 1), ``drift_sde``, ``vp_sde`` and ``ve_sde`` (reverse-SDE
Euler-Maruyama or probability-flow ODE for score models). A new sampler subclasses
:class:`Sampler` and writes one ``step`` (see :mod:`flowkit.samplers.base`); which
objectives it fits is declared (see :mod:`flowkit.fit`).

:class:`InpaintingSampler` wraps any of them to fill in the rest of a partly given sample
(:class:`Known`: values and a mask, in the sample's space or a differentiable map of it;
see :mod:`flowkit.samplers.inpaint`).
"""

from flowkit.samplers._registry import SAMPLERS, register
from flowkit.samplers.base import CountingModel, Sampler, StepContext, time_grid

names = SAMPLERS.names
build = SAMPLERS.build
get = SAMPLERS.get

from flowkit.samplers import adaptive, divsde, dpm_solver, drift_sde, euler, reverse_sde  # noqa: E402,F401  (registers built-ins)
from flowkit.samplers.inpaint import InpaintingSampler, Known  # noqa: E402

__all__ = [
    "CountingModel",
    "InpaintingSampler",
    "Known",
    "SAMPLERS",
    "Sampler",
    "StepContext",
    "build",
    "get",
    "names",
    "register",
    "time_grid",
]
