"""The two-stage training driver behind ``flowkit-motion train``.

``train_run(cfg, out)`` writes a run folder (its files: :mod:`flowkit_motion.method.rundir`):
stage 1 trains the VQ-VAE (or copies one with ``stage1_from``), stage 2 extracts latents
and trains the flow on them, and ``meta.json`` is marked complete last.

Example:
    >>> from flowkit_motion.method.config import load_config
    >>> from flowkit_motion.method.train import train_run
    >>> cfg = load_config("dsdfm", profile="cpu-quick")          # doctest: +SKIP
    >>> train_run(cfg, "runs/dsdfm")                             # doctest: +SKIP
"""
from __future__ import annotations

import copy
import os
import platform
import time
from pathlib import Path
from typing import Any, Callable, Mapping, Optional

import numpy as np
import torch

from flowkit.devices import device_option, resolve_device
from flowkit_motion.data.skeletons import skeleton_ref as _skeleton_ref
from flowkit_motion.errors import RunInterrupted
from flowkit_motion.method import rundir
from flowkit_motion.method.config import STAGE1_ARGS, ConfigError
from flowkit_motion.method.latents import (
    LatentStats,
    extract_latents,
    resolve_auto_options,
    training_styles,
    training_windows,
)
from flowkit_motion.method.stage2 import condition_labels, num_classes_for, train_config, train_stage2


def load_clips(cfg: Mapping[str, Any], split: Optional[str] = None) -> Any:
    """The ``data`` section's clips (``split`` defaults to ``data.split``).

    Raises:
        ValueError: the split holds no clips.
    """
    from flowkit_motion.data import load_dataset
    from flowkit_motion.data.datasets import dataset_options

    data = cfg["data"]
    split = split or data["split"]
    clips = load_dataset(data["name"], split=split, root=data["root"] or None, **dataset_options(data))
    if len(clips) == 0:
        raise ValueError(f"dataset {data['name']!r} split {split!r} holds no clips: nothing to train on")
    return clips


def stage1_compatible(cfg: Mapping[str, Any], source_cfg: Mapping[str, Any], source: Path) -> None:
    """Refuse to reuse a VQ-VAE trained on other data or windows (message names the key)."""
    for key in ("name", "window", "split"):
        if cfg["data"][key] != source_cfg["data"][key]:
            raise ConfigError(
                f"incompatible --stage1-from {source}: its data.{key} is {source_cfg['data'][key]!r}, "
                f"this config has {cfg['data'][key]!r}"
            )


def fit_batch_to_data(cfg: dict[str, Any], stage: str, items: int, default: int,
                      log: Callable[[str], None]) -> Optional[dict[str, int]]:
    """Lower ``<stage>.train.batch_size`` to ``items`` when the data holds fewer items than one batch.

    With ``drop_last`` (the default) a batch larger than the data would give no step at
    all. The data's size is known only once it is loaded (skipped files, windows per
    clip), so it cannot be checked with the config; one full batch of all items is what
    such a small dataset can give. ``cfg`` is changed in place, so the run's
    ``config.toml`` records the batch size really used. Larger data is left as it is.

    Args:
        cfg: resolved config (changed in place).
        stage: "stage1" or "stage2".
        items: training items of the stage (windows, latents).
        default: the batch size used when the config sets none (the stage-1 preset's).
        log: where the note goes.

    Returns:
        ``{"configured": B, "used": items}`` when lowered (under torchrun ``items`` rounded
        down to a multiple of the process count), else None.

    Example:
        >>> cfg = {"stage2": {"train": {"batch_size": 64}}}
        >>> fit_batch_to_data(cfg, "stage2", 36, 64, log=print)
        stage 2: batch_size 64 is larger than the 36 training items; using batch_size 36 (one batch per epoch)
        {'configured': 64, 'used': 36}
        >>> cfg["stage2"]["train"]["batch_size"]
        36
    """
    section = cfg[stage].setdefault("train", {})
    batch = int(section.get("batch_size", default))
    # a global batch splits evenly over torchrun's processes; each computes the same size
    world = max(1, int(os.environ.get("WORLD_SIZE", "1") or 1))
    used = int(items) // world * world
    if batch <= items or not section.get("drop_last", True) or used == 0:
        return None  # too few items for the processes: the trainer's own error says so
    section["batch_size"] = used
    log(f"{stage[:5]} {stage[5:]}: batch_size {batch} is larger than the {items} training items; "
        f"using batch_size {used} (one batch per epoch)")
    return {"configured": batch, "used": used}


