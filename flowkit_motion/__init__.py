"""flowkit_motion: human-motion synthesis on flowkit (DSDFM and its baselines).

The package reads like its pipeline: ``data`` (BVH, skeletons, datasets) -> ``vqvae``
(stage 1: the motion VQ-VAE, its presets and training) -> ``method`` (method configs,
stage 2 on the VQ-VAE latents, the run folder, training and sampling a run) -> ``eval``
(action-recognition evaluators and motion metrics) -> ``render`` (stick figures) ->
``cli`` (the ``flowkit-motion`` command). ``ablation`` is the experiment runner behind
``benchmarks/run_ablation.py``.

``import flowkit_motion`` imports neither torch nor scipy: the public API below is loaded
on first use::

    import flowkit_motion
    pipe = flowkit_motion.load("runs/dsdfm")
    motions = pipe.sample(16, label="run")      # MotionSamples: positions, labels, skeleton

    cfg = flowkit_motion.load_config("dsdfm", profile="cpu-quick")
    flowkit_motion.train_run(cfg, "runs/dsdfm")

Example:
    >>> import flowkit_motion
    >>> "dsdfm" in flowkit_motion.available_configs()
    True
"""

import importlib
from typing import Any

__version__ = "0.1.0"

# public name -> module defining it (loaded on first attribute access)
_API = {
    "ConfigError": "flowkit_motion.method.schema",
    "available_configs": "flowkit_motion.method.config",
    "load_config": "flowkit_motion.method.config",
    "load": "flowkit_motion.method.pipeline",
    "load_pretrained": "flowkit_motion.method.packed",
    "train_run": "flowkit_motion.method.train",
}


def __getattr__(name: str) -> Any:
    if name in _API:
        return getattr(importlib.import_module(_API[name]), name)
    raise AttributeError(f"module 'flowkit_motion' has no attribute {name!r}")


def __dir__() -> list:
    return sorted(list(globals()) + list(_API))


__all__ = ["ConfigError", "available_configs", "load", "load_config", "load_pretrained", "train_run"]
