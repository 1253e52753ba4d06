"""Stage 1 of DSDFM: train the motion VQ-VAE with the flowkit Trainer, evaluate, save, load.

``train_vqvae`` draws a pool of random 60-frame training windows (``windows_per_clip`` per
clip, each pass re-cropped), fits the normalisation statistics on it, trains with
:class:`flowkit.train.Trainer` and :func:`~flowkit_motion.vqvae.objective.vqvae_objective`
(no coupler: each batch of windows goes to the objective as is), then measures the
reconstruction error on held-out windows and writes ``vqvae.pt`` into the run folder.

Example (about 4 minutes on 2 idle cores)::

    from flowkit_motion.data import load_dataset
    from flowkit_motion.vqvae.train import train_vqvae
    res = train_vqvae(load_dataset("bandai-namco-2", split="train"), "cpu-quick",
                      test=load_dataset("bandai-namco-2", split="test"), run_dir="runs/vq")
    print(res.metrics["test_mpjpe_mm"])
"""

from __future__ import annotations

import io
import math
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Optional, Union

import numpy as np
import torch

from flowkit.checks import check_positive_int
from flowkit.checksum import load_failure
from flowkit.cli_errors import CorruptFileError
from flowkit.fileio import atomic_write_bytes
from flowkit.train import TrainConfig, Trainer

from .model import MotionVQVAE
from .objective import mpjpe, vqvae_objective
from .presets import VQVAEPreset, build_vqvae, get_preset

CHECKPOINT_FORMAT = "flowkit-motion-vqvae"
CHECKPOINT_FILE = "vqvae.pt"  # inside a training folder
CHECKPOINT_VERSION = 3

# version 1 (before the ``temporal`` option) named the GRUs enc_gru / enc_gru_proj /
# dec_gru / dec_gru_proj; version 2 nests them as enc_temporal.{gru,proj}; version 3 adds
# the decoder options (``output``, ``output_spacing``, the skeleton, the extra loss
# weights), whose defaults are version 2's decoder. Old files load.
_V1_KEYS = {
    "enc_gru.": "enc_temporal.gru.",
    "enc_gru_proj.": "enc_temporal.proj.",
    "dec_gru.": "dec_temporal.gru.",
    "dec_gru_proj.": "dec_temporal.proj.",
}


def _upgrade_state_dict(state_dict: dict[str, Any], version: int) -> dict[str, Any]:
    if version >= 2:
        return state_dict
    out = {}
    for key, value in state_dict.items():
        prefix = next((p for p in _V1_KEYS if key.startswith(p)), None)
        out[key if prefix is None else _V1_KEYS[prefix] + key[len(prefix) :]] = value
    return out


@dataclass
class Stage1Result:
    """What :func:`train_vqvae` returns.

    Attributes:
        model: the trained model (eval mode, on CPU).
        metrics: train/test reconstruction numbers (``test_mpjpe_mm`` is root-aligned MPJPE),
            codebook usage, ``steps``, ``wall_s`` (training only) and parameter counts.
        run_dir: the run folder (None when nothing was written).
        checkpoint: path of ``vqvae.pt`` (None without a run folder).
        train_result: the Trainer's :class:`flowkit.train.TrainResult`.
    """

    model: MotionVQVAE
    metrics: dict[str, float] = field(default_factory=dict)
    run_dir: Optional[Path] = None
    checkpoint: Optional[Path] = None
    train_result: Any = None


# ---------------------------------------------------------------------------- data
def _as_windows(data: Any, name: str) -> torch.Tensor:
    """(N, T, J, 3) float tensor from an array, a tensor or an (x, labels) pair."""
    if isinstance(data, (tuple, list)) and len(data) == 2:
        data = data[0]
    if isinstance(data, np.ndarray):
        data = torch.from_numpy(np.ascontiguousarray(data, dtype=np.float32))
    if not isinstance(data, torch.Tensor):
        raise ValueError(
            f"{name} must be a MotionClips (with .windows), an array/tensor (N, T, J, 3) or (windows, labels), "
            f"got {type(data).__name__}"
        )
    if data.dim() != 4 or data.shape[-1] != 3:
        raise ValueError(f"{name} must have shape (N, T, J, 3), got {tuple(data.shape)}")
    if data.shape[0] == 0:
        raise ValueError(f"{name} is empty (0 windows)")
    if not bool(torch.isfinite(data).all()):
        raise ValueError(f"{name} contains NaN or inf values")
    return data.float()