def train_stage1(
    cfg: Mapping[str, Any], clips: Any, folder: Path, progress: bool, device: Optional[str], log: Callable[[str], None],
    test: Any = None,
) -> tuple[torch.nn.Module, dict[str, Any]]:
    """Train the VQ-VAE of ``[stage1]`` on ``clips`` with :func:`flowkit_motion.vqvae.train.train_vqvae`.

    Writes the VQ-VAE checkpoint into ``folder``; returns (model in eval mode, measured numbers).
    """
    from flowkit_motion.vqvae.train import train_vqvae

    s1 = cfg["stage1"]
    args = {k: v for k, v in s1["train"].items() if k in STAGE1_ARGS}
    train_options = {k: v for k, v in s1["train"].items() if k not in STAGE1_ARGS}
    train_options["progress"] = progress
    if device is not None:
        train_options["device"] = device
    result = train_vqvae(
        clips, s1["preset"], test=test, run_dir=folder, frames=cfg["data"]["window"], seed=cfg["data"]["seed"],
        train_options=train_options, **args, **s1["model"],
    )
    _stop_if_interrupted(result.train_result, "stage 1", folder.parent)
    metrics = dict(result.metrics)
    if "test_mpjpe_mm" in metrics:
        log(f"stage 1: test MPJPE {metrics['test_mpjpe_mm']:.1f} mm after {int(metrics.get('steps', 0))} steps")
    return result.model, metrics


def train_run(
    cfg: Mapping[str, Any],
    out: str | os.PathLike,
    *,
    stage1_from: Optional[str | os.PathLike] = None,
    progress: bool = True,
    device: Optional[str] = None,
    overwrite: bool = False,
    clips: Any = None,
    log: Callable[[str], None] = print,
) -> Path:
    """Train both stages of ``cfg`` into the run folder ``out``.

    Args:
        cfg: a resolved config from :func:`flowkit_motion.method.config.load_config`.
        out: run folder to create.
        stage1_from: run folder whose VQ-VAE is reused (copied) instead of training one,
            so several stage-2 methods share one latent space.
        progress: progress bars.
        device: "cpu", "cuda" or "auto" for both stages (default: the configs'); see
            :func:`flowkit.devices.resolve_device`.
        overwrite: replace an existing run folder.
        clips: train on these :class:`flowkit_motion.data.MotionClips` instead of loading
            ``data.name`` / ``data.split`` (e.g. a subset; the run records their count).
        log: where progress lines go.

    Returns:
        The run folder.

    Raises:
        ValueError: empty dataset, existing folder, incompatible ``stage1_from``.
        FileNotFoundError: ``stage1_from`` is not a run.
    """
    cfg = copy.deepcopy(dict(cfg))
    out = Path(out)
    device = device_option(device)
    source_run = None
    if stage1_from is not None:
        source_run = Path(stage1_from)
        source_cfg = rundir.read_run_config(source_run)
        if not (source_run / rundir.STAGE1_FILE).is_file():
            raise FileNotFoundError(f"--stage1-from {source_run}: {rundir.STAGE1_FILE} is missing")
        stage1_compatible(cfg, source_cfg, source_run)
        cfg["stage1"] = copy.deepcopy(source_cfg["stage1"])  # the run records the VQ-VAE it really uses
    times: dict[str, float] = {}
    t0 = time.perf_counter()
    if clips is None:
        clips = load_clips(cfg)
    elif len(clips) == 0:
        raise ValueError("clips is empty: nothing to train on")
    times["data_s"] = time.perf_counter() - t0
    # the condition is checked on the clips before anything is trained or written
    styled = bool(getattr(clips, "style_names", None))
    num_classes_for(cfg, clips.label_names, list(clips.style_names) if styled else [])
    condition_labels(cfg, clips.labels, clips.styles if styled else None)
    rundir.prepare(out, overwrite)  # only after the inputs are known to be usable
    log(f"data: {len(clips)} {cfg['data']['split']} clips of {cfg['data']['name']} ({clips.skeleton.num_joints} joints)")
    skipped = [{"file": str(f), "reason": str(why)} for f, why in getattr(clips, "skipped", [])]
    for item in skipped:
        log(f"data: skipped {item['file']}: {item['reason']}")
    rundir.write_config(out, cfg)  # early, so a crashed run is identifiable

    # -- stage 1 --------------------------------------------------------------------------
    t0 = time.perf_counter()
    stage1_summary: dict[str, Any] = {}
    batch_notes: dict[str, dict[str, int]] = {}
    if source_run is not None:
        rundir.copy_stage1(source_run, out)
        vqvae = rundir.load_stage1(out)
        if vqvae.num_joints != clips.skeleton.num_joints:
            raise ConfigError(f"--stage1-from {source_run}: VQ-VAE has {vqvae.num_joints} joints, data has "
                              f"{clips.skeleton.num_joints}")
        try:
            stage1_summary = dict(rundir.read_meta(source_run).get("stage1", {}))
        except (FileNotFoundError, ValueError):
            stage1_summary = {}
        stage1_summary["copied_from"] = str(source_run.resolve())
        log(f"stage 1: reusing the VQ-VAE of {source_run}")
    else:
        log(f"stage 1: training the VQ-VAE (preset {cfg['stage1']['preset']!r})")
        from flowkit_motion.vqvae.presets import get_preset

        preset = get_preset(cfg["stage1"]["preset"])
        per_clip = cfg["stage1"]["train"].get("windows_per_clip") or preset.windows_per_clip
        lowered = fit_batch_to_data(cfg, "stage1", len(clips) * int(per_clip), preset.batch_size, log)
        if lowered:
            batch_notes["stage1"] = lowered
            rundir.write_config(out, cfg)
        test = None
        if cfg["stage1"]["evaluate"]:
            test = load_clips(cfg, split="test")
        vqvae, stage1_summary = train_stage1(cfg, clips, out / rundir.STAGE1_DIR, progress, device, log, test=test)
        stage1_summary["trainer"] = rundir.fold_trainer_config(out / rundir.STAGE1_DIR)
    times["stage1_s"] = time.perf_counter() - t0
    dev = resolve_device(device)
    vqvae = vqvae.to(dev).eval()

    # -- stage 2 --------------------------------------------------------------------------
    t0 = time.perf_counter()
    s2 = cfg["stage2"]
    x, y = training_windows(clips, cfg["data"]["window"], s2["windows_per_clip"], cfg["data"]["seed"])
    z = extract_latents(vqvae, x, s2["latent"], progress=progress)
    stats = LatentStats.fit(z, s2["normalize"])
    zn = stats.normalize(z)
    cfg = resolve_auto_options(cfg, zn)
    lowered = fit_batch_to_data(cfg, "stage2", int(zn.shape[0]), train_config(cfg).batch_size, log)
    if lowered:
        batch_notes["stage2"] = lowered
    rundir.write_config(out, cfg)
    times["latents_s"] = time.perf_counter() - t0
    log(f"stage 2: {zn.shape[0]} latents of shape {tuple(zn.shape[1:])}; training {s2['drift']['name']} with "
        f"{s2['objective']['name']} + {s2['coupler']['name']} coupling")
    style_names = list(getattr(clips, "style_names", []) or [])
    num_classes = num_classes_for(cfg, clips.label_names, style_names)
    cond = condition_labels(cfg, y, training_styles(clips, s2["windows_per_clip"]) if style_names else None)
    t0 = time.perf_counter()
    model, result = train_stage2(cfg, zn, cond, num_classes, run_dir=out / rundir.STAGE2_DIR,
                                 progress=progress, device=device)
    times["stage2_s"] = time.perf_counter() - t0
    _stop_if_interrupted(result, "stage 2", out)
    rundir.save_stage2(out, model.cpu(), zn.shape[1:], num_classes, stats.state_dict())
    stage2_summary = _result_summary(result)
    stage2_summary["trainer"] = rundir.fold_trainer_config(out / rundir.STAGE2_DIR)

    meta = {
        "complete": True,
        "method": cfg["method"]["name"],
        "profile": cfg["method"]["profile"],
        "dataset": cfg["data"]["name"],
        "label_names": list(clips.label_names),
        "style_names": style_names,
        "skeleton": _skeleton_ref(clips.skeleton),  # a name, or the full description of a custom skeleton
        "num_joints": clips.skeleton.num_joints,
        "fps": float(clips.fps),
        "latent_shape": list(zn.shape[1:]),
        "num_train_clips": len(clips),
        "num_train_latents": int(zn.shape[0]),
        "skipped_files": skipped,  # every file of the source left out, with its reason
        "batch_size_lowered": batch_notes,  # stage -> {configured, used} when the data was smaller
        "stage1": _jsonable(stage1_summary),
        "stage2": _jsonable(stage2_summary),
        "times": {k: round(v, 2) for k, v in times.items()},
        "device": str(dev),
        "torch": torch.__version__,
        "python": platform.python_version(),
        "written": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }
    rundir.write_meta(out, meta)
    log(f"stage 2 done in {times['stage2_s']:.1f} s; run complete: {out}")
    return out


