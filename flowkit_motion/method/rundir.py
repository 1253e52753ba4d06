"""The run folder: the one module that writes it and reads it, so its file names live here only.

A run folder written by :func:`flowkit_motion.method.train.train_run`::

    RUN/config.toml        the resolved method config (profile, overrides, "auto" values filled in)
    RUN/meta.json          labels, skeleton, shapes, wall times, final losses, the settings each
                           stage's trainer ran with; "complete": true once both stages finished
    RUN/stage1/vqvae.pt    the VQ-VAE
    RUN/stage1/...         stage-1 trainer checkpoints and metrics
    RUN/stage2/model.pt    EMA weights of the stage-2 network + latent normalisation
    RUN/stage2/...         stage-2 trainer checkpoints and metrics

flowkit's Trainer writes its own ``config.toml`` (a ``TrainConfig``, another schema) into each
stage folder; :func:`fold_trainer_config` moves it into ``meta.json`` once the stage is done,
so a finished run holds one config. Folders written before that (three ``config.toml`` files,
``stage1.profile`` instead of ``stage1.preset``) still load: only ``RUN/config.toml`` is read.

Example:
    >>> import tempfile, pathlib
    >>> run = pathlib.Path(tempfile.mkdtemp())
    >>> _ = write_meta(run, {"complete": True, "label_names": ["walk"]})
    >>> read_meta(run)["label_names"]
    ['walk']
"""
from __future__ import annotations

import json
import os
import shutil
from pathlib import Path
from typing import Any, Mapping, Optional, Union

from flowkit_motion.method.config import read_toml, save_config, upgrade_config
from flowkit_motion.vqvae.train import CHECKPOINT_FILE

PathLike = Union[str, "os.PathLike[str]"]

CONFIG_FILE = "config.toml"
META_FILE = "meta.json"
STAGE1_DIR = "stage1"
STAGE2_DIR = "stage2"
STAGE1_FILE = Path(STAGE1_DIR) / CHECKPOINT_FILE
STAGE2_FILE = Path(STAGE2_DIR) / "model.pt"
# what flowkit's Trainer writes into the folder it trains in
TRAINER_CONFIG_FILE = "config.toml"


def is_run(folder: PathLike) -> bool:
    """True when ``folder`` holds a run's config or meta file (complete or not)."""
    folder = Path(folder)
    return (folder / CONFIG_FILE).is_file() or (folder / META_FILE).is_file()


def prepare(out: PathLike, overwrite: bool) -> Path:
    """Create the run folder ``out`` (empty), replacing an old run only with ``overwrite``.

    Raises:
        ValueError: ``out`` is not empty and ``overwrite`` is False, or it is not a run folder.
    """
    out = Path(out)
    if out.exists() and any(out.iterdir()):
        if not overwrite:
            raise ValueError(f"run folder {out} exists and is not empty; pass --overwrite or choose another --out")
        if not is_run(out):
            raise ValueError(f"refusing to overwrite {out}: it is not a flowkit_motion run folder")
        shutil.rmtree(out)
    out.mkdir(parents=True, exist_ok=True)
    return out


def write_config(run_dir: PathLike, cfg: Mapping[str, Any]) -> Path:
    """Write the resolved config of the run (atomically)."""
    return save_config(cfg, Path(run_dir) / CONFIG_FILE)


def read_run_config(run_dir: PathLike) -> dict[str, Any]:
    """The resolved config saved in a run folder (old key names upgraded).

    Raises:
        FileNotFoundError: the folder or its config.toml is missing (message names it).
    """
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise FileNotFoundError(f"run folder {run_dir} does not exist")
    path = run_dir / CONFIG_FILE
    if not path.is_file():
        raise FileNotFoundError(f"{run_dir} is not a flowkit_motion run: {CONFIG_FILE} is missing")
    return upgrade_config(read_toml(path), warn=False)


