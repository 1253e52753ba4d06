"""The stage-1 objective of the motion VQ-VAE for :class:`flowkit.train.Trainer`, and MPJPE."""

from __future__ import annotations

from typing import Any, Optional

import torch

from flowkit.types import LossOutput

from .model import MotionVQVAE


def _positions_from_batch(batch: Any) -> torch.Tensor:
    if isinstance(batch, (tuple, list)):
        if not batch:
            raise ValueError("batch is an empty tuple; expected x (B, T, J, 3) or (x, labels)")
        batch = batch[0]
    if not isinstance(batch, torch.Tensor):
        raise ValueError(f"batch must be a (B, T, J, 3) tensor or (x, labels), got {type(batch).__name__}")
    return batch


def vqvae_objective(model: MotionVQVAE, batch: Any, generator: Optional[torch.Generator] = None) -> LossOutput:
    """Stage-1 objective for :class:`flowkit.train.Trainer` (used without a coupler).

    Args:
        model: a :class:`MotionVQVAE`.
        batch: positions (B, T, J, 3) in metres, or a tuple/list ``(positions, labels)``.
        generator: unused (the quantiser's code resets draw from the global RNG).

    Returns:
        LossOutput with the eq.-3 loss and metrics ``recon``, ``commit``, ``codebook``,
        ``mpjpe_mm``, ``perplexity``, ``used_codes``, ``reset_codes``.

    Example:
        >>> m = MotionVQVAE(num_joints=21, frames=8, d_model=16, layers=1, heads=2, hidden=32,
        ...                 num_codes=32, code_dim=16)
        >>> out = vqvae_objective(m, torch.randn(2, 8, 21, 3) * 0.1)
        >>> sorted(out.metrics)[:3]
        ['codebook', 'commit', 'mpjpe_mm']
    """
    x = _positions_from_batch(batch)
    x = x.to(next(model.parameters()).device)
    _, out = model(x)
    metrics = {
        "recon": float(out.recon.detach()),
        "commit": float(out.commit.detach()),
        "codebook": float(out.codebook),
        "mpjpe_mm": 1000.0 * float(out.mpjpe_m),
        "perplexity": float(out.perplexity),
        "used_codes": float(out.used_codes),
        "reset_codes": float(out.reset_codes),
    }
    metrics.update({name: float(value) for name, value in out.extras.items()})
    return LossOutput(out.loss, metrics)


def mpjpe(x_hat: torch.Tensor, x: torch.Tensor, root_align: bool = True, root_joint: int = 0) -> torch.Tensor:
    """Mean per-joint position error per window, same units as the inputs.

    Args:
        x_hat, x: (B, T, J, 3) positions.
        root_align: subtract each frame's root joint from both before comparing (the
            standard "MPJPE after root alignment"); False compares the raw positions.
        root_joint: index of the root joint.

    Returns:
        (B,) errors.

    Example:
        >>> x = torch.zeros(1, 2, 3, 3); y = x.clone(); y[..., 0] += 1.0
        >>> float(mpjpe(y, x, root_align=False)[0]), float(mpjpe(y, x)[0])
        (1.0, 0.0)
    """
    if x_hat.shape != x.shape or x.dim() != 4:
        raise ValueError(f"x_hat {tuple(x_hat.shape)} and x {tuple(x.shape)} must both be (B, T, J, 3)")
    if root_align:
        x_hat = x_hat - x_hat[:, :, root_joint : root_joint + 1]
        x = x - x[:, :, root_joint : root_joint + 1]
    return torch.linalg.vector_norm(x_hat - x, dim=-1).mean(dim=(1, 2))
