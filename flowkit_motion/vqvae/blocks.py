"""Building blocks of the motion VQ-VAE's encoder and decoder (:class:`~flowkit_motion.vqvae.model.MotionVQVAE`).

- :class:`JointTransformer`: the spatial model, a Transformer over the J joint tokens of
  each frame (the encoder's per-frame summary and the "transformer" decoder head);
- :class:`TemporalGRU` and :class:`DilatedResidualStack`: the two temporal models over
  the frames (or latent steps), with one interface, (B, channels, T) in and out.
"""

from __future__ import annotations

from typing import Optional

import torch
from torch import nn


class JointTransformer(nn.Module):
    """Transformer over the J joint tokens of each frame, batch-first, fused attention.

    Args:
        num_joints: J tokens per frame.
        d_model: token width.
        layers: number of pre-norm Transformer encoder layers.
        heads: attention heads (must divide d_model).
        ff_mult: feed-forward width = ff_mult * d_model (PyTorch's default 2048 would
            dominate the cost at d_model = 64).
        dropout: dropout inside the layers.
    """

    def __init__(
        self, num_joints: int, d_model: int, layers: int, heads: int, ff_mult: int = 2, dropout: float = 0.0
    ) -> None:
        super().__init__()
        if d_model % heads:
            raise ValueError(f"heads={heads} must divide d_model={d_model}")
        self.joint_embed = nn.Parameter(torch.randn(num_joints, d_model) * 0.02)
        layer = nn.TransformerEncoderLayer(
            d_model,
            heads,
            dim_feedforward=ff_mult * d_model,
            dropout=dropout,
            activation="gelu",
            batch_first=True,
            norm_first=True,
        )
        self.encoder = nn.TransformerEncoder(layer, layers, enable_nested_tensor=False)
        self.norm = nn.LayerNorm(d_model)

    def forward(self, tokens: torch.Tensor, extra: Optional[torch.Tensor] = None) -> torch.Tensor:
        """(N, J, d_model) joint features (joint embedding added here) -> (N, J, d_model).

        ``extra`` (N, k, d_model) tokens (e.g. a CLS token) are appended without a joint
        embedding and returned after the J joints.
        """
        tokens = tokens + self.joint_embed
        if extra is not None:
            tokens = torch.cat([tokens, extra], dim=1)
        return self.norm(self.encoder(tokens))


class DilatedResidualStack(nn.Module):
    """Residual 1-D convolutions over time with growing dilation (``depth`` blocks, rate 3).

    Each block is GELU -> Conv1d(k=3, dilation 3**i) -> GELU -> Conv1d(k=1) plus the input,
    so ``depth`` = 3 sees 27 frames either side without any recurrence: the CPU-friendly
    alternative to the GRU (all frames in one batched convolution instead of T sequential
    matrix products). Input and output are (B, channels, T).
    """

    def __init__(self, channels: int, depth: int) -> None:
        super().__init__()
        self.blocks = nn.ModuleList(
            nn.Sequential(
                nn.GELU(),
                nn.Conv1d(channels, channels, 3, padding=3**i, dilation=3**i),
                nn.GELU(),
                nn.Conv1d(channels, channels, 1),
            )
            for i in range(depth)
        )

    def forward(self, h: torch.Tensor) -> torch.Tensor:
        for block in self.blocks:
            h = h + block(h)
        return h


class TemporalGRU(nn.Module):
    """(Bi)GRU over time followed by a projection back to ``channels``; (B, channels, T) in and out.

    The same interface as :class:`DilatedResidualStack`, so the encoder and decoder call
    either without knowing which one it is.
    """

    def __init__(self, channels: int, layers: int, bidirectional: bool) -> None:
        super().__init__()
        self.gru = nn.GRU(channels, channels, layers, batch_first=True, bidirectional=bidirectional)
        self.proj = nn.Linear(channels * (2 if bidirectional else 1), channels)

    def forward(self, h: torch.Tensor) -> torch.Tensor:
        return self.proj(self.gru(h.transpose(1, 2))[0]).transpose(1, 2)