def write_meta(run_dir: PathLike, meta: Mapping[str, Any]) -> Path:
    """Write ``meta.json`` (atomically); ``"complete": true`` marks a finished run."""
    from flowkit.fileio import atomic_write_json

    return atomic_write_json(Path(run_dir) / META_FILE, dict(meta))


def read_meta(run_dir: PathLike, complete: bool = True) -> dict[str, Any]:
    """The run's ``meta.json``.

    Args:
        run_dir: the run folder.
        complete: refuse a run whose training did not finish.

    Raises:
        FileNotFoundError: no meta.json; ValueError: an incomplete run (with ``complete``).
    """
    path = Path(run_dir) / META_FILE
    if not path.is_file():
        raise FileNotFoundError(f"{run_dir} is not a complete flowkit_motion run: {META_FILE} is missing")
    meta = json.loads(path.read_text())
    if complete and not meta.get("complete"):
        raise ValueError(f"run {run_dir} is incomplete (training did not finish); train it again")
    return meta


def fold_trainer_config(stage_dir: PathLike) -> dict[str, Any]:
    """Remove the trainer's ``config.toml`` from a finished stage folder and return its settings.

    The caller records them in ``meta.json``; an absent file gives ``{}``.
    """
    path = Path(stage_dir) / TRAINER_CONFIG_FILE
    if not path.is_file():
        return {}
    settings = read_toml(path)
    path.unlink()
    return settings


def load_stage1(run_dir: PathLike, device: Any = None) -> Any:
    """The run's stage-1 VQ-VAE, in eval mode.

    Raises:
        FileNotFoundError: the checkpoint is missing (message names it).
    """
    from flowkit_motion.vqvae.train import load_vqvae

    path = Path(run_dir) / STAGE1_FILE
    if not path.is_file():
        raise FileNotFoundError(f"stage-1 checkpoint {path} is missing (was stage 1 trained?)")
    return load_vqvae(path, device=device or "cpu").eval()


def copy_stage1(source_run: PathLike, run_dir: PathLike) -> Path:
    """Copy another run's VQ-VAE into ``run_dir`` (runs sharing one latent space).

    Raises:
        FileNotFoundError: ``source_run`` has no VQ-VAE.
    """
    source = Path(source_run) / STAGE1_FILE
    if not source.is_file():
        raise FileNotFoundError(f"--stage1-from {source_run}: {STAGE1_FILE} is missing")
    target = Path(run_dir) / STAGE1_FILE
    target.parent.mkdir(parents=True, exist_ok=True)
    shutil.copy2(source, target)
    return target


def save_stage2(run_dir: PathLike, model: Any, latent_shape: Any, num_classes: Any,
                stats: Mapping[str, Any]) -> Path:
    """Write the stage-2 network (CPU weights), its latent shape, class count(s) and latent statistics."""
    import torch
    from flowkit.fileio import atomic_path

    path = Path(run_dir) / STAGE2_FILE
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path) as tmp:
        torch.save({"state_dict": model.state_dict(), "latent_shape": list(latent_shape), "num_classes": num_classes,
                    "stats": dict(stats)}, tmp)
    return path


def load_stage2(run_dir: PathLike) -> dict[str, Any]:
    """The stage-2 checkpoint: ``state_dict``, ``latent_shape``, ``num_classes``, ``stats``.

    Raises:
        FileNotFoundError: the checkpoint is missing (message names it).
    """
    import torch

    path = Path(run_dir) / STAGE2_FILE
    if not path.is_file():
        raise FileNotFoundError(f"stage-2 checkpoint {path} is missing (was stage 2 trained?)")
    return torch.load(path, map_location="cpu", weights_only=True)


__all__ = [
    "CONFIG_FILE", "META_FILE", "STAGE1_DIR", "STAGE1_FILE", "STAGE2_DIR", "STAGE2_FILE", "TRAINER_CONFIG_FILE",
    "copy_stage1", "fold_trainer_config", "is_run", "load_stage1", "load_stage2", "prepare", "read_meta",
    "read_run_config", "save_stage2", "write_config", "write_meta",
]
