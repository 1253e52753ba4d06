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

import contextlib
import copy
import io
import os
import platform
import shlex
import shutil
import signal
import sys
import time
from pathlib import Path
from typing import Any, Callable, Iterator, Mapping, Optional, Sequence

import numpy as np
import torch

from flowkit.fileio import atomic_path, atomic_write_bytes
from flowkit_motion.errors import RunInterrupted
from flowkit_motion.config import ConfigError, RESOLVED_NAME, read_run_config, save_config
from flowkit_motion.integrity import read_meta_file, record_file, verify_run_file, write_progress
from flowkit_motion.pipeline import META_NAME, STAGE1_FILE, STAGE2_FILE, load_vqvae
from flowkit_motion.stage2 import (
    LatentStats,
    extract_latents,
    num_classes_for,
    resolve_auto_options,
    train_stage2,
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


def stage1_arguments(cfg: Mapping[str, Any], progress: Optional[bool], device: Optional[str]) -> tuple[dict, dict]:
    """``[stage1.train]`` split into train_vqvae's own arguments and TrainConfig fields."""
    s1 = cfg["stage1"]
    args = {k: v for k, v in s1["train"].items() if k in STAGE1_ARGS}
    train_options = {k: v for k, v in s1["train"].items() if k not in STAGE1_ARGS}
    train_options["progress"] = progress
    if device is not None:
        train_options["device"] = device
    return args, train_options


def train_stage1(
    cfg: Mapping[str, Any], clips: Any, folder: Path, progress: Optional[bool], device: Optional[str],
    log: Callable[[str], None], test: Any = None, resume: bool = False, resume_command: Optional[str] = None,
) -> tuple[torch.nn.Module, dict[str, Any]]:
    """Train the VQ-VAE of ``[stage1]`` on ``clips`` with ``flowkit_motion.models`` (H7).

    Writes ``folder/vqvae.pt``; returns (model in eval mode, measured numbers).

    Raises:
        RunInterrupted: SIGINT/SIGTERM stopped the training (its checkpoint is saved).
    """
    from flowkit_motion.models.stage1 import train_vqvae

    s1 = cfg["stage1"]
    args, train_options = stage1_arguments(cfg, progress, device)
    result = train_vqvae(
        clips, s1["profile"], test=test, run_dir=folder, frames=cfg["data"]["window"], seed=cfg["data"]["seed"],
        train_options=train_options, resume=resume, resume_command=resume_command, **args, **s1["model"],
    )
    _stop_if_interrupted(result.train_result, "stage 1", folder.parent, resume_command)
    metrics = dict(result.metrics)
    if "test_mpjpe_mm" in metrics:
        log(f"stage 1: test MPJPE {metrics['test_mpjpe_mm']:.1f} mm after {int(metrics.get('steps', 0))} steps")
    return result.model, metrics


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
) -> Path:
    """Train both stages of ``cfg`` into the run folder ``out``.

    The whole config is checked first (nothing is written when a value is bad); the
    folder is locked while this process writes it; ``meta.json`` records each finished
    stage with the SHA-256 of its weights and says ``"complete": true`` only at the end.

    Args:
        cfg: a resolved config from :func:`flowkit_motion.config.load_config`.
        out: run folder to create (or to continue with ``resume``).
        stage1_from: run folder whose VQ-VAE is reused (copied) instead of training one,
            so several stage-2 methods share one latent space.
        progress: progress bars (None: only when stderr is a terminal).
        device: "cpu", "cuda" or "auto" for both stages (default: the configs').
        overwrite: replace an existing run folder.
        resume: continue an interrupted run from its last checkpoints.
        clips: train on these :class:`flowkit_motion.data.MotionClips` instead of loading
            ``data.name`` / ``data.split`` (e.g. a subset; the run records their count).
        log: where progress lines go.
        command: the command line that runs this training (for the printed resume and
            overwrite commands), e.g. ``["flowkit-motion", "train", "--out", "R"]``.

    Returns:
        The run folder.

    Raises:
        ConfigError: bad config values (all named) or a resume with another config.
        ValueError: empty dataset, existing folder, incompatible ``stage1_from``.
        FileNotFoundError: ``stage1_from`` is not a run.
        RunLockedError: another process writes ``out``.
        RunInterrupted: SIGINT/SIGTERM; checkpoints are saved and the message says how to resume.
    """
    from flowkit.cli_errors import command_device
    from flowkit.train.lock import RunLock, check_unlocked
    from flowkit_motion.preflight import preflight

    if overwrite and resume:
        raise ValueError("--resume continues a run and --overwrite replaces it: pass only one")
    cfg = copy.deepcopy(dict(cfg))
    out = Path(out)
    hints = _Hints(command, out)
    source_run = None
    if stage1_from is not None:
        source_run = Path(stage1_from)
        source_cfg = read_run_config(source_run)
        finished_stage1(source_run)
        stage1_compatible(cfg, source_cfg, source_run)
        cfg["stage1"] = copy.deepcopy(source_cfg["stage1"])  # the run records the VQ-VAE it really uses
    preflight(cfg)
    if device is not None:
        command_device(device)
    token, rank = _launch_token()
    if rank > 0:  # under torchrun: rank 0 owns the folder; this rank follows it
        with _interrupts_raise(out, hints) as phase:
            if resume and (read_meta_file(out) or {}).get("complete") is True:
                return out  # rank 0 finds nothing to resume either
            phase["name"] = "loading data"
            clips = load_clips(cfg) if clips is None else clips
            return _train(cfg, out, clips, {}, source_run, False, device, resume, lambda m: None, hints, phase,
                          {}, token=token, rank=rank)
    check_unlocked(out)
    state = _folder_state(out, overwrite, resume, hints)
    if state == "complete" and resume:
        log(f"run {out} is already complete; nothing to resume")
        return out
    t0 = time.perf_counter()
    with _interrupts_raise(out, hints) as phase:
        phase["name"] = "loading data"
        if clips is None:
            clips = load_clips(cfg)
        elif len(clips) == 0:
            raise ValueError("clips is empty: nothing to train on")
    data_s = time.perf_counter() - t0
    created = not out.exists()
    try:
        with RunLock(out), _interrupts_raise(out, hints) as phase:
            state = _folder_state(out, overwrite, resume, hints)  # again, now that we hold the lock
            resuming = resume and state == "incomplete"
            if overwrite and state != "absent":
                _clear(out)
            meta: dict[str, Any] = {"complete": False, "stages": {}, "checksums": {}}
            if resuming:
                _same_config(cfg, read_run_config(out), out)
                previous = read_meta_file(out) or {}
                meta["stages"] = dict(previous.get("stages") or {})
                meta["checksums"] = dict(previous.get("checksums") or {})
                log(f"resuming {out} (finished stages: {', '.join(meta['stages']) or 'none'})")
            elif resume:
                log(f"nothing to resume in {out}: starting the run")
            if token is not None:
                meta["launch"] = token  # the ranks of this launch wait for stage 1 of this one
            return _train(cfg, out, clips, meta, source_run, progress, device, resuming, log, hints, phase,
                          {"data_s": data_s}, token=token, rank=rank)
    except BaseException:
        if created and out.is_dir() and not any(out.iterdir()):
            out.rmdir()  # nothing was written: leave no empty folder behind
        raise