def window_pool(data: Any, frames: int, windows_per_clip: int, seed: int, name: str = "data") -> torch.Tensor:
    """Training windows: ``windows_per_clip`` random crops per clip (MotionClips), or ``data`` as is.

    Args:
        data: a MotionClips-like object with ``.windows(length, mode, rng)``, or windows.
        frames: window length.
        windows_per_clip: random crops per clip (each drawn with its own seeded rng).
        seed: base seed of the crops.
        name: argument name for error messages.

    Returns:
        (N, frames, J, 3) float32 tensor.
    """
    check_positive_int(windows_per_clip, "windows_per_clip")
    if hasattr(data, "windows"):
        if len(data) == 0:
            raise ValueError(f"{name} holds no clips")
        parts = [
            data.windows(frames, mode="random", rng=np.random.default_rng([seed, k]))[0]
            for k in range(windows_per_clip)
        ]
        return torch.from_numpy(np.concatenate(parts))
    x = _as_windows(data, name)
    if x.shape[1] != frames:
        raise ValueError(f"{name} has windows of {x.shape[1]} frames but frames={frames}")
    return x


def rest_skeleton(data: Any, pool: torch.Tensor) -> dict[str, Any]:
    """``parents`` and ``rest_offsets`` of a body decoder for ``data``'s skeleton.

    The skeleton's own rest offsets (a BVH dataset's OFFSETs: Bandai-Namco-2's reproduce its
    bone lengths to 0.01 mm) when it has them; otherwise the first training frame's bone
    vectors scaled to the mean bone lengths of the pool (the rest directions only fix what
    the rotations are relative to).

    Raises:
        ValueError: ``data`` carries no skeleton (plain windows).
    """
    skel = getattr(data, "skeleton", None)
    if skel is None:
        raise ValueError("data: output='body' needs clips with a skeleton (or pass parents= and rest_offsets=)")
    parents = [int(p) for p in skel.parents]
    if skel.rest_offsets is not None:
        offsets = np.asarray(skel.rest_offsets, dtype=np.float64)
    else:
        x = pool.double().numpy()
        par = np.asarray(parents)
        bones = x - np.where(par[None, None, :, None] >= 0, x[:, :, np.maximum(par, 0)], x)
        lengths = np.linalg.norm(bones, axis=-1).mean(axis=(0, 1))
        first = bones[0, 0]
        norm = np.linalg.norm(first, axis=-1, keepdims=True)
        offsets = np.where(norm > 1e-9, first / np.maximum(norm, 1e-9), 0.0) * lengths[:, None]
    return {"parents": parents, "rest_offsets": offsets.tolist()}


def eval_windows(data: Any, frames: int, name: str = "test") -> torch.Tensor:
    """Deterministic evaluation windows (the centred window of each clip) or ``data`` as is."""
    if hasattr(data, "windows"):
        if len(data) == 0:
            raise ValueError(f"{name} holds no clips")
        return torch.from_numpy(data.windows(frames, mode="eval")[0])
    return _as_windows(data, name)


# ---------------------------------------------------------------------------- evaluation
@torch.no_grad()
def evaluate_reconstruction(model: MotionVQVAE, windows: Any, batch_size: int = 256) -> dict[str, float]:
    """Reconstruction error and codebook usage of ``model`` on ``windows`` (N, T, J, 3) metres.

    Args:
        model: a trained :class:`MotionVQVAE` (switched to eval mode for the call).
        windows: array/tensor (N, T, J, 3) or (windows, labels), or a MotionClips (eval windows).
        batch_size: windows per forward pass.

    Returns:
        ``mpjpe_mm`` (root-aligned MPJPE, mm), ``mpjpe_raw_mm`` (positions as given),
        ``perplexity`` and ``used_codes`` of the codes assigned to these windows, ``n``.

    Example:
        >>> m = build_vqvae("cpu-quick", 21, 60)
        >>> sorted(evaluate_reconstruction(m, torch.zeros(2, 60, 21, 3)))[:2]
        ['mpjpe_mm', 'mpjpe_raw_mm']
    """
    x = eval_windows(windows, model.frames, "windows")
    check_positive_int(batch_size, "batch_size")
    was_training = model.training
    model.eval()
    device = next(model.parameters()).device
    aligned, raw, codes = [], [], []
    try:
        for i in range(0, x.shape[0], batch_size):
            xb = x[i : i + batch_size].to(device)
            zq, c, _ = model.quantize(model.encode(xb))
            xh = model.decode(zq)
            aligned.append(mpjpe(xh, xb, root_joint=model.root_joint).cpu())
            raw.append(mpjpe(xh, xb, root_align=False).cpu())
            codes.append(c.reshape(-1).cpu())
    finally:
        model.train(was_training)
    counts = torch.bincount(torch.cat(codes), minlength=model.quantizer.num_codes).double()
    p = counts / counts.sum()
    return {
        "mpjpe_mm": 1000.0 * float(torch.cat(aligned).mean()),
        "mpjpe_raw_mm": 1000.0 * float(torch.cat(raw).mean()),
        "perplexity": float(torch.exp(-(p * torch.log(p + 1e-12)).sum())),
        "used_codes": float((counts > 0).sum()),
        "n": float(x.shape[0]),
    }


