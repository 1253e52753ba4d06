"""The two-stage training driver behind ``flowkit-motion train``.

``train_run(cfg, out)`` writes a run folder::

    out/config.toml        resolved config (profile, overrides, "auto" values filled in)
    out/meta.json          labels, skeleton, shapes, wall times, final losses; "complete"
    out/stage1/vqvae.pt    the VQ-VAE (trained here, or copied from --stage1-from)
    out/stage1/...         stage-1 training logs / checkpoints
    out/stage2/model.pt    EMA weights of the stage-2 network + latent normalisation
    out/stage2/...         the flowkit Trainer's checkpoints and metrics

Example:
    >>> from flowkit_motion.config import load_config
    >>> from flowkit_motion.run import train_run
    >>> cfg = load_config("dsdfm", profile="cpu-quick")          # doctest: +SKIP
    >>> train_run(cfg, "runs/dsdfm")                             # doctest: +SKIP
"""
from __future__ import annotations

import copy
import os
import platform
import shutil
import time
from pathlib import Path
from typing import Any, Callable, Mapping, Optional

import numpy as np
import torch

from flowkit.fileio import atomic_path, atomic_write_json
from flowkit_motion.errors import RunInterrupted
from flowkit_motion.config import ConfigError, RESOLVED_NAME, read_run_config, save_config
from flowkit_motion.pipeline import META_NAME, STAGE1_FILE, STAGE2_FILE, load_vqvae, read_meta
from flowkit_motion.stage2 import (
    LatentStats,
    condition_labels,
    extract_latents,
    num_classes_for,
    resolve_auto_options,
    train_stage2,
    training_styles,
    training_windows,
)


def load_clips(cfg: Mapping[str, Any], split: Optional[str] = None) -> Any:
    """The ``data`` section's clips (``split`` defaults to ``data.split``).

    Raises:
        ValueError: the split holds no clips.
    """
    from flowkit_motion.data import load_dataset

    data = cfg["data"]
    split = split or data["split"]
    clips = load_dataset(data["name"], split=split, root=data["root"] or None)
    if len(clips) == 0:
        raise ValueError(f"dataset {data['name']!r} split {split!r} holds no clips: nothing to train on")
    return clips


def _prepare_out(out: Path, overwrite: bool) -> None:
    if out.exists() and any(out.iterdir()):
        if not overwrite:
            raise ValueError(f"run folder {out} exists and is not empty; pass --overwrite or choose another --out")
        if not ((out / RESOLVED_NAME).is_file() or (out / META_NAME).is_file()):
            raise ValueError(f"refusing to overwrite {out}: it is not a flowkit_motion run folder")
        shutil.rmtree(out)
    out.mkdir(parents=True, exist_ok=True)


def stage1_compatible(cfg: Mapping[str, Any], source_cfg: Mapping[str, Any], source: Path) -> None:
    """Refuse to reuse a VQ-VAE trained on other data or windows (message names the key)."""
    for key in ("name", "window", "split"):
        if cfg["data"][key] != source_cfg["data"][key]:
            raise ConfigError(
                f"incompatible --stage1-from {source}: its data.{key} is {source_cfg['data'][key]!r}, "
                f"this config has {cfg['data'][key]!r}"
            )


# [stage1.train] keys that are train_vqvae's own arguments; every other key is a
# flowkit.train.TrainConfig field forwarded through its ``train_options``
STAGE1_ARGS = ("max_steps", "epochs", "windows_per_clip")


