"""What :meth:`flowkit.train.trainer.Trainer.fit` returns."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional


@dataclass
class TrainResult:
    """What :meth:`Trainer.fit` returns.

    Attributes:
        steps: completed optimizer steps.
        epochs: completed passes over the data (fractional; None for iterables).
        final_loss: mean loss of the last logging interval.
        wall_seconds: wall time of this ``fit`` call.
        last_checkpoint: the newest checkpoint written (or resumed from).
        best_checkpoint: ``best.pt`` when ``best_metric`` is set.
        run_dir: the run folder, or None.
        interrupted: stopped by SIGINT/SIGTERM (resumable).
        metrics: mean metrics of the last logging interval.
        stop_signal: the signal number that stopped it (None when not interrupted).
        train_seconds: the training clock at the end (see :attr:`Trainer.train_seconds`):
            seconds of training, counted over resumptions, without the time spent in
            ``hooks``.
        hook_seconds: seconds this ``fit`` call spent in ``hooks`` (not in ``train_seconds``).
    """

    steps: int
    epochs: Optional[float]
    final_loss: float
    wall_seconds: float
    last_checkpoint: Optional[Path] = None
    best_checkpoint: Optional[Path] = None
    run_dir: Optional[Path] = None
    interrupted: bool = False
    metrics: dict[str, float] = field(default_factory=dict)
    stop_signal: Optional[int] = None
    train_seconds: float = 0.0
    hook_seconds: float = 0.0