def _train(cfg: dict[str, Any], out: Path, clips: Any, meta: dict[str, Any], source_run: Optional[Path],
           progress: Optional[bool], device: Optional[str], resuming: bool, log: Callable[[str], None],
           hints: "_Hints", phase: dict[str, str], times: dict[str, float], token: Optional[str] = None,
           rank: int = 0) -> Path:
    from flowkit.devices import resolve_device

    log(f"data: {len(clips)} {cfg['data']['split']} clips of {cfg['data']['name']} ({clips.skeleton.num_joints} joints)")
    follower = rank > 0
    if follower:
        phase["name"] = "waiting for rank 0 to finish stage 1"
        meta = _wait_for_stage1(out, token)
    else:
        if not resuming:
            save_config(cfg, out / RESOLVED_NAME)  # early, so a crashed run is identifiable
        write_progress(out, meta)
    stages = meta["stages"]

    # -- stage 1 --------------------------------------------------------------------------
    phase["name"] = "stage 1"
    t0 = time.perf_counter()
    if "stage1" in stages or follower:
        verify_run_file(out, meta, STAGE1_FILE, "stage-1 checkpoint")
        vqvae = load_vqvae(out / STAGE1_FILE)
        log("stage 1: finished earlier; reusing its VQ-VAE")
    elif source_run is not None:
        (out / "stage1").mkdir(parents=True, exist_ok=True)
        with atomic_path(out / STAGE1_FILE) as tmp:
            shutil.copy2(source_run / STAGE1_FILE, tmp)
        verify_run_file(out, read_meta_file(source_run), STAGE1_FILE, "stage-1 checkpoint")
        vqvae = load_vqvae(out / STAGE1_FILE)
        if vqvae.num_joints != clips.skeleton.num_joints:
            raise ConfigError(f"--stage1-from {source_run}: VQ-VAE has {vqvae.num_joints} joints, data has "
                              f"{clips.skeleton.num_joints}")
        source_meta = read_meta_file(source_run) or {}
        summary = dict(source_meta.get("stage1") or (source_meta.get("stages") or {}).get("stage1") or {})
        summary["copied_from"] = str(source_run.resolve())
        stages["stage1"] = _jsonable(summary)
        log(f"stage 1: reusing the VQ-VAE of {source_run}")
    else:
        log(f"stage 1: training the VQ-VAE (profile {cfg['stage1']['profile']!r})")
        test = load_clips(cfg, split="test") if cfg["stage1"]["evaluate"] else None
        # under torchrun rank 0 trains the VQ-VAE alone (DDP would not average its EMA
        # codebook); the other ranks wait for it, then all ranks train stage 2 together
        with _one_process():
            vqvae, summary = train_stage1(cfg, clips, out / "stage1", progress, device, log, test=test,
                                          resume=resuming, resume_command=hints.resume)
        stages["stage1"] = _jsonable(summary)
    if not follower:
        record_file(meta, out, STAGE1_FILE)
        write_progress(out, meta)
    times["stage1_s"] = time.perf_counter() - t0
    dev = resolve_device(device)
    vqvae = vqvae.to(dev).eval()

    # -- latents --------------------------------------------------------------------------
    phase["name"] = "latent extraction"
    t0 = time.perf_counter()
    s2 = cfg["stage2"]
    x, y = training_windows(clips, cfg["data"]["window"], s2["windows_per_clip"], cfg["data"]["seed"])
    show = sys.stderr.isatty() if progress is None else progress
    z = extract_latents(vqvae, x, s2["latent"], progress=show)
    stats = LatentStats.fit(z, s2["normalize"])
    zn = stats.normalize(z)
    cfg = resolve_auto_options(cfg, zn)
    if not follower:
        save_config(cfg, out / RESOLVED_NAME)
    times["latents_s"] = time.perf_counter() - t0
    num_classes = num_classes_for(cfg, clips.label_names)

    # -- stage 2 --------------------------------------------------------------------------
    phase["name"] = "stage 2"
    t0 = time.perf_counter()
    if "stage2" in stages:
        verify_run_file(out, meta, STAGE2_FILE, "stage-2 checkpoint")
        log("stage 2: finished earlier")
    else:
        log(f"stage 2: {zn.shape[0]} latents of shape {tuple(zn.shape[1:])}; training {s2['drift']['name']} with "
            f"{s2['objective']['name']} + {s2['coupler']['name']} coupling")
        model, result = train_stage2(cfg, zn, torch.as_tensor(y), num_classes, run_dir=out / "stage2",
                                     progress=progress, device=device, resume=resuming, resume_command=hints.resume)
        _stop_if_interrupted(result, "stage 2", out, hints.resume)
        if follower:
            return out  # rank 0 saves the weights and marks the run complete
        model = model.cpu()
        buf = io.BytesIO()  # serialise first: a full disk then fails in a plain write naming the file
        torch.save({"state_dict": model.state_dict(), "latent_shape": list(zn.shape[1:]), "num_classes": num_classes,
                    "stats": stats.state_dict()}, buf)
        atomic_write_bytes(out / STAGE2_FILE, buf.getvalue())
        stages["stage2"] = _jsonable(_result_summary(result))
        record_file(meta, out, STAGE2_FILE)
        write_progress(out, meta)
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
        "skeleton": clips.skeleton.name,
        "num_joints": clips.skeleton.num_joints,
        "fps": float(clips.fps),
        "latent_shape": list(zn.shape[1:]),
        "num_train_clips": len(clips),
        "num_train_latents": int(zn.shape[0]),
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
    write_progress(out, final)  # "complete" last, after every stage's files and digests
    log(f"stage 2 done in {times['stage2_s']:.1f} s; run complete: {out}")
    return out


