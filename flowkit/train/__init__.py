"""The flowkit training engine.

::

    from flowkit.train import Trainer, TrainConfig
    cfg = TrainConfig(epochs=500, batch_size=128, lr=1e-3, lr_schedule="step", checkpoint_every=1000)
    trainer = Trainer(model, flowkit.objectives.build("derode"), (z0, labels), cfg,
                      coupler=flowkit.couplers.build("exact_ot"), run_dir="runs/dsdfm")
    result = trainer.fit(resume=True)      # continues from the newest valid checkpoint
    sampler_net = trainer.ema_model

See docs/training.md for the run folder, checkpoints, resumption and torchrun.
"""

from flowkit.train.checkpoint import (
    CheckpointError,
    CheckpointMismatchError,
    latest_valid_checkpoint,
    list_checkpoints,
    load_checkpoint,
    load_model_weights,
    save_checkpoint,
)
from flowkit.train.config import TrainConfig
from flowkit.train.ema import EMA
from flowkit.train.hooks import EMASnapshots, load_snapshots
from flowkit.train.result import TrainResult
from flowkit.train.trainer import NonFiniteLossError, Trainer

__all__ = [
    "EMA",
    "EMASnapshots",
    "CheckpointError",
    "CheckpointMismatchError",
    "NonFiniteLossError",
    "TrainConfig",
    "TrainResult",
    "Trainer",
    "latest_valid_checkpoint",
    "list_checkpoints",
    "load_snapshots",
    "load_checkpoint",
    "load_model_weights",
    "save_checkpoint",
]