def _stop_if_interrupted(result: Any, stage: str, out: Path) -> None:
    """A signal-stopped stage must not be recorded as a finished run."""
    if getattr(result, "interrupted", False):
        raise RunInterrupted(
            f"{stage} was interrupted at step {getattr(result, 'steps', '?')}; {out} is incomplete "
            "(train again with --overwrite)"
        )


def _result_summary(result: Any) -> dict[str, Any]:
    """Plain numbers out of the trainer's TrainResult (whatever fields it has)."""
    if result is None:
        return {}
    if hasattr(result, "__dataclass_fields__"):
        import dataclasses

        fields = {f.name: getattr(result, f.name) for f in dataclasses.fields(result)}
    elif isinstance(result, Mapping):
        fields = dict(result)
    else:
        return {"result": str(result)}
    return {k: v for k, v in fields.items() if isinstance(v, (int, float, str, bool, list, dict)) or v is None}


def _jsonable(obj: Any) -> Any:
    if isinstance(obj, Mapping):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, (np.floating, np.integer)):
        return obj.item()
    if isinstance(obj, torch.Tensor):
        return obj.item() if obj.numel() == 1 else obj.tolist()
    if isinstance(obj, (int, float, str, bool)) or obj is None:
        return obj
    return str(obj)


__all__ = ["fit_batch_to_data", "load_clips", "stage1_compatible", "train_run", "train_stage1"]