def _launch_token() -> tuple[Optional[str], int]:
    """(an id shared by the ranks of this torchrun launch, this rank); (None, 0) alone."""
    if int(os.environ.get("WORLD_SIZE", "1")) <= 1:
        return None, 0
    parts = [os.environ.get(k, "") for k in ("TORCHELASTIC_RUN_ID", "MASTER_ADDR", "MASTER_PORT",
                                             "TORCHELASTIC_RESTART_COUNT")]
    return "-".join(parts), int(os.environ.get("RANK", "0"))


@contextlib.contextmanager
def _one_process() -> Iterator[None]:
    """Hide torchrun's WORLD_SIZE so that the Trainer inside trains in this process alone."""
    saved = os.environ.get("WORLD_SIZE")
    if saved is not None:
        os.environ["WORLD_SIZE"] = "1"
    try:
        yield
    finally:
        if saved is not None:
            os.environ["WORLD_SIZE"] = saved


def _wait_for_stage1(out: Path, token: Optional[str], poll_s: float = 0.5) -> dict[str, Any]:
    """The run's meta once rank 0 of this launch recorded a finished stage 1 (torchrun
    stops this rank when rank 0 fails, so waiting needs no timeout)."""
    while True:
        try:
            meta = read_meta_file(out)
        except ValueError:
            meta = None  # being replaced right now
        if meta and meta.get("launch") == token and "stage1" in (meta.get("stages") or {}):
            return meta
        time.sleep(poll_s)


