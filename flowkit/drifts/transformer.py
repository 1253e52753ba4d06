"""``transformer``: a drift network over token sequences (B, L, D), DiT-style.

Tokens are projected to ``width``, get a learned positional embedding, and pass through
``depth`` pre-norm blocks (self-attention through torch's fused
``scaled_dot_product_attention``, then an MLP). Time and class enter by **adaLN-Zero
modulation** (Peebles & Xie, DiT, 2023): the conditioning vector c = emb(t) + emb(label)
produces, per block, a shift, a scale and a gate for both sub-layers, applied to the
parameter-free LayerNorm output. Compared with a prepended conditioning token this puts
t into every token of every layer directly (the drift of a flow changes strongly with t)
at no extra sequence length, and DiT measured it as the best of the variants.

Zero initialisation: the gates and the output layer start at zero, so every block starts
as the identity and the initial drift is exactly 0. Training then starts from the
"do-nothing" flow instead of a random vector field whose scale depends on depth, which
keeps the first updates of a deep network stable and makes one-step samples of an
untrained model equal their input noise (easy to recognise in tests and logs).
"""

from __future__ import annotations

from typing import Optional, Union

import torch
import torch.nn.functional as F
from torch import nn

from flowkit.checks import check_positive, check_positive_int, check_tensor
from flowkit.drifts._registry import register
from flowkit.drifts.base import check_drift_inputs
from flowkit.drifts.mlp import ConditionEmbedding, check_num_classes


def _modulate(x: torch.Tensor, shift: torch.Tensor, scale: torch.Tensor) -> torch.Tensor:
    return x * (1 + scale[:, None]) + shift[:, None]


