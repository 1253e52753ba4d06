"""The two-stage training driver behind ``flowkit-motion train``.

``train_run(cfg, out)`` writes a run folder (its files: :mod:`flowkit_motion.method.rundir`):
stage 1 trains the VQ-VAE (or copies one with ``stage1_from``), stage 2 extracts latents
and trains the flow on them, and ``meta.json`` is marked complete last.

The whole config is checked before anything is written
(:func:`flowkit_motion.method.validate.preflight`); the folder is locked while one process writes it
(:class:`flowkit.train.lock.RunLock`); each finished stage is recorded in ``meta.json`` with
the SHA-256 of its weights, so an interrupted run continues with ``resume=True`` from its
finished stages and last checkpoints. Under torchrun rank 0 owns the folder and trains the
VQ-VAE alone; the other ranks wait for it, then every rank trains stage 2 with DDP.

Example:
    >>> from flowkit_motion.method.config import load_config
    >>> from flowkit_motion.method.train import train_run
    >>> cfg = load_config("dsdfm", profile="cpu-quick")          # doctest: +SKIP
    >>> train_run(cfg, "runs/dsdfm")                             # doctest: +SKIP
"""

from __future__ import annotations

import copy
import dataclasses
import os
import platform
import time
from pathlib import Path
from typing import Any, Callable, Mapping, Optional, Sequence

import numpy as np
import torch

from flowkit.cli_errors import command_device
from flowkit.devices import device_option, resolve_device
from flowkit.train.lock import RunLock, check_unlocked
from flowkit_motion.data.datasets import dataset_options, load_dataset
from flowkit_motion.data.skeletons import skeleton_ref as _skeleton_ref
from flowkit_motion.method import rundir
from flowkit_motion.method.latents import (
    LatentStats,
    extract_latents,
    resolve_auto_options,
    training_styles,
    training_windows,
)
from flowkit_motion.method.ranks import launch_token, one_process, wait_for_stage1
from flowkit_motion.method.resume import RunHints, check_same_config, interrupts_raise, stop_if_interrupted
from flowkit_motion.method.schema import ConfigError
from flowkit_motion.method.stage1 import stage1_compatible, train_stage1
from flowkit_motion.method.stage2 import condition_labels, num_classes_for, train_config, train_stage2
from flowkit_motion.method.validate import preflight
from flowkit_motion.vqvae.presets import get_preset


def load_clips(cfg: Mapping[str, Any], split: Optional[str] = None) -> Any:
    """The ``data`` section's clips (``split`` defaults to ``data.split``).

    Raises:
        ValueError: the split holds no clips.
    """
    data = cfg["data"]
    split = split or data["split"]
    clips = load_dataset(data["name"], split=split, root=data["root"] or None, **dataset_options(data))
    if len(clips) == 0:
        raise ValueError(f"dataset {data['name']!r} split {split!r} holds no clips: nothing to train on")
    return clips


def fit_batch_to_data(
    cfg: dict[str, Any], stage: str, items: int, default: int, log: Callable[[str], None]
) -> Optional[dict[str, int]]:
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
    log(
        f"{stage[:5]} {stage[5:]}: batch_size {batch} is larger than the {items} training items; "
        f"using batch_size {used} (one batch per epoch)"
    )
    return {"configured": batch, "used": used}