def finished_stage1(run_dir: Path) -> Path:
    """The VQ-VAE of ``run_dir`` after checking that its stage 1 finished (and its digest).

    Raises:
        FileNotFoundError: no VQ-VAE file.
        ValueError: stage 1 of that run did not finish.
        ChecksumError: the file differs from its recorded digest.
    """
    meta = read_meta_file(run_dir)
    path = run_dir / STAGE1_FILE
    if not path.is_file():
        raise FileNotFoundError(f"--stage1-from {run_dir}: {STAGE1_FILE} is missing")
    done = meta is not None and (meta.get("complete") is True or "stage1" in (meta.get("stages") or {}))
    if not done:
        raise ValueError(f"--stage1-from {run_dir}: its stage 1 did not finish (no finished stage 1 in "
                         f"{META_NAME}); resume that run first")
    return verify_run_file(run_dir, meta, STAGE1_FILE, "stage-1 checkpoint")


class _Hints:
    """The two commands an unfinished run allows (resume / overwrite), as text."""

    def __init__(self, command: Optional[Sequence[str]], out: Path) -> None:
        self.command = list(command) if command else None
        self.out = out
        self.resume = self._with("--resume")
        self.overwrite = self._with("--overwrite")

    def _with(self, flag: str) -> str:
        if self.command is None:
            return f"train_run(cfg, {str(self.out)!r}, {flag[2:]}=True)"
        kept = [a for a in self.command if a not in ("--resume", "--overwrite")]
        return shlex.join(kept + [flag])


