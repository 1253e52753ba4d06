"""flowkit: flow-matching and score-based generative models from parts chosen by name.

Four registries hold the parts: :mod:`flowkit.couplers` (pair data with noise),
:mod:`flowkit.drifts` (networks ``model(z, t, cond)``), :mod:`flowkit.samplers`
(noise -> data) and :mod:`flowkit.objectives` (training losses). SDEs live in
:mod:`flowkit.sde`, the trainer in :mod:`flowkit.train`, metrics in
:mod:`flowkit.metrics`; :mod:`flowkit.fit` says which sampler fits which objective.
Each of these is imported on first use (``flowkit.samplers`` works after a plain
``import flowkit``), so importing flowkit stays cheap.

Time convention everywhere: t = 0 is data, t = 1 is noise.

Example:
    >>> import flowkit
    >>> "euler" in flowkit.samplers.names() and "derode" in flowkit.objectives.names()
    True
"""

from __future__ import annotations

import importlib
from typing import Any

from flowkit.registry import PluginError, Registry
from flowkit.types import Batch, LossOutput, SampleResult

__version__ = "0.1.0"

_SUBMODULES = (
    "couplers",
    "drifts",
    "fit",
    "metrics",
    "objectives",
    "options",
    "rng",
    "samplers",
    "sde",
    "tomlio",
    "train",
)

__all__ = ["Batch", "LossOutput", "PluginError", "Registry", "SampleResult", "__version__", *_SUBMODULES]


def __getattr__(name: str) -> Any:
    if name in _SUBMODULES:
        return importlib.import_module(f"flowkit.{name}")  # the import binds it on this module too
    raise AttributeError(f"module 'flowkit' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_SUBMODULES))
