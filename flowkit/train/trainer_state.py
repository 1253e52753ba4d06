"""Checkpointing of a :class:`flowkit.train.trainer.Trainer`: what it saves, restoring it, writing it.

A checkpoint holds everything a bitwise resumption needs: weights, EMA, optimizer,
scheduler, scaler, every global and objective generator, the position in the data and
the training clock. These functions read and set the trainer's state directly (they are
its checkpointing half, kept apart from the loop); the file format itself is
:mod:`flowkit.train.checkpoint`'s.
"""

from __future__ import annotations

import math
import os
import random
import shutil
import sys
from pathlib import Path
from typing import Any

import numpy as np
import torch

import flowkit
from flowkit.fileio import fsync_dir
from flowkit.train.checkpoint import (
    CheckpointMismatchError,
    checkpoint_name,
    compare_state_dicts,
    latest_valid_checkpoint,
    list_checkpoints,
    model_signature,
    save_checkpoint,
)
from flowkit.train.config import ADDED_FIELDS, RESUMABLE_CHANGES
from flowkit.train.data import Position, derive_seed


def capture(trainer: Any) -> dict[str, Any]:
    """Everything a bitwise resumption of ``trainer`` needs (tensors and plain values only)."""
    np_state = np.random.get_state()
    py_state = random.getstate()
    return {
        "step": trainer.step,
        "epoch": trainer.position.epoch,
        "position": {"epoch": trainer.position.epoch, "index": trainer.position.index},
        "world_size": trainer.world_size,
        "model": trainer.model.state_dict(),
        "ema": trainer._ema.state_dict(),
        "optimizer": trainer.optimizer.state_dict(),
        "scheduler": trainer.scheduler.state_dict() if trainer.scheduler is not None else None,
        "scaler": trainer._scaler.state_dict() if trainer._scaler is not None else None,
        "rng": {
            "torch": torch.get_rng_state(),
            "cuda": torch.cuda.get_rng_state_all() if trainer.device.type == "cuda" else [],
            "numpy": {
                "keys": torch.from_numpy(np_state[1].astype(np.int64)),
                "pos": int(np_state[2]),
                "has_gauss": int(np_state[3]),
                "cached_gaussian": float(np_state[4]),
            },
            "python": {
                "version": int(py_state[0]),
                "state": torch.tensor(list(py_state[1]), dtype=torch.int64),
                "gauss_next": py_state[2],
            },
        },
        "generators": {"objective": trainer._objective_gen.get_state()},
        "config": trainer.config.to_dict(),
        "model_signature": model_signature(trainer.model.state_dict()),
        "best": trainer._best,
        "train_seconds": trainer.train_seconds,
        "versions": {"flowkit": getattr(flowkit, "__version__", None), "torch": str(torch.__version__)},
    }


def restore(trainer: Any, state: dict[str, Any], source: str = "checkpoint") -> None:
    """Restore a :func:`capture` into ``trainer`` after checking model keys/shapes and config.

    Raises:
        CheckpointMismatchError: naming mismatched model keys or config fields.
    """
    problems = compare_state_dicts(state["model_signature"], trainer.model.state_dict())
    if problems:
        raise CheckpointMismatchError(f"{source} is from another model: {problems}")
    saved, now = {**ADDED_FIELDS, **state["config"]}, trainer.config.to_dict()
    diff = [
        f"{k} (checkpoint {saved.get(k)!r}, now {now.get(k)!r})"
        for k in sorted(set(saved) | set(now))
        if k not in RESUMABLE_CHANGES and saved.get(k) != now.get(k)
    ]
    if diff:
        raise CheckpointMismatchError(f"{source} was written with another config; mismatched keys: {', '.join(diff)}")
    trainer.model.load_state_dict(state["model"])
    trainer._ema.load_state_dict(state["ema"])
    trainer.optimizer.load_state_dict(state["optimizer"])
    if trainer.scheduler is not None and state.get("scheduler") is not None:
        trainer.scheduler.load_state_dict(state["scheduler"])
    if trainer._scaler is not None and state.get("scaler") is not None:
        trainer._scaler.load_state_dict(state["scaler"])
    trainer.step = int(state["step"])
    trainer.position = Position(int(state["position"]["epoch"]), int(state["position"]["index"]))
    trainer._best = state.get("best")
    trainer._train_s_before = float(state.get("train_seconds", 0.0))  # absent in older checkpoints
    rng = state["rng"]
    if trainer.rank == 0 and int(state.get("world_size", 1)) == trainer.world_size:
        torch.set_rng_state(rng["torch"])
        if trainer.device.type == "cuda" and rng["cuda"]:
            torch.cuda.set_rng_state_all(rng["cuda"])
        n = rng["numpy"]
        np.random.set_state(
            ("MT19937", n["keys"].numpy().astype(np.uint32), n["pos"], n["has_gauss"], n["cached_gaussian"])
        )
        p = rng["python"]
        random.setstate((p["version"], tuple(int(v) for v in p["state"].tolist()), p["gauss_next"]))
        trainer._objective_gen.set_state(state["generators"]["objective"])
    else:
        # other ranks (and other world sizes) get fresh, still seeded, global streams
        seed_globals(derive_seed(trainer.config.seed, 4, trainer.rank, trainer.step))


