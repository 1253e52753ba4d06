"""Stage 1 of a run: the VQ-VAE of ``[stage1]``, trained on the clips (or reused from
another run).

Example:
    >>> stage1_arguments({"stage1": {"train": {"max_steps": 5, "lr": 0.001}}}, False, None)
    ({'max_steps': 5}, {'lr': 0.001, 'progress': False})
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Callable, Mapping, Optional

import torch

from flowkit_motion.method.resume import stop_if_interrupted
from flowkit_motion.method.schema import STAGE1_ARGS, ConfigError
from flowkit_motion.vqvae.train import train_vqvae


def stage1_arguments(
    cfg: Mapping[str, Any], progress: Optional[bool], device: Optional[str]
) -> tuple[dict[str, Any], dict[str, Any]]:
    """``[stage1.train]`` split into train_vqvae's own arguments and TrainConfig fields.

    Example:
        >>> stage1_arguments({"stage1": {"train": {"max_steps": 5, "lr": 0.001}}}, False, None)
        ({'max_steps': 5}, {'lr': 0.001, 'progress': False})
    """
    s1 = cfg["stage1"]
    args = {k: v for k, v in s1["train"].items() if k in STAGE1_ARGS}
    train_options = {k: v for k, v in s1["train"].items() if k not in STAGE1_ARGS}
    train_options["progress"] = progress
    if device is not None:
        train_options["device"] = device
    return args, train_options


def stage1_compatible(cfg: Mapping[str, Any], source_cfg: Mapping[str, Any], source: Path) -> None:
    """Refuse to reuse a VQ-VAE trained on other data or windows (message names the key)."""
    for key in ("name", "window", "split"):
        if cfg["data"][key] != source_cfg["data"][key]:
            raise ConfigError(
                f"incompatible --stage1-from {source}: its data.{key} is {source_cfg['data'][key]!r}, "
                f"this config has {cfg['data'][key]!r}"
            )


def train_stage1(
    cfg: Mapping[str, Any],
    clips: Any,
    folder: Path,
    progress: Optional[bool],
    device: Optional[str],
    log: Callable[[str], None],
    test: Any = None,
    resume: bool = False,
    resume_command: Optional[str] = None,
) -> tuple[torch.nn.Module, dict[str, Any]]:
    """Train the VQ-VAE of ``[stage1]`` on ``clips`` with :func:`flowkit_motion.vqvae.train.train_vqvae`.

    Writes the VQ-VAE checkpoint into ``folder``; returns (model in eval mode, measured numbers).

    Raises:
        RunInterrupted: SIGINT/SIGTERM stopped the training (its checkpoint is saved).
    """
    s1 = cfg["stage1"]
    args, train_options = stage1_arguments(cfg, progress, device)
    result = train_vqvae(
        clips,
        s1["preset"],
        test=test,
        run_dir=folder,
        frames=cfg["data"]["window"],
        seed=cfg["data"]["seed"],
        train_options=train_options,
        resume=resume,
        resume_command=resume_command,
        **args,
        **s1["model"],
    )
    stop_if_interrupted(result.train_result, "stage 1", folder.parent, resume_command)
    metrics = dict(result.metrics)
    if "test_mpjpe_mm" in metrics:
        log(f"stage 1: test MPJPE {metrics['test_mpjpe_mm']:.1f} mm after {int(metrics.get('steps', 0))} steps")
    return result.model, metrics


__all__ = ["stage1_arguments", "stage1_compatible", "train_stage1"]
