"""The training engine: one loop for the VQ-VAE, the latent drift and every baseline.

What it promises (each has a test in tests/core/train):
- deterministic: batches, noise and objective draws are functions of (seed, step);
  under ``torchrun`` every rank draws the one-process numbers of its rows, so N ranks
  train the one-process model to float rounding; a run killed at any moment and
  resumed ends with bitwise the same weights as an uninterrupted run on CPU;
- checkpoints are atomic, checksummed, loaded with ``weights_only=True``; a corrupt one
  is reported and skipped for the previous one; one from another model or config is
  refused naming the differences;
- a NaN/inf loss stops the run naming the step, with the last good checkpoint intact;
- SIGINT/SIGTERM finish the step, checkpoint, and print how to resume;
- the same code runs under ``torchrun`` with DistributedDataParallel.
"""

from __future__ import annotations

import math
import os
import sys
import time
import warnings
from pathlib import Path
from typing import Any, Callable, Optional, Sequence, Union

import numpy as np
import torch
from tqdm.auto import tqdm

from flowkit.devices import resolve_device
from flowkit.progress import Progress, lines_wanted
from flowkit.rng import RankGenerator
from flowkit.train import distributed, interrupt, trainer_state
from flowkit.train.checkpoint import list_checkpoints
from flowkit.train.config import TrainConfig
from flowkit.train.data import (
    OBJECTIVE,
    BatchSource,
    Position,
    close_stream,
    derive_seed,
    iterable_batches,
    stream_batches,
    to_device,
    with_positions,
)
from flowkit.train.ema import EMA
from flowkit.train.metrics_csv import MetricsCSV
from flowkit.train.pool import check_pool, pooled_batches
from flowkit.train.result import TrainResult
from flowkit.train.rundir import RunLog, prepare, truncate_metrics
from flowkit.train.schedule import lr_factor
from flowkit.types import LossOutput

Objective = Callable[[torch.nn.Module, Any, Optional[torch.Generator]], Union[LossOutput, torch.Tensor]]


class NonFiniteLossError(RuntimeError):
    """The loss (or gradient norm) became NaN or inf; the message names the step."""


Hook = Callable[["Trainer"], None]