def train_run(
    cfg: Mapping[str, Any],
    out: str | os.PathLike,
    *,
    stage1_from: Optional[str | os.PathLike] = None,
    progress: Optional[bool] = None,
    device: Optional[str] = None,
    overwrite: bool = False,
    resume: bool = False,
    clips: Any = None,
    log: Callable[[str], None] = print,
    command: Optional[Sequence[str]] = None,
    stage2_hooks: Sequence[Any] = (),
) -> Path:
    """Train both stages of ``cfg`` into the run folder ``out``.

    The whole config is checked first (nothing is written when a value is bad); the
    folder is locked while this process writes it; ``meta.json`` records each finished
    stage with the SHA-256 of its weights and says ``"complete": true`` only at the end.

    Args:
        cfg: a resolved config from :func:`flowkit_motion.method.config.load_config`.
        out: run folder to create (or to continue with ``resume``).
        stage1_from: run folder whose VQ-VAE is reused (copied) instead of training one,
            so several stage-2 methods share one latent space.
        progress: progress bars (None: only when stderr is a terminal).
        device: "cpu", "cuda" or "auto" for both stages (default: the configs'); see
            :func:`flowkit.devices.resolve_device`.
        overwrite: replace an existing run folder.
        resume: continue an interrupted run from its finished stages and last checkpoints.
        clips: train on these :class:`flowkit_motion.data.MotionClips` instead of loading
            ``data.name`` / ``data.split`` (e.g. a subset; the run records their count).
        log: where progress lines go.
        command: the command line that runs this training (for the printed resume and
            overwrite commands), e.g. ``["flowkit-motion", "train", "--out", "R"]``.
        stage2_hooks: hooks of the stage-2 trainer (``hook(trainer)`` after every step, off
            its training clock), e.g. :class:`flowkit.train.hooks.EMASnapshots`.

    Returns:
        The run folder.

    Raises:
        ConfigError: bad config values (all named) or a resume with other settings.
        ValueError: empty dataset, existing folder, incompatible or unfinished ``stage1_from``.
        FileNotFoundError: ``stage1_from`` is not a run.
        RunLockedError: another process writes ``out``.
        RunInterrupted: SIGINT/SIGTERM; checkpoints are saved and the message says how to resume.
    """
    if overwrite and resume:
        raise ValueError("--resume continues a run and --overwrite replaces it: pass only one")
    cfg = copy.deepcopy(dict(cfg))
    out = Path(out)
    hints = RunHints(command, out)
    source_run = None
    if stage1_from is not None:
        source_run = Path(stage1_from)
        source_cfg = rundir.read_run_config(source_run)
        rundir.finished_stage1(source_run)
        stage1_compatible(cfg, source_cfg, source_run)
        cfg["stage1"] = copy.deepcopy(source_cfg["stage1"])  # the run records the VQ-VAE it really uses
    preflight(cfg)
    if device is not None:
        command_device(device)
    device = device_option(device)
    token, rank = launch_token()
    if rank > 0:  # under torchrun: rank 0 owns the folder; this rank follows it
        with interrupts_raise(out, hints) as phase:
            if resume and (rundir.read_meta_or_none(out) or {}).get("complete") is True:
                return out  # rank 0 finds nothing to resume either
            phase["name"] = "loading data"
            clips = load_clips(cfg) if clips is None else clips
            return _train(
                cfg,
                out,
                clips,
                {},
                source_run,
                False,
                device,
                resume,
                lambda m: None,
                hints,
                phase,
                {},
                token=token,
                rank=rank,
                hooks=stage2_hooks,
            )
    check_unlocked(out)
    state = rundir.folder_state(out, overwrite, resume, hints.resume, hints.overwrite)
    if state == "complete" and resume:
        verified = rundir.verify_complete(out, hints.overwrite)  # "complete" holds only for the recorded weights
        log(f"run {out} is already complete{' (weights verified)' if verified else ''}; nothing to resume")
        return out
    t0 = time.perf_counter()
    with interrupts_raise(out, hints) as phase:
        phase["name"] = "loading data"
        if clips is None:
            clips = load_clips(cfg)
        elif len(clips) == 0:
            raise ValueError("clips is empty: nothing to train on")
        # the condition is checked on the clips before anything is trained or written
        styled = bool(getattr(clips, "style_names", None))
        num_classes_for(cfg, clips.label_names, list(clips.style_names) if styled else [])
        condition_labels(cfg, clips.labels, clips.styles if styled else None)
    data_s = time.perf_counter() - t0
    created = not out.exists()
    try:
        with RunLock(out), interrupts_raise(out, hints) as phase:
            # again, now that this process holds the lock
            state = rundir.folder_state(out, overwrite, resume, hints.resume, hints.overwrite)
            resuming = resume and state == "incomplete"
            if overwrite and state != "absent":
                rundir.clear(out)
            rundir.write_marker(out)  # first, so the folder is known as a run from now on
            meta: dict[str, Any] = {"complete": False, "stages": {}, "checksums": {}}
            if resuming:
                previous = rundir.read_meta_or_none(out) or {}
                check_same_config(cfg, rundir.read_run_config(out), out, previous.get("batch_size_lowered") or {})
                meta["batch_size_lowered"] = dict(previous.get("batch_size_lowered") or {})
                meta["stages"] = dict(previous.get("stages") or {})
                meta["checksums"] = dict(previous.get("checksums") or {})
                log(f"resuming {out} (finished stages: {rundir.finished_stages(meta)})")
            elif resume:
                log(f"nothing to resume in {out}: starting the run")
            if token is not None:
                meta["launch"] = token  # the ranks of this launch wait for stage 1 of this one
            return _train(
                cfg,
                out,
                clips,
                meta,
                source_run,
                progress,
                device,
                resuming,
                log,
                hints,
                phase,
                {"data_s": data_s},
                token=token,
                rank=rank,
                hooks=stage2_hooks,
            )
    except BaseException:
        if created and out.is_dir() and not any(out.iterdir()):
            out.rmdir()  # nothing was written: leave no empty folder behind
        raise


