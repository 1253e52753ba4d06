"""Named hyperparameter presets of the stage-1 motion VQ-VAE ("paper", "cpu-quick", "cpu-quick-body").

A preset is plain data: the :class:`~flowkit_motion.vqvae.MotionVQVAE` options plus the
training schedule. The pipeline's TOML configs mirror these values; ``build_vqvae`` turns a
preset into a model, with per-option overrides.

Example:
    >>> from flowkit_motion.vqvae.presets import build_vqvae, get_preset
    >>> m = build_vqvae("cpu-quick", num_joints=21, frames=60)
    >>> get_preset("cpu-quick").batch_size
    32
"""

from __future__ import annotations

import inspect
from dataclasses import asdict, dataclass, replace
from typing import Any, Literal, Optional

from flowkit.registry import Registry

from .model import MotionVQVAE


@dataclass(frozen=True)
class VQVAEPreset:
    """Model options and training schedule of one preset.

    Attributes:
        name: preset name.
        model: keyword options of :class:`MotionVQVAE` (without num_joints / frames).
        batch_size: windows per optimiser step.
        lr: peak learning rate (Adam / AdamW).
        schedule: "step" (multiply by ``lr_decay`` every ``lr_decay_every`` epochs, the
            paper's schedule) or "cosine" (linear warm-up, cosine to ``lr_min_ratio * lr``
            over ``max_steps``).
        lr_decay, lr_decay_every: the step schedule's factor and period in epochs.
        lr_min_ratio: final lr / peak lr of the cosine schedule.
        warmup_steps: linear warm-up steps.
        epochs: passes over the training clips (one random window per clip per pass), or None.
        max_steps: optimiser steps, or None (then ``epochs`` decides).
        weight_decay: AdamW weight decay.
        grad_clip: max global gradient norm (None: no clipping).
        windows_per_clip: random 60-frame crops per training clip in the window pool (one
            Trainer epoch = this many passes over the clips).
        description: what the preset is for and how it was chosen.
    """

    name: str
    model: dict[str, Any]
    batch_size: int
    lr: float
    schedule: Literal["step", "cosine"] = "cosine"
    lr_decay: float = 0.98
    lr_decay_every: int = 10
    lr_min_ratio: float = 0.05
    warmup_steps: int = 50
    epochs: Optional[int] = None
    max_steps: Optional[int] = None
    weight_decay: float = 0.0
    grad_clip: Optional[float] = 1.0
    windows_per_clip: int = 1
    description: str = ""

    def to_dict(self) -> dict[str, Any]:
        """Plain-dict copy (for TOML/JSON configs and run folders)."""
        return asdict(self)


PAPER = VQVAEPreset(
    name="paper",
    model=dict(
        d_model=64,
        layers=4,
        heads=8,
        ff_mult=4,
        hidden=256,
        gru_layers=1,
        bidirectional=True,
        pool="cls",
        downsample=4,
        num_codes=512,
        code_dim=512,
        beta=0.25,
        ema=True,
        decay=0.99,
        reset_dead=True,
        reset_threshold=1.0,
        init_from_data=True,
        decoder_head="transformer",
        decoder_layers=4,
        dropout=0.1,
        reduction="mean",
    ),
    batch_size=128,
    # the paper's 1e-2 diverged with Adam (docs/vqvae.md, "paper lr") while 1e-3 trained;
    # pass lr=1e-2 in train_options to run the paper's value.
    lr=1e-3,
    schedule="step",
    lr_decay=0.98,
    lr_decay_every=10,
    warmup_steps=0,
    epochs=500,
    windows_per_clip=10,
    description=(
        "Paper Sec. 5.1: 4 Transformer layers x 8 heads, codebook 512 x 512, batch 128, "
        "lr decayed x0.98 every 10 epochs, 500 epochs. Not stated by the paper and chosen "
        "here: d_model 64, GRU width 256, CLS-token frame summary, temporal downsampling x4 "
        "(T2M-GPT, whose 512 x 512 codebook the paper matches), beta 0.25, EMA codebook with "
        "dead-code reset. lr 1e-3 instead of the paper's 1e-2, which diverged in a measured "
        "short run (docs/vqvae.md). Meant for a GPU."
    ),
)

