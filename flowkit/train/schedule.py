"""Learning-rate factors of the built-in schedules (multiplied onto the base lr)."""

from __future__ import annotations

import math

from flowkit.train.config import TrainConfig


def lr_factor(config: TrainConfig, step: int, epoch: int, total_steps: int) -> float:
    """Factor for the optimizer step that follows ``step`` completed steps.

    Args:
        config: holds ``lr_schedule``, ``warmup_steps``, ``lr_gamma``, ``lr_step_epochs``,
            ``lr_min`` and ``lr``.
        step: completed optimizer steps.
        epoch: the (0-based) epoch this step belongs to.
        total_steps: the step the run ends at (for "cosine").

    Example (the DSDFM paper: x0.98 every 10 epochs):
        >>> cfg = TrainConfig(lr_schedule="step")
        >>> round(lr_factor(cfg, step=0, epoch=25, total_steps=1), 6)
        0.9604
    """
    warm = config.warmup_steps
    factor = (step + 1) / warm if step < warm else 1.0
    if config.lr_schedule == "constant":
        return factor
    if config.lr_schedule == "step":
        return factor * config.lr_gamma ** (epoch // config.lr_step_epochs)
    # cosine from lr to lr_min over the steps after warm-up
    span = max(1, total_steps - warm)
    progress = min(1.0, max(0.0, (step - warm) / span))
    floor = config.lr_min / config.lr
    return factor * (floor + (1.0 - floor) * 0.5 * (1.0 + math.cos(math.pi * progress)))
