"""Trainer hooks: work done between optimizer steps, off the training clock.

A hook is any ``hook(trainer)`` callable passed as ``Trainer(..., hooks=[...])``; the
trainer calls it on rank 0 after every step and stops :attr:`Trainer.train_seconds`
while it runs. :class:`EMASnapshots` is the one shipped here: it saves the EMA weights
every so many epochs (or steps), each file recording the step, epoch and training
seconds it was taken at, so the snapshots can be evaluated afterwards (a quality
metric against training time) without that evaluation slowing or inflating the
training being timed.

Example:
    >>> import tempfile, torch
    >>> from flowkit.train import TrainConfig, Trainer
    >>> folder = tempfile.mkdtemp()
    >>> mse = lambda model, batch, g: ((model(batch) - batch) ** 2).mean()
    >>> cfg = TrainConfig(epochs=4, batch_size=16, device="cpu", progress=False)
    >>> result = Trainer(torch.nn.Linear(2, 2), mse, torch.randn(64, 2), cfg,
    ...                  hooks=[EMASnapshots(folder, every_epochs=2)]).fit()
    >>> [(s["step"], s["epoch"]) for s in load_snapshots(folder)]
    [(8, 2.0), (16, 4.0)]
"""

from __future__ import annotations

import os
import re
from pathlib import Path
from typing import Any, Optional, Union

from flowkit.train.checkpoint import load_checkpoint, save_checkpoint

SNAPSHOT_PATTERN = re.compile(r"^snapshot-(\d+)\.pt$")


def snapshot_name(step: int) -> str:
    """The file name of the snapshot taken after ``step`` optimizer steps.

    Example:
        >>> snapshot_name(120)
        'snapshot-00000120.pt'
    """
    return f"snapshot-{step:08d}.pt"


class EMASnapshots:
    """Save the trainer's EMA weights every ``every_epochs`` epochs (or ``every_steps`` steps).

    A snapshot is also taken after the last step. Each file (written atomically and
    checksummed, like a checkpoint) holds ``step``, ``epoch`` (fractional; None for an
    iterable), ``train_seconds`` (:attr:`Trainer.train_seconds` when it was taken) and
    ``ema`` (the EMA model's ``state_dict``). A resumed run rewrites the snapshots of the
    steps it trains again, so the folder always describes one training.

    Args:
        folder: where the ``snapshot-<step>.pt`` files go (created when the first is written).
        every_epochs: snapshot interval in epochs (needs map-style data, whose epoch length
            the trainer knows).
        every_steps: snapshot interval in optimizer steps (give exactly one of the two).

    Raises:
        ValueError: neither or both intervals given, or one that is not a positive integer.
    """

    def __init__(
        self, folder: Union[str, os.PathLike], every_epochs: Optional[int] = None, every_steps: Optional[int] = None
    ) -> None:
        if (every_epochs is None) == (every_steps is None):
            raise ValueError("EMASnapshots: give exactly one of every_epochs and every_steps")
        for name, v in (("every_epochs", every_epochs), ("every_steps", every_steps)):
            if v is not None and (isinstance(v, bool) or not isinstance(v, int) or v < 1):
                raise ValueError(f"EMASnapshots: {name} must be a positive integer, got {v!r}")
        self.folder = Path(folder)
        self.every_epochs = every_epochs
        self.every_steps = every_steps

    def interval(self, trainer: Any) -> int:
        """The snapshot interval in optimizer steps for ``trainer``."""
        if self.every_steps is not None:
            return self.every_steps
        if trainer.steps_per_epoch is None:
            raise ValueError(
                "EMASnapshots: every_epochs needs map-style data (the trainer cannot tell epochs of "
                "an iterable); use every_steps"
            )
        return self.every_epochs * trainer.steps_per_epoch

    def __call__(self, trainer: Any) -> None:
        step = trainer.step
        if step % self.interval(trainer) and step != trainer.total_steps:
            return
        epochs = None if trainer.steps_per_epoch is None else step / trainer.steps_per_epoch
        state = {
            "step": step,
            "epoch": epochs,
            "train_seconds": float(trainer.train_seconds),
            "ema": trainer.ema_model.state_dict(),
        }
        self.folder.mkdir(parents=True, exist_ok=True)
        save_checkpoint(state, self.folder / snapshot_name(step))


def snapshot_paths(folder: Union[str, os.PathLike]) -> list[tuple[int, Path]]:
    """``(step, path)`` of every snapshot in ``folder``, oldest first (none when it is missing)."""
    folder = Path(folder)
    if not folder.is_dir():
        return []
    found = [(int(m.group(1)), p) for p in folder.iterdir() if (m := SNAPSHOT_PATTERN.match(p.name))]
    return sorted(found)


def load_snapshots(folder: Union[str, os.PathLike], weights: bool = False) -> list[dict[str, Any]]:
    """The snapshots in ``folder``, oldest first.

    Args:
        folder: a folder :class:`EMASnapshots` wrote.
        weights: also return each one's ``ema`` state dict (default: only step, epoch,
            train_seconds and ``path``).

    Returns:
        One dict per snapshot.

    Raises:
        flowkit.train.CheckpointError: a snapshot is corrupt or truncated (names the file).
    """
    out = []
    for _, path in snapshot_paths(folder):
        state = load_checkpoint(path)
        item = {
            "step": int(state["step"]),
            "epoch": state["epoch"],
            "train_seconds": float(state["train_seconds"]),
            "path": path,
        }
        if weights:
            item["ema"] = state["ema"]
        out.append(item)
    return out


__all__ = ["EMASnapshots", "load_snapshots", "snapshot_name", "snapshot_paths"]