def resume(trainer: Any, ckpt_dir: Path) -> bool:
    """Load the newest valid checkpoint of ``ckpt_dir`` into ``trainer``; False when there is none."""
    found = latest_valid_checkpoint(ckpt_dir, quarantine_bad=trainer.is_main)
    if trainer.world_size > 1:
        torch.distributed.barrier()  # rank 0 may have renamed corrupt files meanwhile
    if found is None:
        if trainer.is_main:
            print(f"flowkit: no valid checkpoint in {ckpt_dir}; starting from step 0", file=sys.stderr)
        return False
    path, state = found
    restore(trainer, state, source=f"checkpoint {path}")
    trainer._last_ckpt = path
    if trainer.is_main:
        print(f"flowkit: resuming from {path} (step {trainer.step})", file=sys.stderr)
    return True


def write(trainer: Any, metrics: dict[str, float]) -> None:
    """Write ``trainer``'s checkpoint of this step (rank 0), ``best.pt`` and the pruning of old ones."""
    ckpt_dir = trainer.checkpoint_dir
    if ckpt_dir is None:
        return
    if trainer.is_main:
        cfg = trainer.config
        if trainer.evaluate is not None:
            metrics = {**metrics, **{k: float(v) for k, v in trainer.evaluate(trainer).items()}}
        new_best = False
        if cfg.best_metric is not None:
            if cfg.best_metric not in metrics:
                raise ValueError(f"best_metric {cfg.best_metric!r} is not among the metrics {sorted(metrics)}")
            value = metrics[cfg.best_metric]
            if math.isfinite(value) and (
                trainer._best is None
                or (value < trainer._best["value"] if cfg.best_mode == "min" else value > trainer._best["value"])
            ):
                trainer._best = {"metric": cfg.best_metric, "value": value, "step": trainer.step}
                new_best = True
        state = capture(trainer)
        state["metrics"] = metrics
        path = save_checkpoint(state, ckpt_dir / checkpoint_name(trainer.step))
        trainer._last_ckpt = path
        if new_best:
            link_atomic(path, ckpt_dir / "best.pt")
        for _, old in list_checkpoints(ckpt_dir)[cfg.keep_last :]:
            old.unlink()
        fsync_dir(ckpt_dir)
    else:
        trainer._last_ckpt = ckpt_dir / checkpoint_name(trainer.step)


def seed_globals(seed: int) -> None:
    """Seed torch's, numpy's and Python's global generators."""
    torch.manual_seed(seed)
    np.random.seed(seed % 2**32)
    random.seed(seed)


def link_atomic(src: Path, dst: Path) -> None:
    """Point ``dst`` at ``src``'s content: a hard link (no copy) renamed into place."""
    tmp = dst.with_name(f".{dst.name}.{os.getpid()}.tmp")
    if tmp.exists():
        tmp.unlink()
    try:
        os.link(src, tmp)
    except OSError:
        shutil.copyfile(src, tmp)
    os.replace(tmp, dst)


def remove_stale_temps(folder: Path) -> None:
    """Delete temp files a killed save left behind (never a finished checkpoint)."""
    for p in folder.glob(".*.tmp*"):
        p.unlink()
