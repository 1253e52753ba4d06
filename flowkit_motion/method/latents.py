"""Stage-2 inputs: training windows, their VQ-VAE latents and the normalisation the flow sees.

The flow sees ``(z - mean) / std`` with per-channel statistics of the training latents
(``normalize = "channel"``: one mean/std per latent dimension D, pooled over clips and
tokens; ``"token"``: one per (token, dimension); ``"none"``). The statistics are stored in
the run and undone before decoding, so the Gaussian prior N(0, I) at t = 1 matches the
data's scale at t = 0.

Example:
    >>> import torch
    >>> z = torch.randn(8, 15, 4) * 3 + 1
    >>> stats = LatentStats.fit(z, "channel")
    >>> torch.allclose(stats.denormalize(stats.normalize(z)), z, atol=1e-5)
    True
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
from typing import Any, Mapping, Optional

import numpy as np
import torch
from torch import nn

from flowkit.progress import track


# -- latent statistics -----------------------------------------------------------------
@dataclass
class LatentStats:
    """Mean/std used to normalise latents (shapes (D,) for "channel", (L, D) for "token")."""

    mode: str
    mean: torch.Tensor
    std: torch.Tensor

    @classmethod
    def fit(cls, z: torch.Tensor, mode: str = "channel", min_std: float = 1e-6) -> "LatentStats":
        """Statistics of training latents ``z`` (N, L, D).

        Raises:
            ValueError: ``z`` is not a non-empty (N, L, D) tensor or ``mode`` is unknown.
        """
        if not isinstance(z, torch.Tensor) or z.dim() != 3 or z.shape[0] == 0:
            raise ValueError(f"latents must be a non-empty (N, L, D) tensor, got {getattr(z, 'shape', type(z))}")
        z = z.detach().double()
        if mode == "channel":
            mean, std = z.mean(dim=(0, 1)), z.std(dim=(0, 1))
        elif mode == "token":
            mean, std = z.mean(dim=0), z.std(dim=0) if z.shape[0] > 1 else torch.ones_like(z[0])
        elif mode == "none":
            mean, std = torch.zeros(z.shape[-1], dtype=z.dtype), torch.ones(z.shape[-1], dtype=z.dtype)
        else:
            raise ValueError(f"normalize must be 'channel', 'token' or 'none', got {mode!r}")
        # a dead channel (constant) keeps std 1 rather than blowing up to 1/eps
        std = torch.where(std > min_std, std, torch.ones_like(std))
        return cls(mode, mean.float(), std.float())

    def normalize(self, z: torch.Tensor) -> torch.Tensor:
        return (z - self.mean.to(z)) / self.std.to(z)

    def denormalize(self, z: torch.Tensor) -> torch.Tensor:
        return z * self.std.to(z) + self.mean.to(z)

    def state_dict(self) -> dict[str, Any]:
        return {"mode": self.mode, "mean": self.mean.clone(), "std": self.std.clone()}

    @classmethod
    def from_state_dict(cls, state: Mapping[str, Any]) -> "LatentStats":
        return cls(str(state["mode"]), state["mean"].float(), state["std"].float())


# -- latents -------------------------------------------------------------------------------
def training_windows(clips: Any, window: int, windows_per_clip: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """``windows_per_clip`` random ``window``-frame windows of every clip, with labels.

    Window ``k * N + i`` comes from clip ``i`` (see :func:`training_styles`).

    Returns:
        ``(x (N * windows_per_clip, window, J, 3) float32, labels (N * windows_per_clip,))``.

    Raises:
        ValueError: the clip set is empty or ``windows_per_clip`` < 1.
    """
    if windows_per_clip < 1:
        raise ValueError(f"stage2.windows_per_clip must be >= 1, got {windows_per_clip}")
    if len(clips.positions) == 0:
        raise ValueError("the training split holds no clips: cannot extract latents from an empty dataset")
    rng = np.random.default_rng(seed)
    xs, ys = [], []
    for _ in range(windows_per_clip):
        x, y = clips.windows(length=window, mode="random", rng=rng)
        xs.append(x)
        ys.append(np.asarray(y))
    return np.concatenate(xs), np.concatenate(ys).astype(np.int64)


def training_styles(clips: Any, windows_per_clip: int) -> np.ndarray:
    """Style labels of the windows :func:`training_windows` returns (same order; -1 = none)."""
    return np.tile(np.asarray(clips.styles, dtype=np.int64), windows_per_clip)


@torch.no_grad()
def extract_latents(
    vqvae: nn.Module,
    x: np.ndarray | torch.Tensor,
    latent: str = "z",
    batch_size: int = 256,
    progress: Optional[bool] = False,
) -> torch.Tensor:
    """Encode motions (N, T, J, 3) to latents (N, L, D): the encoder output or its codes.

    Args:
        vqvae: a trained :class:`flowkit_motion.vqvae.MotionVQVAE` (put in eval mode).
        x: motion windows in metres.
        latent: "z" (encoder output) or "zq" (nearest codebook vectors).
        batch_size: windows per forward pass.
        progress: a tqdm bar (None: only on a terminal); progress lines where stdout is
            not a terminal unless False (:mod:`flowkit.progress`).
    """
    if latent not in ("z", "zq"):
        raise ValueError(f"stage2.latent must be 'z' or 'zq', got {latent!r}")
    x = torch.as_tensor(np.asarray(x), dtype=torch.float32)
    if x.dim() != 4 or x.shape[0] == 0:
        raise ValueError(f"motions must be a non-empty (N, T, J, 3) array, got shape {tuple(x.shape)}")
    was_training = vqvae.training
    vqvae.eval()
    device = next(vqvae.parameters()).device
    out = []
    for s in track(range(0, x.shape[0], batch_size), "encode latents", unit="batch", progress=progress):
        z = vqvae.encode(x[s : s + batch_size].to(device))
        if latent == "zq":
            z = vqvae.quantize(z)[0]
        out.append(z.float().cpu())
    vqvae.train(was_training)
    return torch.cat(out)


def max_pairwise_distance(z: torch.Tensor, max_rows: int = 4096, seed: int = 0) -> float:
    """Largest Euclidean distance between two rows of ``z`` (N, ...) (rows subsampled to ``max_rows``).

    VE-SDE's sigma_max (Song & Ermon 2020, technique 1): the prior must cover every
    pair of training points.
    """
    flat = z.reshape(z.shape[0], -1).double()
    if flat.shape[0] > max_rows:
        g = torch.Generator().manual_seed(seed)
        flat = flat[torch.randperm(flat.shape[0], generator=g)[:max_rows]]
    best = 0.0
    for s in range(0, flat.shape[0], 1024):
        best = max(best, float(torch.cdist(flat[s : s + 1024], flat).max()))
    return best


def resolve_auto_options(cfg: dict[str, Any], z_normalized: torch.Tensor) -> dict[str, Any]:
    """Replace ``"auto"`` values (VE-SDE ``sigma_max``) by numbers measured on the latents.

    Returns a copy of ``cfg``; the run saves this copy so sampling reuses the same numbers.
    """
    cfg = copy.deepcopy(cfg)
    measured: Optional[float] = None
    for sec in ("objective", "sampler"):
        section = cfg["stage2"][sec]
        if section.get("sigma_max") == "auto":
            if measured is None:
                measured = round(max_pairwise_distance(z_normalized), 4)
            section["sigma_max"] = measured
    return cfg


__all__ = [
    "LatentStats",
    "extract_latents",
    "max_pairwise_distance",
    "resolve_auto_options",
    "training_styles",
    "training_windows",
]
