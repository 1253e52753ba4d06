"""The public Python API of flowkit_motion: load a trained run, sample motions.

::

    import flowkit_motion
    pipe = flowkit_motion.load("runs/dsdfm")
    motions = pipe.sample(16, label="run")      # MotionSamples: positions, labels, skeleton

Training from Python::

    from flowkit_motion.api import load_config, train_run
    train_run(load_config("dsdfm", profile="cpu-quick"), "runs/dsdfm")

The heavy modules (torch, the models) are imported on first use, so ``import
flowkit_motion`` stays cheap.
"""
from __future__ import annotations

import os
from typing import TYPE_CHECKING, Any, Optional, Union

from flowkit_motion.config import ConfigError, available_configs, load_config

if TYPE_CHECKING:  # pragma: no cover
    from flowkit_motion.pipeline import MotionPipeline


def load(run_dir: Union[str, os.PathLike], device: Optional[str] = None) -> "MotionPipeline":
    """Load a run folder written by ``flowkit-motion train`` for sampling.

    Args:
        run_dir: the run folder.
        device: "cpu", "cuda" or None (cuda when available).

    Returns:
        A :class:`flowkit_motion.pipeline.MotionPipeline`; ``.sample(n, label=...)``
        returns :class:`flowkit_motion.data.MotionSamples`.

    Raises:
        FileNotFoundError: missing folder / config / checkpoint; ValueError: incomplete run.

    Example:
        >>> import flowkit_motion                        # doctest: +SKIP
        >>> pipe = flowkit_motion.load("runs/dsdfm")     # doctest: +SKIP
        >>> pipe.sample(16, label="run").positions.shape  # doctest: +SKIP
        (16, 60, 21, 3)
    """
    from flowkit_motion.pipeline import load as _load

    return _load(run_dir, device=device)


def load_pretrained(name_or_path: Union[str, os.PathLike], device: Optional[str] = None) -> "MotionPipeline":
    """Load a pretrained model shipped in the package (or a folder written by ``pack-pretrained``).

    Every file's sha256 is checked against the folder's manifest first.

    Args:
        name_or_path: a shipped name (``flowkit_motion.pretrained.available_pretrained()``) or a folder.
        device: "cpu", "cuda" or None (cuda when available).

    Returns:
        A :class:`flowkit_motion.pipeline.MotionPipeline` with ``model_card`` set.

    Raises:
        ValueError: unknown name (valid ones listed) or a checksum mismatch (file named).

    Example:
        >>> import flowkit_motion                                   # doctest: +SKIP
        >>> pipe = flowkit_motion.load_pretrained("dsdfm-bandai")    # doctest: +SKIP
        >>> pipe.sample(16, label="walk").positions.shape           # doctest: +SKIP
        (16, 60, 21, 3)
    """
    from flowkit_motion.pretrained import load_pretrained as _load_pretrained

    return _load_pretrained(name_or_path, device=device)


def train_run(cfg: Any, out: Union[str, os.PathLike], **options: Any) -> Any:
    """Train both stages of a resolved config into ``out`` (see :func:`flowkit_motion.run.train_run`)."""
    from flowkit_motion.run import train_run as _train_run

    return _train_run(cfg, out, **options)


__all__ = ["ConfigError", "available_configs", "load", "load_config", "load_pretrained", "train_run"]