CPU_QUICK = VQVAEPreset(
    name="cpu-quick",
    model=dict(
        d_model=32,
        layers=1,
        heads=2,
        ff_mult=2,
        hidden=128,
        temporal="conv",
        conv_depth=3,
        pool="flatten",
        downsample=4,
        num_codes=512,
        code_dim=64,
        beta=0.25,
        ema=True,
        decay=0.9,
        reset_dead=True,
        reset_threshold=0.1,
        init_from_data=True,
        decoder_head="mlp",
        decoder_layers=1,
        dropout=0.0,
        reduction="mean",
        recon_space="root_relative",
    ),
    batch_size=32,
    lr=2e-3,
    schedule="cosine",
    lr_min_ratio=0.05,
    warmup_steps=50,
    max_steps=1000,
    weight_decay=0.0,
    grad_clip=1.0,
    windows_per_clip=4,
    description=(
        "Trains stage 1 in about 4-5 minutes on 2 CPU cores: one joint-Transformer layer "
        "(d_model 32, 2 heads; attention on 21-token sequences is the CPU bottleneck and its "
        "cost grows with the head count), flattened frame summary, dilated residual temporal "
        "convolutions (width 128, 3 blocks, dilation 1/3/9) instead of the paper's GRU "
        "(they reconstruct better for the same steps: docs/vqvae.md), x4 temporal "
        "downsampling (60 frames -> 15 codes), codebook 512 x 64 with EMA "
        "(decay 0.9) and dead-code reset below 0.1 assignments per batch (batch 32 gives ~1 "
        "latent per code), root-relative reconstruction loss, per-frame MLP decoder head, "
        "batch 32, Adam lr 2e-3 with warm-up and cosine decay over 1000 steps. Its test "
        "reconstruction error: docs/vqvae.md."
    ),
)

CPU_QUICK_BODY = replace(
    CPU_QUICK,
    name="cpu-quick-body",
    model=dict(
        CPU_QUICK.model,
        output="body",
        output_spacing=2,
        velocity_weight=1.0,
        acceleration_weight=1.0,
        contact_weight=1.0,
        twist_weight=0.1,
        root_rotation_weight=0.1,
    ),
    description=(
        "cpu-quick with a decoder whose output is a body: per-frame 6-D joint rotations, root "
        "height, planar root displacement and heading rate, turned into positions by forward "
        "kinematics on the dataset's rest skeleton (rigid bones by construction, root path "
        "integrated), every channel a cubic B-spline through one head output per 2 frames "
        "(no per-frame jitter); velocity, acceleration and foot-contact loss terms, a small "
        "twist penalty so the rotations are the ones the project's inverse kinematics picks, and "
        "a root-rotation term against the data's (without it the hips' heading drifted 15 degrees). "
        'Measured against cpu-quick in docs/vqvae.md ("A decoder whose output is a body").'
    ),
)

PRESETS = Registry(None, "VQ-VAE preset", factories=False)
for _preset in (PAPER, CPU_QUICK, CPU_QUICK_BODY):
    PRESETS.register(_preset.name, _preset)


def get_preset(name: str) -> VQVAEPreset:
    """The preset called ``name``.

    Raises:
        flowkit.registry.UnknownNameError: unknown name (a ``ValueError``; the message
            lists the known ones and the closest).
    """
    return PRESETS.get(name)


def build_vqvae(preset: str, num_joints: int, frames: int, **overrides: Any) -> MotionVQVAE:
    """Build a :class:`MotionVQVAE` from a named preset.

    Args:
        preset: "paper", "cpu-quick" or "cpu-quick-body".
        num_joints: joints per frame of the dataset (21 for Bandai-Namco-2).
        frames: window length (60).
        **overrides: MotionVQVAE options replacing the preset's values.

    Returns:
        An untrained model (call ``set_normalization`` with training windows before training).

    Raises:
        ValueError: unknown preset; TypeError: an override that MotionVQVAE does not take.

    Example:
        >>> build_vqvae("paper", 21, 60).quantizer.num_codes
        512
    """
    prof = get_preset(preset)
    allowed = set(inspect.signature(MotionVQVAE.__init__).parameters) - {"self", "num_joints", "frames"}
    unknown = sorted(set(overrides) - allowed)
    if unknown:
        raise TypeError(f"unknown VQ-VAE option(s) {unknown}; known: {sorted(allowed)}")
    options = {**prof.model, **overrides}
    return MotionVQVAE(num_joints=num_joints, frames=frames, **options)