def _folder_state(out: Path, overwrite: bool, resume: bool, hints: _Hints) -> str:
    """"absent", "complete" or "incomplete"; raises when the flags do not allow going on."""
    from flowkit.train.lock import LOCK_NAME

    if not out.exists():
        return "absent"
    if not out.is_dir():
        raise ValueError(f"--out {out} is a file, not a folder")
    entries = [p for p in out.iterdir() if p.name != LOCK_NAME]
    if not entries:
        return "absent"
    if not ((out / RESOLVED_NAME).is_file() or (out / META_NAME).is_file()):
        raise ValueError(f"refusing to write into {out}: it is not empty and not a flowkit_motion run folder; "
                         "choose another --out")
    try:
        meta = read_meta_file(out)
    except ValueError:
        meta = None  # unreadable: treat as unfinished (resume rewrites it)
    if meta is not None and meta.get("complete") is True:
        if not (overwrite or resume):
            raise ValueError(f"run folder {out} holds a complete run; replace it with: {hints.overwrite} "
                             "(or choose another --out)")
        return "complete"
    if not (overwrite or resume):
        done = ", ".join((meta or {}).get("stages") or {}) or "none"
        raise ValueError(f"run folder {out} holds an unfinished run (finished stages: {done}); continue it with: "
                         f"{hints.resume} or start it over with: {hints.overwrite}")
    return "incomplete"


def _clear(out: Path) -> None:
    """Empty the run folder, keeping the lock this process holds."""
    from flowkit.train.lock import LOCK_NAME

    for p in out.iterdir():
        if p.name == LOCK_NAME:
            continue
        if p.is_dir() and not p.is_symlink():
            shutil.rmtree(p)
        else:
            p.unlink()


def _flatten(d: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    flat: dict[str, Any] = {}
    for k, v in d.items():
        if isinstance(v, Mapping):
            flat.update(_flatten(v, f"{prefix}{k}."))
        else:
            flat[f"{prefix}{k}"] = v
    return flat


def _same_config(cfg: Mapping[str, Any], saved: Mapping[str, Any], out: Path) -> None:
    """Refuse to resume with settings other than the run's (every differing key named)."""
    now, then = _flatten(cfg), _flatten(saved)
    diff = [f"{k} (run {then.get(k)!r}, now {now.get(k)!r})" for k in sorted(set(now) | set(then))
            if now.get(k) != then.get(k) and now.get(k) != "auto"]  # "auto" was resolved in the run
    if diff:
        raise ConfigError(f"--resume: {out} was trained with other settings: {', '.join(diff)}; resume with the "
                          "run's settings or start over with --overwrite")


@contextlib.contextmanager
def _interrupts_raise(out: Path, hints: _Hints) -> Iterator[dict[str, str]]:
    """Outside the Trainer (which checkpoints on a signal itself), SIGINT/SIGTERM stop the
    run with :class:`RunInterrupted` naming the phase, instead of a traceback or a silent exit."""
    from flowkit.cli_errors import signals_raise

    phase = {"name": "preparing"}

    def message(signum: int) -> str:
        return (f"{signal.Signals(signum).name} during {phase['name']}; {out} is incomplete (finished stages are "
                f"kept); resume with: {hints.resume}")

    with signals_raise(message, RunInterrupted):
        yield phase


def _stop_if_interrupted(result: Any, stage: str, out: Path, resume_command: Optional[str] = None) -> None:
    """A signal-stopped stage must not be recorded as a finished run."""
    if getattr(result, "interrupted", False):
        signum = getattr(result, "stop_signal", None) or signal.SIGINT
        hint = resume_command or f"train_run(cfg, {str(out)!r}, resume=True)"
        raise RunInterrupted(
            f"{stage} was interrupted at step {getattr(result, 'steps', '?')} (checkpoint saved); {out} is "
            f"incomplete; resume with: {hint}", signum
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


__all__ = ["finished_stage1", "load_clips", "stage1_arguments", "stage1_compatible", "train_run", "train_stage1"]