def train_stage1(
    cfg: Mapping[str, Any], clips: Any, folder: Path, progress: bool, device: Optional[str], log: Callable[[str], None],
    test: Any = None,
) -> tuple[torch.nn.Module, dict[str, Any]]:
    """Train the VQ-VAE of ``[stage1]`` on ``clips`` with ``flowkit_motion.models`` (H7).

    Writes ``folder/vqvae.pt``; returns (model in eval mode, measured numbers).
    """
    from flowkit_motion.models.stage1 import train_vqvae

    s1 = cfg["stage1"]
    args = {k: v for k, v in s1["train"].items() if k in STAGE1_ARGS}
    train_options = {k: v for k, v in s1["train"].items() if k not in STAGE1_ARGS}
    train_options["progress"] = progress
    if device is not None:
        train_options["device"] = device
    result = train_vqvae(
        clips, s1["profile"], test=test, run_dir=folder, frames=cfg["data"]["window"], seed=cfg["data"]["seed"],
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
        cfg: a resolved config from :func:`flowkit_motion.config.load_config`.
        out: run folder to create.
        stage1_from: run folder whose VQ-VAE is reused (copied) instead of training one,
            so several stage-2 methods share one latent space.
        progress: progress bars.
        device: "cpu", "cuda" or "auto" for both stages (default: the configs').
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
    source_run = None
    if stage1_from is not None:
        source_run = Path(stage1_from)
        source_cfg = read_run_config(source_run)
        if not (source_run / STAGE1_FILE).is_file():
            raise FileNotFoundError(f"--stage1-from {source_run}: {STAGE1_FILE} is missing")
        stage1_compatible(cfg, source_cfg, source_run)
        cfg["stage1"] = copy.deepcopy(source_cfg["stage1"])  # the run records the VQ-VAE it really uses
    times: dict[str, float] = {}
    t0 = time.perf_counter()
    if clips is None:
        clips = load_clips(cfg)
    elif len(clips) == 0:
        raise ValueError("clips is empty: nothing to train on")
    times["data_s"] = time.perf_counter() - t0
    num_classes_for(cfg, clips.label_names, list(getattr(clips, "style_names", []) or []))  # styles exist?
    _prepare_out(out, overwrite)  # only after the inputs are known to be usable
    log(f"data: {len(clips)} {cfg['data']['split']} clips of {cfg['data']['name']} ({clips.skeleton.num_joints} joints)")
    save_config(cfg, out / RESOLVED_NAME)  # early, so a crashed run is identifiable

    # -- stage 1 --------------------------------------------------------------------------
    t0 = time.perf_counter()
    stage1_summary: dict[str, Any] = {}
    if source_run is not None:
        (out / "stage1").mkdir(parents=True, exist_ok=True)
        shutil.copy2(source_run / STAGE1_FILE, out / STAGE1_FILE)
        vqvae = load_vqvae(out / STAGE1_FILE)
        if vqvae.num_joints != clips.skeleton.num_joints:
            raise ConfigError(f"--stage1-from {source_run}: VQ-VAE has {vqvae.num_joints} joints, data has "
                              f"{clips.skeleton.num_joints}")
        try:
            stage1_summary = dict(read_meta(source_run).get("stage1", {}))
        except (FileNotFoundError, ValueError):
            stage1_summary = {}
        stage1_summary["copied_from"] = str(source_run.resolve())
        log(f"stage 1: reusing the VQ-VAE of {source_run}")
    else:
        log(f"stage 1: training the VQ-VAE (profile {cfg['stage1']['profile']!r})")
        test = None
        if cfg["stage1"]["evaluate"]:
            test = load_clips(cfg, split="test")
        vqvae, stage1_summary = train_stage1(cfg, clips, out / "stage1", progress, device, log, test=test)
    times["stage1_s"] = time.perf_counter() - t0
    dev = torch.device("cuda" if device in (None, "auto", "cuda") and torch.cuda.is_available() and device != "cpu" else "cpu")
    vqvae = vqvae.to(dev).eval()

    # -- stage 2 --------------------------------------------------------------------------
    t0 = time.perf_counter()
    s2 = cfg["stage2"]
    x, y = training_windows(clips, cfg["data"]["window"], s2["windows_per_clip"], cfg["data"]["seed"])
    z = extract_latents(vqvae, x, s2["latent"], progress=progress)
    stats = LatentStats.fit(z, s2["normalize"])
    zn = stats.normalize(z)
    cfg = resolve_auto_options(cfg, zn)
    save_config(cfg, out / RESOLVED_NAME)
    times["latents_s"] = time.perf_counter() - t0
    log(f"stage 2: {zn.shape[0]} latents of shape {tuple(zn.shape[1:])}; training {s2['drift']['name']} with "
        f"{s2['objective']['name']} + {s2['coupler']['name']} coupling")
    style_names = list(getattr(clips, "style_names", []) or [])
    num_classes = num_classes_for(cfg, clips.label_names, style_names)
    cond = condition_labels(cfg, y, training_styles(clips, s2["windows_per_clip"]) if style_names else None)
    t0 = time.perf_counter()
    model, result = train_stage2(cfg, zn, cond, num_classes, run_dir=out / "stage2",
                                 progress=progress, device=device)
    times["stage2_s"] = time.perf_counter() - t0
    _stop_if_interrupted(result, "stage 2", out)
    model = model.cpu()
    with atomic_path(out / STAGE2_FILE) as tmp:
        torch.save({"state_dict": model.state_dict(), "latent_shape": list(zn.shape[1:]), "num_classes": num_classes,
                    "stats": stats.state_dict()}, tmp)

    meta = {
        "complete": True,
        "method": cfg["method"]["name"],
        "profile": cfg["method"]["profile"],
        "dataset": cfg["data"]["name"],
        "label_names": list(clips.label_names),
        "style_names": style_names,
        "skeleton": clips.skeleton.name,
        "num_joints": clips.skeleton.num_joints,
        "fps": float(clips.fps),
        "latent_shape": list(zn.shape[1:]),
        "num_train_clips": len(clips),
        "num_train_latents": int(zn.shape[0]),
        "stage1": _jsonable(stage1_summary),
        "stage2": _jsonable(_result_summary(result)),
        "times": {k: round(v, 2) for k, v in times.items()},
        "device": str(dev),
        "torch": torch.__version__,
        "python": platform.python_version(),
        "written": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }
    atomic_write_json(out / META_NAME, meta)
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


__all__ = ["load_clips", "stage1_compatible", "train_run", "train_stage1"]
