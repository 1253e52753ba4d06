"""The public Python API of flowkit_motion in one place.

``flowkit_motion.load(run_dir)`` loads a trained run; ``pipe.sample(n, label=...)`` draws
motions (:class:`flowkit_motion.data.MotionSamples`)::

    import flowkit_motion
    pipe = flowkit_motion.load("runs/dsdfm")
    motions = pipe.sample(16, label="run")

Training from Python: ``train_run(load_config("dsdfm", profile="cpu-quick"), "runs/dsdfm")``.
"""
from flowkit_motion.config import ConfigError, available_configs, load_config
from flowkit_motion.pipeline import MotionPipeline, load
from flowkit_motion.run import train_run

__all__ = ["ConfigError", "MotionPipeline", "available_configs", "load", "load_config", "train_run"]