# ---------------------------------------------------------------------------- save / load
def save_vqvae(model: MotionVQVAE, path: Union[str, os.PathLike], **extra: Any) -> Path:
    """Write the model (its constructor options, weights and buffers) atomically to ``path``.

    ``extra`` plain values (preset name, metrics) are stored alongside.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    state = {
        "format": CHECKPOINT_FORMAT,
        "version": CHECKPOINT_VERSION,
        "config": dict(model.config),
        "state_dict": {k: v.detach().cpu() for k, v in model.state_dict().items()},
        **extra,
    }
    buf = io.BytesIO()  # serialise first: a full disk then fails in a plain write naming the file
    torch.save(state, buf)
    atomic_write_bytes(path, buf.getvalue())
    return path


def load_vqvae(path: Union[str, os.PathLike], device: Union[str, torch.device] = "cpu") -> MotionVQVAE:
    """Load a model written by :func:`save_vqvae` (a file, or a run folder holding ``vqvae.pt``).

    Raises:
        ValueError: the file is missing or is not a flowkit VQ-VAE checkpoint
            (:class:`flowkit.cli_errors.CorruptFileError`, exit 1, when it is unreadable).
    """
    path = Path(path)
    if path.is_dir():
        path = path / CHECKPOINT_FILE
    if not path.is_file():
        raise ValueError(f"path: no VQ-VAE checkpoint at {path}")
    try:
        state = torch.load(path, map_location=device, weights_only=True)
    except Exception as exc:  # a truncated or foreign file: say which one
        raise CorruptFileError(f"path: {path} is not a readable VQ-VAE checkpoint ({load_failure(exc)})") from exc
    if not isinstance(state, dict) or state.get("format") != CHECKPOINT_FORMAT:
        raise ValueError(
            f"path: {path} is not a flowkit VQ-VAE checkpoint"
            f" (format {state.get('format') if isinstance(state, dict) else None!r})"
        )
    version = int(state.get("version", 1))
    if version > CHECKPOINT_VERSION:
        raise ValueError(
            f"path: {path} was written by a newer flowkit_motion (checkpoint version {version} > "
            f"{CHECKPOINT_VERSION}); upgrade flowkit_motion to load it"
        )
    model = MotionVQVAE(**state["config"])
    model.load_state_dict(_upgrade_state_dict(state["state_dict"], version))
    return model.to(device).eval()


# ---------------------------------------------------------------------------- training
def preset_train_config(preset: VQVAEPreset, windows_per_clip: int, **changes: Any) -> "Any":
    """The :class:`flowkit.train.TrainConfig` of a preset.

    The pool holds ``windows_per_clip`` crops per clip, so one Trainer epoch is that many
    passes over the clips: the paper's "500 epochs, x0.98 every 10 epochs" (counted in
    passes over the clips) becomes ``ceil(500 / k)`` pool epochs with a step every
    ``10 / k`` pool epochs (k must divide ``lr_decay_every`` for an exact match).
    """
    epochs = None if preset.epochs is None else max(1, math.ceil(preset.epochs / windows_per_clip))
    options: dict[str, Any] = dict(
        max_steps=preset.max_steps,
        epochs=epochs,
        batch_size=preset.batch_size,
        optimizer="adamw" if preset.weight_decay else "adam",
        lr=preset.lr,
        weight_decay=preset.weight_decay,
        grad_clip=preset.grad_clip,
        lr_schedule=preset.schedule,
        lr_gamma=preset.lr_decay,
        lr_step_epochs=max(1, round(preset.lr_decay_every / windows_per_clip)),
        lr_min=preset.lr * preset.lr_min_ratio,
        warmup_steps=preset.warmup_steps,
        # the VQ-VAE is used as trained (an EMA of encoder weights would not match the
        # EMA codebook buffers), so the Trainer's weight EMA is a plain copy
        ema_decay=0.0,
        prefetch_coupling=False,
        tensorboard=False,
        device="auto",
        log_every=50,
    )
    options.update(changes)
    return TrainConfig(**options)


def train_vqvae(
    data: Any,
    preset: str = "cpu-quick",
    *,
    test: Any = None,
    run_dir: Union[str, os.PathLike, None] = None,
    max_steps: Optional[int] = None,
    epochs: Optional[int] = None,
    frames: int = 60,
    windows_per_clip: Optional[int] = None,
    seed: int = 0,
    resume: bool = False,
    train_options: Optional[dict[str, Any]] = None,
    resume_command: Optional[str] = None,
    **model_overrides: Any,
) -> Stage1Result:
    """Train the stage-1 VQ-VAE of a preset and measure it.

    Args:
        data: training clips (``load_dataset(..., split="train")``) or windows (N, T, J, 3).
        preset: "cpu-quick" or "paper" (see :mod:`flowkit_motion.vqvae.presets`).
        test: held-out clips or windows for the final reconstruction error (optional).
        run_dir: folder for the Trainer's logs/checkpoints and ``vqvae.pt``; None = nothing
            written.
        max_steps, epochs: override the preset's training length (epochs count passes over
            the window pool).
        frames: window length.
        windows_per_clip: random crops per clip in the pool (default: the preset's).
        seed: seed of the crops, the initialisation and the Trainer.
        resume: continue the Trainer's newest checkpoint in ``run_dir``.
        train_options: extra :class:`flowkit.train.TrainConfig` fields (e.g. ``progress``).
        resume_command: the command printed after SIGINT/SIGTERM (default: the Trainer's).
        **model_overrides: MotionVQVAE options replacing the preset's.

    Returns:
        :class:`Stage1Result` with the trained model and its measured numbers.
    """
    prof = get_preset(preset)
    check_positive_int(frames, "frames")
    k = windows_per_clip if windows_per_clip is not None else prof.windows_per_clip
    pool = window_pool(data, frames, k, seed)
    if {**prof.model, **model_overrides}.get("output") == "body" and "parents" not in model_overrides:
        model_overrides = {**model_overrides, **rest_skeleton(data, pool)}
    torch.manual_seed(seed)
    model = build_vqvae(preset, num_joints=pool.shape[2], frames=frames, **model_overrides)
    model.set_normalization(pool)
    changes: dict[str, Any] = dict(seed=seed, **(train_options or {}))
    if max_steps is not None or epochs is not None:
        changes.update(max_steps=max_steps, epochs=epochs)
    cfg = preset_train_config(prof, k, **changes)
    trainer = Trainer(
        model, vqvae_objective, pool, cfg, run_dir=run_dir, resume_command=resume_command, stage="stage 1 (VQ-VAE)"
    )
    t0 = time.perf_counter()
    result = trainer.fit(resume=resume)
    wall = time.perf_counter() - t0
    model = trainer.model.cpu().eval()

    metrics: dict[str, float] = {"steps": float(result.steps), "wall_s": wall, "windows": float(pool.shape[0])}
    metrics.update({f"params_{k_}": float(v) for k_, v in model.num_parameters().items()})
    metrics.update({f"codebook_{k_}": v for k_, v in model.quantizer.usage().items()})
    metrics.update({f"train_{k_}": v for k_, v in result.metrics.items()})
    if test is not None:
        metrics.update(
            {f"test_{k_}": v for k_, v in evaluate_reconstruction(model, eval_windows(test, frames)).items()}
        )
    out_dir = Path(run_dir) if run_dir is not None else None
    ckpt = None
    if out_dir is not None and not result.interrupted and trainer.is_main:  # never a half-trained model
        ckpt = save_vqvae(model, out_dir / CHECKPOINT_FILE, preset=preset, metrics=metrics)
    return Stage1Result(model=model, metrics=metrics, run_dir=out_dir, checkpoint=ckpt, train_result=result)