class AdaLNBlock(nn.Module):
    """Pre-norm Transformer block whose norms are modulated by a conditioning vector.

    Args:
        width: token width.
        heads: attention heads (``width`` must be divisible by it).
        mlp_ratio: MLP hidden width / ``width``.
        dropout: dropout on attention weights and after the MLP activation (training only).
    """

    def __init__(self, width: int, heads: int, mlp_ratio: float, dropout: float) -> None:
        super().__init__()
        self.heads = heads
        self.dropout = dropout
        self.norm1 = nn.LayerNorm(width, elementwise_affine=False, eps=1e-6)
        self.qkv = nn.Linear(width, 3 * width)
        self.proj = nn.Linear(width, width)
        self.norm2 = nn.LayerNorm(width, elementwise_affine=False, eps=1e-6)
        hidden = max(1, int(round(width * mlp_ratio)))
        self.mlp = nn.Sequential(
            nn.Linear(width, hidden), nn.GELU(approximate="tanh"), nn.Dropout(dropout), nn.Linear(hidden, width)
        )
        self.ada = nn.Sequential(nn.SiLU(), nn.Linear(width, 6 * width))
        # adaLN-Zero: gates (and shifts/scales) start at zero, so the block is the identity
        nn.init.zeros_(self.ada[1].weight)
        nn.init.zeros_(self.ada[1].bias)

    def forward(self, x: torch.Tensor, c: torch.Tensor) -> torch.Tensor:
        b, n, w = x.shape
        shift1, scale1, gate1, shift2, scale2, gate2 = self.ada(c).chunk(6, dim=-1)
        h = _modulate(self.norm1(x), shift1, scale1)
        q, k, v = self.qkv(h).view(b, n, 3, self.heads, w // self.heads).permute(2, 0, 3, 1, 4)
        a = F.scaled_dot_product_attention(q, k, v, dropout_p=self.dropout if self.training else 0.0)
        x = x + gate1[:, None] * self.proj(a.transpose(1, 2).reshape(b, n, w))
        h = _modulate(self.norm2(x), shift2, scale2)
        return x + gate2[:, None] * self.mlp(h)


@register("transformer")
class TransformerDrift(nn.Module):
    """Transformer drift ``v(z, t, cond)`` for token sequences of shape (B, seq_len, dim).

    Args:
        dim: token size (last axis of ``z``).
        seq_len: number of tokens L.
        width: model width.
        depth: number of blocks.
        heads: attention heads (``width % heads == 0``).
        num_classes: classes for conditioning: an int (``cond`` (B,)), a tuple of class
            counts for several factors (``cond`` (B, K)), or None; label ``num_classes``
            (per factor: its count; or ``cond=None``) is the null class for guidance.
        dropout: dropout probability in [0, 1) (attention weights and MLPs).
        mlp_ratio: MLP hidden width / width.
        patch: consecutive input tokens merged into one network token (DiT's patch size;
            ``seq_len % patch == 0``). The network then runs on ``seq_len / patch`` tokens
            of ``patch * dim`` values, so a latent sequence twice as long costs about what
            the shorter one did.

    Example:
        >>> import torch, flowkit
        >>> net = flowkit.drifts.build("transformer", dim=8, seq_len=4, width=32, depth=1, heads=2)
        >>> net(torch.randn(3, 4, 8), torch.rand(3)).abs().max().item()  # zero-initialised
        0.0
    """

    def __init__(
        self,
        dim: int,
        seq_len: int,
        width: int = 256,
        depth: int = 4,
        heads: int = 4,
        num_classes: Union[int, tuple, list, None] = None,
        dropout: float = 0.0,
        mlp_ratio: float = 4.0,
        patch: int = 1,
    ) -> None:
        super().__init__()
        self.dim = check_positive_int(dim, "dim")
        self.seq_len = check_positive_int(seq_len, "seq_len")
        check_positive_int(width, "width")
        check_positive_int(depth, "depth")
        check_positive_int(heads, "heads")
        if width % heads:
            raise ValueError(f"width ({width}) must be divisible by heads ({heads})")
        if isinstance(dropout, bool) or not isinstance(dropout, (int, float)) or not 0.0 <= dropout < 1.0:
            raise ValueError(f"dropout must be a number in [0, 1), got {dropout!r}")
        check_positive(mlp_ratio, "mlp_ratio")
        self.patch = check_positive_int(patch, "patch")
        if seq_len % patch:
            raise ValueError(f"seq_len ({seq_len}) must be divisible by patch ({patch})")
        self.num_classes = check_num_classes(num_classes)
        self.inp = nn.Linear(patch * dim, width)
        self.pos = nn.Parameter(torch.zeros(1, seq_len // patch, width))
        nn.init.normal_(self.pos, std=0.02)
        self.embed = ConditionEmbedding(min(256, 2 * ((width + 1) // 2)), width, self.num_classes)
        self.blocks = nn.ModuleList(AdaLNBlock(width, heads, mlp_ratio, float(dropout)) for _ in range(depth))
        self.norm = nn.LayerNorm(width, elementwise_affine=False, eps=1e-6)
        self.final_ada = nn.Sequential(nn.SiLU(), nn.Linear(width, 2 * width))
        self.out = nn.Linear(width, patch * dim)
        for layer in (self.final_ada[1], self.out):  # initial drift exactly 0 (see module doc)
            nn.init.zeros_(layer.weight)
            nn.init.zeros_(layer.bias)

    def forward(self, z: torch.Tensor, t: torch.Tensor, cond: Optional[torch.Tensor] = None) -> torch.Tensor:
        """Drift at (z, t).

        Args:
            z: (B, seq_len, dim) token states.
            t: (B,) times in [0, 1].
            cond: (B,) integer labels in [0, num_classes], (B, K) for K factors, or None.

        Returns:
            (B, seq_len, dim) drift.
        """
        check_tensor(z, "z", min_dim=3, finite=False)
        check_drift_inputs(z, t, (self.seq_len, self.dim))
        c = self.embed(t, cond, z.dtype)
        b = z.shape[0]
        x = self.inp(z.reshape(b, self.seq_len // self.patch, self.patch * self.dim)) + self.pos
        for block in self.blocks:
            x = block(x, c)
        shift, scale = self.final_ada(c).chunk(2, dim=-1)
        return self.out(_modulate(self.norm(x), shift, scale)).reshape(b, self.seq_len, self.dim)
