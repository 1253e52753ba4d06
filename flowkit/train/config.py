"""TrainConfig: every knob of a training run, validated, and saved next to the run.

A config round-trips through JSON and TOML files (``save`` / ``load``), so the copy that
the trainer writes into the run folder re-runs the same training. ``None`` means "off" or
"not set" for every optional field; TOML has no null, so ``None`` fields are simply left
out of a TOML file and come back as their default (which is ``None`` for all of them).
"""

from __future__ import annotations

import dataclasses
import functools
import json
import os
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any, Literal, Optional, Union

from flowkit import tomlio
from flowkit.checks import check_nonnegative, check_positive, check_positive_int
from flowkit.devices import device_name
from flowkit.fileio import atomic_write_text
from flowkit.options import OptionError, OptionSpec, check_options, spec_from

# Fields that may change between a run and its resumption without changing the math of
# the remaining steps (how long to train, how often to save or log, where to run).
RESUMABLE_CHANGES = frozenset(
    {
        "max_steps",
        "epochs",
        "checkpoint_every",
        "keep_last",
        "log_every",
        "progress",
        "device",
        "prefetch_coupling",
        "coupling_workers",
        "tensorboard",
    }
)
# Fields added after checkpoints were first written, with the value every older run had:
# a checkpoint whose config lacks one was written with that value.
ADDED_FIELDS: dict[str, Any] = {"pool_steps": 1}


