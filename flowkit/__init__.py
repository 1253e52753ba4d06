"""flowkit: flow-matching and score-based generative models from parts chosen by name.

Three registries hold the parts: :mod:`flowkit.couplers` (pair data with noise),
:mod:`flowkit.drifts` (networks ``model(z, t, cond)``) and :mod:`flowkit.samplers`
(noise -> data). Objectives live in :mod:`flowkit.objectives`, SDEs in
:mod:`flowkit.sde`, the trainer in :mod:`flowkit.train`, metrics in
:mod:`flowkit.metrics`.

Time convention everywhere: t = 0 is data, t = 1 is noise.
"""
from flowkit import couplers, drifts, samplers
from flowkit.registry import PluginError, Registry
from flowkit.types import Batch, LossOutput, SampleResult

__version__ = "0.1.0"

__all__ = ["Batch", "LossOutput", "PluginError", "Registry", "SampleResult", "couplers", "drifts", "samplers", "__version__"]