def _train(
    cfg: dict[str, Any],
    out: Path,
    clips: Any,
    meta: dict[str, Any],
    source_run: Optional[Path],
    progress: Optional[bool],
    device: Optional[str],
    resuming: bool,
    log: Callable[[str], None],
    hints: RunHints,
    phase: dict[str, str],
    times: dict[str, float],
    token: Optional[str] = None,
    rank: int = 0,
    hooks: Sequence[Any] = (),
) -> Path:
    """Both stages into the locked folder ``out`` (rank 0), or stage 2 alongside it (rank > 0)."""
    log(
        f"data: {len(clips)} {cfg['data']['split']} clips of {cfg['data']['name']} ({clips.skeleton.num_joints} joints)"
    )
    skipped = [{"file": str(f), "reason": str(why)} for f, why in getattr(clips, "skipped", [])]
    for item in skipped:
        log(f"data: skipped {item['file']}: {item['reason']}")
    follower = rank > 0
    if follower:
        phase["name"] = "waiting for rank 0 to finish stage 1"
        meta = wait_for_stage1(out, token)
    else:
        if not resuming:
            rundir.write_config(out, cfg)  # early, so a crashed run is identifiable
        rundir.write_meta(out, meta)
    stages = meta["stages"]
    batch_notes: dict[str, dict[str, int]] = dict(meta.get("batch_size_lowered") or {})

    # -- stage 1 --------------------------------------------------------------------------
    phase["name"] = "stage 1"
    t0 = time.perf_counter()
    if "stage1" in stages or follower:
        rundir.verify_checksum(out, meta, rundir.STAGE1_FILE, "stage-1 checkpoint")
        vqvae = rundir.load_stage1(out)
        log("stage 1: finished earlier; reusing its VQ-VAE")
    elif source_run is not None:
        rundir.copy_stage1(source_run, out)
        vqvae = rundir.load_stage1(out)
        if vqvae.num_joints != clips.skeleton.num_joints:
            raise ConfigError(
                f"--stage1-from {source_run}: VQ-VAE has {vqvae.num_joints} joints, data has "
                f"{clips.skeleton.num_joints}"
            )
        source_meta = rundir.read_meta_or_none(source_run) or {}
        summary = dict(source_meta.get("stage1") or (source_meta.get("stages") or {}).get("stage1") or {})
        summary["copied_from"] = str(source_run.resolve())
        stages["stage1"] = _jsonable(summary)
        log(f"stage 1: reusing the VQ-VAE of {source_run}")
    else:
        log(f"stage 1: training the VQ-VAE (preset {cfg['stage1']['preset']!r})")
        preset = get_preset(cfg["stage1"]["preset"])
        per_clip = cfg["stage1"]["train"].get("windows_per_clip") or preset.windows_per_clip
        # stage 1 trains in rank 0 alone, so its batch is not split over torchrun's processes
        with one_process():
            lowered = fit_batch_to_data(cfg, "stage1", len(clips) * int(per_clip), preset.batch_size, log)
        if lowered:
            batch_notes["stage1"] = lowered
            meta["batch_size_lowered"] = batch_notes  # so a resume knows the lowered size is the run's own
            rundir.write_config(out, cfg)
            rundir.write_meta(out, meta)
        test = load_clips(cfg, split="test") if cfg["stage1"]["evaluate"] else None
        # under torchrun rank 0 trains the VQ-VAE alone (DDP would not average its EMA
        # codebook); the other ranks wait for it, then all ranks train stage 2 together
        with one_process():
            vqvae, summary = train_stage1(
                cfg,
                clips,
                out / rundir.STAGE1_DIR,
                progress,
                device,
                log,
                test=test,
                resume=resuming,
                resume_command=hints.resume,
            )
        summary["trainer"] = rundir.fold_trainer_config(out / rundir.STAGE1_DIR)
        stages["stage1"] = _jsonable(summary)
    if not follower:
        rundir.record_checksum(meta, out, rundir.STAGE1_FILE)
        rundir.write_meta(out, meta)
    times["stage1_s"] = time.perf_counter() - t0
    dev = resolve_device(device)
    vqvae = vqvae.to(dev).eval()

    # -- latents --------------------------------------------------------------------------
    phase["name"] = "latent extraction"
    t0 = time.perf_counter()
    s2 = cfg["stage2"]
    x, y = training_windows(clips, cfg["data"]["window"], s2["windows_per_clip"], cfg["data"]["seed"])
    z = extract_latents(vqvae, x, s2["latent"], progress=False if follower else progress)
    stats = LatentStats.fit(z, s2["normalize"])
    zn = stats.normalize(z)
    cfg = resolve_auto_options(cfg, zn)
    lowered = fit_batch_to_data(
        cfg, "stage2", int(zn.shape[0]), train_config(cfg).batch_size, log if not follower else (lambda m: None)
    )
    if lowered:
        batch_notes["stage2"] = lowered
    if not follower:
        rundir.write_config(out, cfg)
        if lowered:
            meta["batch_size_lowered"] = batch_notes
            rundir.write_meta(out, meta)
    times["latents_s"] = time.perf_counter() - t0
    style_names = list(getattr(clips, "style_names", []) or [])
    num_classes = num_classes_for(cfg, clips.label_names, style_names)
    cond = condition_labels(cfg, y, training_styles(clips, s2["windows_per_clip"]) if style_names else None)

    # -- stage 2 --------------------------------------------------------------------------
    phase["name"] = "stage 2"
    t0 = time.perf_counter()
    if "stage2" in stages:
        rundir.verify_checksum(out, meta, rundir.STAGE2_FILE, "stage-2 checkpoint")
        log("stage 2: finished earlier")
    else:
        log(
            f"stage 2: {zn.shape[0]} latents of shape {tuple(zn.shape[1:])}; training {s2['drift']['name']} with "
            f"{s2['objective']['name']} + {s2['coupler']['name']} coupling"
        )
        model, result = train_stage2(
            cfg,
            zn,
            cond,
            num_classes,
            run_dir=out / rundir.STAGE2_DIR,
            progress=progress,
            device=device,
            resume=resuming,
            resume_command=hints.resume,
            hooks=hooks,
        )
        stop_if_interrupted(result, "stage 2", out, hints.resume)
        if follower:
            return out  # rank 0 saves the weights and marks the run complete
        rundir.save_stage2(out, model.cpu(), zn.shape[1:], num_classes, stats.state_dict())
        summary = _result_summary(result)
        summary["trainer"] = rundir.fold_trainer_config(out / rundir.STAGE2_DIR)
        stages["stage2"] = _jsonable(summary)
        rundir.record_checksum(meta, out, rundir.STAGE2_FILE)
        rundir.write_meta(out, meta)
    times["stage2_s"] = time.perf_counter() - t0
    if follower:
        return out

    phase["name"] = "writing meta.json"
    final = {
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
        "stage1": stages["stage1"],
        "stage2": stages["stage2"],
        "stages": stages,
        "checksums": meta["checksums"],
        "times": {k: round(v, 2) for k, v in times.items()},
        "device": str(dev),
        "torch": torch.__version__,
        "python": platform.python_version(),
        "written": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }
    if "launch" in meta:
        final["launch"] = meta["launch"]
    rundir.write_meta(out, final)  # "complete" last, after every stage's files and digests
    log(f"stage 2 done in {times['stage2_s']:.1f} s; run complete: {out}")
    return out


def _result_summary(result: Any) -> dict[str, Any]:
    """Plain numbers out of the trainer's TrainResult (whatever fields it has)."""
    if result is None:
        return {}
    if hasattr(result, "__dataclass_fields__"):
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


__all__ = ["fit_batch_to_data", "load_clips", "train_run"]