@dataclass
class TrainConfig:
    """Settings of one training run.

    Length: ``max_steps`` optimizer steps and/or ``epochs`` passes over the data (training
    stops at whichever comes first; at least one must be set).

    Attributes:
        max_steps: number of optimizer steps, or None.
        epochs: number of passes over the data, or None.
        batch_size: GLOBAL batch size (split evenly over ranks under DDP).
        drop_last: drop the incomplete last batch of an epoch (keeps every batch the
            same size, which OT couplings and DDP prefer).
        shuffle: reshuffle the data each epoch (seeded by ``seed`` and the epoch).
        optimizer: "adam", "adamw" or "sgd" (ignored when an optimizer is passed in).
        lr: peak learning rate.
        weight_decay: weight decay of the optimizer.
        betas: Adam betas (b1, b2).
        momentum: SGD momentum.
        grad_clip: clip the global gradient norm to this value; None = no clipping.
        ema_decay: decay of the exponential moving average of the weights (0 = the EMA
            is a copy of the weights).
        ema_warmup: use min(ema_decay, (1 + step) / (10 + step)) so early EMA weights
            are not dominated by the random initialisation.
        lr_schedule: "constant", "cosine" (to ``lr_min`` at the last step) or "step"
            (multiply by ``lr_gamma`` every ``lr_step_epochs`` epochs; the DSDFM paper's
            "x0.98 every 10 epochs" is the default of those two).
        lr_gamma: factor of the "step" schedule.
        lr_step_epochs: period in epochs of the "step" schedule.
        lr_min: final learning rate of the "cosine" schedule.
        warmup_steps: linear warm-up from 0 to ``lr`` over this many steps.
        mixed_precision: "no", "bf16" or "fp16" autocast; applied on CUDA only (CPU runs
            stay in float32 so that CPU results are bitwise reproducible).
        seed: seed of everything the trainer draws (data order, noise, objective).
        device: "auto" (cuda when available, else cpu), "cpu", "cuda", "cuda:N" or "mps"
            (:func:`flowkit.devices.resolve_device`; under torchrun each rank takes the
            CUDA device of its local rank).
        checkpoint_every: save a checkpoint every this many steps (and always at the
            end); None = only at the end.
        keep_last: how many recent checkpoints to keep (the best one is kept as well).
        best_metric: metric that picks the best checkpoint (a logged training metric
            such as "loss", or one returned by the trainer's ``evaluate`` callback);
            None = no best checkpoint.
        best_mode: "min" or "max" for ``best_metric``.
        log_every: write a metrics line every this many steps.
        progress: show a tqdm bar; None = only when stderr is a terminal.
        tensorboard: also log to TensorBoard when the package is installed.
        prefetch_coupling: build (and couple) the next batch while the current step runs.
        coupling_workers: worker processes that build batches when prefetching (0 = one
            background thread; scipy's assignment solver holds the GIL, so a process is
            what takes exact OT off the critical path).
        pool_steps: couple this many consecutive steps' batches in one solve over all their
            points and train on them one batch per step (1 = each batch on its own; see
            :mod:`flowkit.train.pool`). Needs a coupler and map-style data. With exact OT
            the pairs come closer to the OT map of the population than those of one
            batch, for one solve over ``pool_steps * batch_size`` points per pool.

    Example:
        >>> cfg = TrainConfig(max_steps=100, batch_size=64, lr=1e-3)
        >>> TrainConfig.from_dict(cfg.to_dict()) == cfg
        True
    """

    max_steps: Optional[int] = None
    epochs: Optional[int] = None
    batch_size: int = 128
    drop_last: bool = True
    shuffle: bool = True
    optimizer: Literal["adam", "adamw", "sgd"] = "adam"
    lr: float = 1e-3
    weight_decay: float = 0.0
    betas: tuple[float, float] = (0.9, 0.999)
    momentum: float = 0.0
    grad_clip: Optional[float] = None
    ema_decay: float = 0.999
    ema_warmup: bool = True
    lr_schedule: Literal["constant", "cosine", "step"] = "constant"
    lr_gamma: float = 0.98
    lr_step_epochs: int = 10
    lr_min: float = 0.0
    warmup_steps: int = 0
    mixed_precision: Literal["no", "bf16", "fp16"] = "no"
    seed: int = 0
    device: str = "auto"
    checkpoint_every: Optional[int] = None
    keep_last: int = 3
    best_metric: Optional[str] = None
    best_mode: Literal["min", "max"] = "min"
    log_every: int = 10
    progress: Optional[bool] = None
    tensorboard: bool = True
    prefetch_coupling: bool = True
    coupling_workers: int = 1
    pool_steps: int = 1

    def __post_init__(self) -> None:
        check_options({f.name: getattr(self, f.name) for f in fields(self)}, _spec(), where="TrainConfig")
        self.betas = tuple(float(b) for b in self.betas)  # type: ignore[assignment]
        self.device = device_name(self.device)
        if self.max_steps is not None:
            check_positive_int(self.max_steps, "max_steps")
        if self.epochs is not None:
            check_positive_int(self.epochs, "epochs")
        check_positive_int(self.batch_size, "batch_size")
        check_positive(self.lr, "lr")
        check_nonnegative(self.weight_decay, "weight_decay")
        if len(self.betas) != 2 or not all(0.0 <= b < 1.0 for b in self.betas):
            raise ValueError(f"betas must be two numbers in [0, 1), got {self.betas!r}")
        check_nonnegative(self.momentum, "momentum")
        if self.grad_clip is not None:
            check_positive(self.grad_clip, "grad_clip")
        if not 0.0 <= self.ema_decay < 1.0:
            raise ValueError(f"ema_decay must lie in [0, 1), got {self.ema_decay!r}")
        check_positive(self.lr_gamma, "lr_gamma")
        check_positive_int(self.lr_step_epochs, "lr_step_epochs")
        check_nonnegative(self.lr_min, "lr_min")
        if self.warmup_steps < 0:
            raise ValueError(f"warmup_steps must be >= 0, got {self.warmup_steps!r}")
        if self.checkpoint_every is not None:
            check_positive_int(self.checkpoint_every, "checkpoint_every")
        check_positive_int(self.keep_last, "keep_last")
        if self.best_metric is not None and not self.best_metric:
            raise ValueError("best_metric must be a metric name or None, got an empty string")
        check_positive_int(self.log_every, "log_every")
        if self.coupling_workers < 0:
            raise ValueError(f"coupling_workers must be >= 0, got {self.coupling_workers!r}")
        check_positive_int(self.pool_steps, "pool_steps")

    def total_steps(self, steps_per_epoch: Optional[int]) -> int:
        """The step count the run stops at, given the number of batches per epoch.

        Raises:
            ValueError: neither ``max_steps`` nor ``epochs`` is set, or only ``epochs``
                is set and the data has no length.
        """
        if self.max_steps is None and self.epochs is None:
            raise ValueError("TrainConfig: set max_steps or epochs (both are None)")
        candidates = []
        if self.max_steps is not None:
            candidates.append(self.max_steps)
        if self.epochs is not None:
            if steps_per_epoch is None:
                if self.max_steps is None:
                    raise ValueError("TrainConfig: epochs needs data with a length; set max_steps for an iterable")
            else:
                candidates.append(self.epochs * steps_per_epoch)
        return min(candidates)

    # -- (de)serialisation ------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-compatible dict (tuples become lists)."""
        out = dataclasses.asdict(self)
        out["betas"] = list(self.betas)
        return out

    @classmethod
    def from_dict(cls, data: dict[str, Any], source: str = "config") -> "TrainConfig":
        """Build from a dict; unknown keys and wrong types are refused naming them.

        Args:
            data: field -> value.
            source: what to name in error messages (a file path).

        Raises:
            OptionError: an unknown key or a wrongly typed value (after ``source``).
            ValueError: a value out of range (after ``source``).
        """
        if not isinstance(data, dict):
            raise TypeError(f"{source}: expected a table of settings, got {type(data).__name__}")
        check_options(data, _spec(), where=source)
        values = dict(data)
        if "betas" in values and isinstance(values["betas"], list):
            values["betas"] = tuple(values["betas"])
        try:
            return cls(**values)
        except OptionError:
            raise
        except (TypeError, ValueError) as exc:
            raise type(exc)(f"{source}: {exc}") from exc

    def save(self, path: Union[str, os.PathLike]) -> Path:
        """Write to ``path`` (".json" or ".toml") atomically; returns the path."""
        path = Path(path)
        if path.suffix == ".json":
            text = json.dumps(self.to_dict(), indent=2) + "\n"
        elif path.suffix == ".toml":
            text = tomlio.dumps(self.to_dict())
        else:
            raise ValueError(f"config path {path}: use a .json or .toml suffix")
        atomic_write_text(path, text)
        return path

    @classmethod
    def load(cls, path: Union[str, os.PathLike], section: Optional[str] = None) -> "TrainConfig":
        """Read a ".json" or ".toml" file; ``section`` picks a sub-table (e.g. "train").

        Raises:
            ValueError: bad suffix, unparsable file or bad values (message names the file).
        """
        path = Path(path)
        if path.suffix == ".json":
            try:
                data = json.loads(path.read_text())
            except json.JSONDecodeError as exc:
                raise ValueError(f"config file {path} cannot be parsed: {exc}") from exc
        elif path.suffix == ".toml":
            data = tomlio.load(path)
        else:
            raise ValueError(f"config path {path}: use a .json or .toml suffix")
        if section is not None:
            if section not in data:
                raise ValueError(f"config file {path} has no [{section}] table")
            data = data[section]
        return cls.from_dict(data, source=str(path))


@functools.lru_cache(maxsize=None)
def _spec() -> OptionSpec:
    # built on first use: the dataclass must exist before its fields can be read
    return spec_from(TrainConfig)