class Trainer:
    """Train ``model`` on ``objective`` over ``data``.

    Args:
        model: the network (an ``nn.Module``); moved to the configured device.
        objective: ``objective(model, batch, generator) -> LossOutput`` (or a scalar
            tensor); e.g. ``flowkit.objectives.build("derode")``.
        data: a tensor, a tuple of tensors (e.g. ``(z0, labels)``), a TensorDataset or
            a map-style Dataset (the trainer batches, shuffles and shards it itself,
            resumably), or any iterable of ready batches (passed through; bitwise
            resumption then needs an iterable that repeats its order).
        config: the :class:`TrainConfig`.
        coupler: e.g. ``flowkit.couplers.build("exact_ot")``. With one, each batch is
            z0 or (z0, labels); the trainer draws z1 ~ N(0, I), couples (within labels)
            and passes a :class:`flowkit.types.Batch`. Without one, batches go to the
            objective as they are.
        run_dir: folder for config, logs and checkpoints; None = nothing written (and
            no resumption).
        optimizer: an optimizer over ``model``'s parameters; default from the config.
        scheduler: a torch LR scheduler stepped once per step; default: the config's
            schedule applied to the optimizer's initial learning rates.
        evaluate: optional ``evaluate(trainer) -> dict[str, float]`` called at every
            checkpoint on rank 0 (its metrics can be the ``best_metric``).
        resume_command: the command line printed after an interrupt (default: this
            process's command line with ``--resume`` appended).
        hooks: callables ``hook(trainer)`` run on rank 0 after every optimizer step (after
            that step's logging and checkpoint), e.g.
            :class:`flowkit.train.hooks.EMASnapshots`. The training clock
            :attr:`train_seconds` stops while they run, so a hook may evaluate, sample or
            write files without inflating the measured training time.
        stage: the name progress lines give this training where stdout is not a terminal
            (:mod:`flowkit.progress`; ``config.progress=False`` silences them).

    Example:
        >>> import torch
        >>> net = torch.nn.Linear(2, 2)
        >>> x = torch.randn(64, 2)
        >>> mse = lambda model, batch, g: ((model(batch) - batch) ** 2).mean()
        >>> cfg = TrainConfig(max_steps=5, batch_size=16, device="cpu", progress=False)
        >>> Trainer(net, mse, x, cfg).fit().steps
        5
    """

    def __init__(
        self,
        model: torch.nn.Module,
        objective: Objective,
        data: Any,
        config: Optional[TrainConfig] = None,
        coupler: Any = None,
        run_dir: Union[str, os.PathLike, None] = None,
        optimizer: Optional[torch.optim.Optimizer] = None,
        scheduler: Any = None,
        evaluate: Optional[Callable[["Trainer"], dict[str, float]]] = None,
        resume_command: Optional[str] = None,
        hooks: Sequence[Hook] = (),
        stage: str = "training",
    ) -> None:
        if config is None:
            config = TrainConfig()
        if not isinstance(config, TrainConfig):
            raise TypeError(f"config must be a TrainConfig, got {type(config).__name__}")
        if not isinstance(model, torch.nn.Module):
            raise TypeError(f"model must be a torch.nn.Module, got {type(model).__name__}")
        if not callable(objective):
            raise TypeError(f"objective must be callable(model, batch, generator), got {type(objective).__name__}")
        self.config = config
        self.objective = objective
        self.coupler = coupler
        self.evaluate = evaluate
        self.resume_command = resume_command
        self.stage = stage
        self.hooks = tuple(hooks)
        for i, hook in enumerate(self.hooks):
            if not callable(hook):
                raise TypeError(f"hooks[{i}] must be callable(trainer), got {type(hook).__name__}")
        self.run_dir = Path(run_dir) if run_dir is not None else None

        asked = resolve_device(config.device)  # a device this machine lacks: ValueError naming it
        device_type = asked.type
        self.rank, self.world_size, local_rank = distributed.setup(device_type)
        if self.world_size > 1 and getattr(coupler, "global_batch", False):
            # every rank here already couples the whole global batch (flowkit.train.data)
            raise ValueError(
                "coupler option global_batch=True gathers every rank's share, but the Trainer already couples "
                "the whole global batch on each rank: build the coupler without global_batch"
            )
        self.device = distributed.rank_device(asked, self.world_size, local_rank)
        self.is_main = self.rank == 0

        self.model = model.to(self.device)
        self._ema = EMA(self.model, config.ema_decay, config.ema_warmup)
        self._wrapped = distributed.wrap(self.model, self.device, self.world_size, local_rank)
        self.optimizer = optimizer if optimizer is not None else self._build_optimizer()
        self.scheduler = scheduler
        self._base_lrs = [g["lr"] for g in self.optimizer.param_groups]

        self._amp_dtype: Optional[torch.dtype] = None
        if config.mixed_precision != "no":
            if device_type == "cuda":
                self._amp_dtype = torch.bfloat16 if config.mixed_precision == "bf16" else torch.float16
            else:
                warnings.warn("mixed_precision is applied on CUDA only; this CPU run stays in float32", stacklevel=2)
        self._scaler = torch.amp.GradScaler("cuda") if self._amp_dtype is torch.float16 else None

        # map-style data: the trainer owns order and sharding; else pass batches through
        self._source: Optional[BatchSource] = None
        self._iterable = None
        try:
            self._source = BatchSource(
                data,
                config.batch_size,
                drop_last=config.drop_last,
                shuffle=config.shuffle,
                seed=config.seed,
                rank=self.rank,
                world_size=self.world_size,
                coupler=coupler,
            )
        except TypeError:
            if not hasattr(data, "__iter__"):
                raise TypeError(
                    f"data must be a tensor, tuple of tensors,"
                    f" Dataset or iterable of batches, got {type(data).__name__}"
                ) from None
            self._iterable = data
        check_pool(config.pool_steps, coupler, self._iterable)
        self.steps_per_epoch = self._source.steps_per_epoch if self._source is not None else None
        self.total_steps = config.total_steps(self.steps_per_epoch)

        self.step = 0
        self.position = Position()
        self._best: Optional[dict[str, Any]] = None
        self._last_ckpt: Optional[Path] = None
        self._stop_signal: Optional[int] = None
        # under DDP the objective's per-row draws come from the one-process stream (see
        # flowkit.rng), so N ranks train the model one process trains
        self._objective_gen = (
            RankGenerator(self.device, self.rank, self.world_size)
            if self.world_size > 1
            else torch.Generator(device=self.device)
        )
        # the training clock: seconds before this fit call (restored from a checkpoint),
        # the start of this call's clock, and the hook time to leave out of it
        self._train_s_before = 0.0
        self._clock_start: Optional[float] = None
        self._hook_s = 0.0

    # -- public helpers -------------------------------------------------------------
    @property
    def ema_model(self) -> torch.nn.Module:
        """The EMA weights in a copy of the model (eval mode): use it for sampling."""
        return self._ema.model

    @property
    def train_seconds(self) -> float:
        """Seconds spent training so far: over every ``fit`` call of this run (a resumed run
        continues the clock of its checkpoint), leaving out the time spent in ``hooks``.

        Everything else counts: steps, coupling, logging, checkpoints (and a resumed run's
        steps after its last checkpoint are counted again, as they are trained again).
        """
        if self._clock_start is None:
            return self._train_s_before
        return self._train_s_before + (time.perf_counter() - self._clock_start) - self._hook_s

    @property
    def checkpoint_dir(self) -> Optional[Path]:
        return None if self.run_dir is None else self.run_dir / "checkpoints"

    def _build_optimizer(self) -> torch.optim.Optimizer:
        c = self.config
        params = [p for p in self.model.parameters() if p.requires_grad]
        if not params:
            raise ValueError("model has no trainable parameters")
        if c.optimizer == "adam":
            return torch.optim.Adam(params, lr=c.lr, betas=c.betas, weight_decay=c.weight_decay)
        if c.optimizer == "adamw":
            return torch.optim.AdamW(params, lr=c.lr, betas=c.betas, weight_decay=c.weight_decay)
        return torch.optim.SGD(params, lr=c.lr, momentum=c.momentum, weight_decay=c.weight_decay)

    # -- the loop -------------------------------------------------------------------
    def fit(self, resume: bool = False) -> TrainResult:
        """Train to ``total_steps``; with ``resume`` continue from the newest valid checkpoint.

        Returns:
            A :class:`TrainResult` (``interrupted`` is True after SIGINT/SIGTERM).

        Raises:
            NonFiniteLossError: the loss became NaN/inf (message names the step).
            CheckpointMismatchError: the checkpoint is from another model or config.
            ValueError: ``run_dir`` holds checkpoints and ``resume`` is False.
        """
        t_start = time.perf_counter()
        cfg = self.config
        ckpt_dir = self.checkpoint_dir
        resumed = False
        if resume:
            if ckpt_dir is None:
                raise ValueError("resume=True needs a run_dir")
            resumed = trainer_state.resume(self, ckpt_dir)
        elif ckpt_dir is not None and list_checkpoints(ckpt_dir):
            raise ValueError(
                f"run_dir {self.run_dir} already holds checkpoints; pass resume=True to continue it "
                "or choose another folder"
            )
        if not resumed:
            trainer_state.seed_globals(cfg.seed if self.rank == 0 else derive_seed(cfg.seed, 4, self.rank))
            self._train_s_before = 0.0
        self._clock_start, self._hook_s = t_start, 0.0
        log: Optional[RunLog] = None
        csv_log: Optional[MetricsCSV] = None
        if self.run_dir is not None and self.is_main:
            prepare(self.run_dir, cfg, resumed)
            trainer_state.remove_stale_temps(self.run_dir / "checkpoints")
            # lines logged after the checkpoint we restart from are logged again
            truncate_metrics(self.run_dir / "metrics.jsonl", self.step)
            log = RunLog(self.run_dir, cfg.tensorboard)
            csv_log = MetricsCSV(self.run_dir / "metrics.csv", self.step)

        batches = self._batches()
        bar = self._progress_bar()
        # plain lines where stdout is no terminal (CI logs, nohup): see flowkit.progress
        lines = Progress(
            self.stage, self.total_steps, initial=self.step, enabled=self.is_main and lines_wanted(cfg.progress)
        )
        handlers = interrupt.install_stop_handlers(self)
        interval: dict[str, list[float]] = {}
        since_ckpt: dict[str, list[float]] = {}
        last_metrics: dict[str, float] = {}
        t_interval, steps_interval = time.perf_counter(), 0
        interrupted = False
        try:
            while self.step < self.total_steps:
                position, batch = next(batches)
                self.position = position  # the batch in use (its epoch drives the schedule)
                loss_value, metrics, stop = self._train_step(batch)
                if self.world_size == 1:
                    stop = stop or self._stop_signal is not None  # a signal during backward
                self.position = self._next_position(position)
                self.step += 1
                steps_interval += 1
                for k, v in metrics.items():
                    interval.setdefault(k, []).append(v)
                    since_ckpt.setdefault(k, []).append(v)
                if self.step % cfg.log_every == 0 or self.step == self.total_steps or stop:
                    now = time.perf_counter()
                    last_metrics = {k: float(np.mean(v)) for k, v in interval.items()}
                    record = {
                        "step": self.step,
                        "epoch": self._epochs_done(),
                        "lr": self.optimizer.param_groups[0]["lr"],
                        **last_metrics,
                        "steps_per_s": steps_interval / max(now - t_interval, 1e-9),
                        "wall_s": now - t_start,
                    }
                    if log is not None:
                        log.write(record)
                        csv_log.write(record)
                    if bar is not None:
                        bar.set_postfix(loss=f"{last_metrics.get('loss', float('nan')):.4g}", lr=f"{record['lr']:.3g}")
                    interval, t_interval, steps_interval = {}, now, 0
                if bar is not None:
                    bar.update(1)
                lines.update(1, **{k: v for k, v in last_metrics.items() if k == "loss"})
                if (
                    stop
                    or self.step == self.total_steps
                    or (cfg.checkpoint_every and self.step % cfg.checkpoint_every == 0)
                ):
                    trainer_state.write(self, {k: float(np.mean(v)) for k, v in since_ckpt.items()})
                    since_ckpt = {}
                if self.hooks and self.is_main:
                    self._run_hooks()
                if stop:
                    interrupted = True
                    interrupt.print_resume_hint(self)
                    break
        finally:
            interrupt.restore_handlers(handlers)
            close_stream(batches)
            lines.close()
            if bar is not None:
                bar.close()
            if log is not None:
                log.close()
                csv_log.close()
        if self.world_size > 1:
            torch.distributed.barrier()
        if not last_metrics and interval:
            last_metrics = {k: float(np.mean(v)) for k, v in interval.items()}
        return TrainResult(
            steps=self.step,
            epochs=self._epochs_done(),
            final_loss=last_metrics.get("loss", float("nan")),
            wall_seconds=time.perf_counter() - t_start,
            last_checkpoint=self._last_ckpt,
            best_checkpoint=(ckpt_dir / "best.pt") if (ckpt_dir is not None and self._best is not None) else None,
            run_dir=self.run_dir,
            interrupted=interrupted,
            metrics=last_metrics,
            stop_signal=self._stop_signal if interrupted else None,
            train_seconds=self.train_seconds,
            hook_seconds=self._hook_s,
        )

    def _run_hooks(self) -> None:
        t0 = time.perf_counter()
        try:
            for hook in self.hooks:
                hook(self)
        finally:
            self._hook_s += time.perf_counter() - t0

    def _train_step(self, batch: Any) -> tuple[float, dict[str, float], bool]:
        cfg = self.config
        batch = to_device(batch, self.device)
        epoch = self.position.epoch
        factor = None
        if self.scheduler is None:
            factor = lr_factor(cfg, self.step, epoch, self.total_steps)
            for g, base in zip(self.optimizer.param_groups, self._base_lrs):
                g["lr"] = base * factor
        self._wrapped.train()
        self._seed_objective_generator(self.step)
        if isinstance(self._objective_gen, RankGenerator):
            # a plain iterable's batches are each rank's own; so are unequal slices
            self._objective_gen.sliced = self._source is not None and self._source.equal_slices(self.position.index)
        if self._amp_dtype is not None:
            with torch.autocast(device_type="cuda", dtype=self._amp_dtype):
                out = self.objective(self._wrapped, batch, self._objective_gen)
        else:
            out = self.objective(self._wrapped, batch, self._objective_gen)
        loss, metrics = _split_output(out)
        loss_value = float(loss.detach())
        bad, stop = distributed.any_flags(
            [not math.isfinite(loss_value), self._stop_signal is not None], self.world_size, self.device
        )
        if bad:
            self._raise_nonfinite("loss", loss_value)
        self.optimizer.zero_grad(set_to_none=True)
        if self._scaler is not None:
            self._scaler.scale(loss).backward()
        else:
            loss.backward()
        if cfg.grad_clip is not None:
            if self._scaler is not None:
                self._scaler.unscale_(self.optimizer)
            norm = float(torch.nn.utils.clip_grad_norm_(self.model.parameters(), cfg.grad_clip))
            metrics["grad_norm"] = norm
            # with fp16 the scaler skips steps with inf gradients by design
            if self._scaler is None and not math.isfinite(norm):
                self._raise_nonfinite("gradient norm", norm)
        if self._scaler is not None:
            self._scaler.step(self.optimizer)
            self._scaler.update()
        else:
            self.optimizer.step()
        if self.scheduler is not None:
            self.scheduler.step()
        self._ema.update(self.model, self.step)
        metrics["loss"] = loss_value
        return loss_value, metrics, stop

    def _seed_objective_generator(self, step: int) -> None:
        seed = derive_seed(self.config.seed, OBJECTIVE, step, 0)
        if isinstance(self._objective_gen, RankGenerator):
            self._objective_gen.global_stream.manual_seed(seed)
            # the rank's own stream (direct torch.rand calls of an objective) gets a key of
            # its own: rank 0's must not repeat the global stream's numbers
            seed = derive_seed(self.config.seed, OBJECTIVE, step, self.rank, self.world_size)
        self._objective_gen.manual_seed(seed)

    def _raise_nonfinite(self, what: str, value: float) -> None:
        last = self._last_ckpt if self._last_ckpt is not None else "none written yet"
        raise NonFiniteLossError(
            f"{what} is {value} at step {self.step + 1} (epoch {self.position.epoch}, after {self.step} "
            f"completed steps); training stopped and nothing was saved for this step. Last good checkpoint: {last}"
        )

    # -- data -------------------------------------------------------------------------
    def _batches(self):
        cfg = self.config
        if self._source is None:
            return iterable_batches(self._iterable, self.position, self.coupler, cfg.seed, self.rank)
        if not cfg.prefetch_coupling:
            mode = "inline"
        elif cfg.coupling_workers == 0 or not self._source.on_cpu:
            mode = "thread"  # (forked workers cannot touch CUDA tensors)
        else:
            mode = "process"
        spe = self._source.steps_per_epoch
        start = Position(self.step // spe, self.step % spe)
        loader_seed = derive_seed(cfg.seed, 5, self.rank)
        if cfg.pool_steps > 1:
            stream = pooled_batches(self._source, cfg.pool_steps, self.step, mode, cfg.coupling_workers, loader_seed)
        else:
            stream = stream_batches(self._source, start, mode, cfg.coupling_workers, loader_seed)
        return with_positions(stream, start, spe)

    def _next_position(self, used: Position) -> Position:
        if self.steps_per_epoch is not None and used.index + 1 == self.steps_per_epoch:
            return Position(used.epoch + 1, 0)
        return Position(used.epoch, used.index + 1)

    def _epochs_done(self) -> Optional[float]:
        if self.steps_per_epoch is None:
            return None
        return self.step / self.steps_per_epoch

    # -- checkpoints ------------------------------------------------------------------
    # -- global RNGs, progress, signals --------------------------------------------------
    def _progress_bar(self):
        show = self.config.progress
        if show is None:
            show = sys.stderr.isatty()
        if not show or not self.is_main:
            return None
        return tqdm(total=self.total_steps, initial=self.step, unit="step", dynamic_ncols=True)


# -- small helpers ----------------------------------------------------------------------
def _split_output(out: Any) -> tuple[torch.Tensor, dict[str, float]]:
    if isinstance(out, LossOutput):
        loss, metrics = out.loss, {k: float(v) for k, v in out.metrics.items()}
    elif isinstance(out, torch.Tensor):
        loss, metrics = out, {}
    else:
        raise TypeError(f"objective must return a LossOutput or a scalar tensor, got {type(out).__name__}")
    if not isinstance(loss, torch.Tensor) or loss.numel() != 1:
        raise ValueError(f"objective loss must be a scalar tensor, got shape {tuple(getattr(loss, 'shape', ()))}")
    return loss.reshape(()), metrics
