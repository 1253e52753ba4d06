"""Motion VQ-VAE of DSDFM stage 1 (paper Sec. 4.1): joint Transformer + GRU, codebook, mirror decoder.

Data flow for positions ``x`` (B, T, J, 3) in metres (first-frame root subtracted):

1. represent each frame as (root position, other joints minus the root) (``root_relative``)
   and normalise per joint and axis with dataset statistics (buffers ``pos_mean``/``pos_std``);
2. spatial encoder: every frame is a sequence of J joint tokens (Linear(3, d) + learned joint
   embedding) through a Transformer (batch = B*T frames, fused attention, no Python loops),
   summarised per frame by mean-pooling, a CLS token or flattening -> (B, T, hidden);
3. temporal encoder: a (bi)GRU over the T frames, then ``log2(downsample)`` strided Conv1d
   (kernel 4, stride 2) -> (B, L = T / downsample, hidden) -> Linear -> z (B, L, code_dim);
4. vector quantiser (:class:`~flowkit_motion.vqvae.quantizer.VectorQuantizer`) -> zq;
5. decoder (mirror): Linear -> ``log2(downsample)`` x (nearest upsample x2 + Conv1d) -> GRU ->
   per-frame head ("mlp": hidden -> J*3, or "transformer": J joint tokens through a Transformer)
   -> de-normalise -> x_hat (B, T, J, 3) in metres.

Loss (paper eq. 3): ``recon + codebook + beta * commit`` with recon the per-joint Euclidean
error ||e - e_hat||_2 (not squared). See :meth:`MotionVQVAE.losses` for the normalisation.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Literal, Optional, Union

import numpy as np
import torch
from torch import nn

from flowkit.checks import check_nonnegative, check_positive_int, check_tensor
from flowkit.types import LossOutput

from .quantizer import QuantizeStats, VectorQuantizer


# ---------------------------------------------------------------------------- parts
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


def _check_pow2(value: int, name: str) -> int:
    check_positive_int(value, name)
    if value & (value - 1):
        raise ValueError(f"{name} must be a power of two (1, 2, 4, ...), got {value}")
    return value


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


@dataclass
class VQVAEOutput:
    """Loss terms of one forward pass (all tensors are scalars).

    Attributes:
        loss: recon + velocity_weight * velocity + codebook + beta * commit (what the optimiser
            minimises).
        recon: per-joint Euclidean error term, in units of ``pos_scale`` (see ``losses``).
        codebook: ||zq - sg(z)||^2 (mean over latent elements; constant when EMA is on).
        commit: ||sg(zq) - z||^2 (mean over latent elements).
        mpjpe_m: mean per-joint position error in metres (detached, no root alignment).
        perplexity: code perplexity of the batch.
        used_codes: distinct codes in the batch.
        reset_codes: dead codes reset in this call.
        codes: (B, L) code indices.
        velocity: frame-to-frame velocity error term (zero unless ``velocity_weight`` > 0),
            unweighted, in units of ``pos_scale``.
    """

    loss: torch.Tensor
    recon: torch.Tensor
    codebook: torch.Tensor
    commit: torch.Tensor
    mpjpe_m: torch.Tensor
    perplexity: torch.Tensor
    used_codes: int
    reset_codes: int
    codes: torch.Tensor
    velocity: Optional[torch.Tensor] = None


# ---------------------------------------------------------------------------- model
class MotionVQVAE(nn.Module):
    """VQ-VAE over joint-position sequences (DSDFM stage 1).

    Args:
        num_joints: J joints per frame.
        frames: training window length T (latent length L = frames / downsample).
        d_model: width of the joint tokens of the spatial Transformer(s).
        layers: spatial Transformer layers (paper: 4).
        heads: attention heads (paper: 8).
        ff_mult: feed-forward multiplier of the Transformer layers.
        hidden: width of the GRUs and temporal convolutions.
        spatial: the per-frame encoder: "transformer" (J joint tokens through the joint
            Transformer, summarised by ``pool``; the paper's) or "mlp" (the frame's J * 3
            normalised coordinates through Linear -> GELU -> Linear, as in T2M-GPT's
            per-frame input layer; ``d_model``, ``layers``, ``heads``, ``pool`` then only
            matter to a "transformer" decoder head).
        temporal: the temporal model of encoder and decoder: "gru" (the paper's GRU over
            the T frames), "gru-latent" (the GRU runs over the L = T / downsample latent
            steps instead: ``downsample`` times fewer sequential steps) or "conv" (dilated
            residual convolutions, :class:`DilatedResidualStack`, no recurrence).
        conv_depth: residual blocks per stack when ``temporal="conv"``.
        gru_layers: layers of each GRU.
        bidirectional: bidirectional GRUs (whole windows are encoded offline).
        pool: per-frame summary of the joint tokens: "mean", "cls" or "flatten"
            (Linear(J * d_model, hidden)).
        downsample: temporal downsampling factor of the latents (power of two; 4: 60 -> 15).
        num_codes, code_dim: codebook size (paper: 512 x 512).
        beta: commitment weight (the paper does not give it; 0.25 as in van den Oord et al.).
        ema, decay, reset_dead, reset_threshold, init_from_data: quantiser options
            (see :class:`~flowkit_motion.vqvae.quantizer.VectorQuantizer`).
        decoder_head: "mlp" (per-frame MLP hidden -> J*3) or "transformer" (J joint tokens).
        decoder_layers: Transformer layers of the "transformer" decoder head.
        dropout: dropout in the Transformer layers.
        reduction: "mean" (recon averaged over B, T, J; VQ terms over latent elements) or
            "sum" (paper's literal sums over t, v and over latent elements, averaged over B).
        root_joint: index of the root joint (root-aligned metrics, ``root_relative``).
        root_relative: represent each frame inside the model as (root position, other
            joints relative to the root) before normalising, so the pose is not entangled
            with the metres-long root trajectory of walking/running windows; the decoder
            predicts the same representation.
        recon_space: where the per-joint Euclidean error of the loss is measured:
            "positions" (paper eq. 3 literally) or "root_relative" (the root joint's
            position error plus every other joint's error relative to the root, so pose
            errors are not drowned by root-trajectory errors; needs ``root_relative``).
        velocity_weight: weight of a velocity term, the per-joint Euclidean error of
            frame-to-frame differences in the same space as the reconstruction error
            (T2M-GPT's velocity loss; 0 = off, eq. 3 alone). It penalises the smoothing of
            fast, small movements that position errors barely see.

    Example:
        >>> m = MotionVQVAE(num_joints=21, frames=8, d_model=16, layers=1, heads=2, hidden=32,
        ...                 downsample=4, num_codes=32, code_dim=16)
        >>> x = torch.randn(2, 8, 21, 3) * 0.1
        >>> x_hat, out = m(x)
        >>> x_hat.shape, m.encode(x).shape
        (torch.Size([2, 8, 21, 3]), torch.Size([2, 2, 16]))
    """

    def __init__(
        self,
        num_joints: int = 21,
        frames: int = 60,
        d_model: int = 64,
        layers: int = 4,
        heads: int = 8,
        ff_mult: int = 2,
        hidden: int = 256,
        spatial: Literal["transformer", "mlp"] = "transformer",
        temporal: Literal["gru", "gru-latent", "conv"] = "gru",
        conv_depth: int = 3,
        gru_layers: int = 1,
        bidirectional: bool = True,
        pool: Literal["mean", "cls", "flatten"] = "mean",
        downsample: int = 4,
        num_codes: int = 512,
        code_dim: int = 512,
        beta: float = 0.25,
        ema: bool = True,
        decay: float = 0.99,
        reset_dead: bool = True,
        reset_threshold: float = 1.0,
        init_from_data: bool = True,
        decoder_head: Literal["mlp", "transformer"] = "transformer",
        decoder_layers: int = 4,
        dropout: float = 0.0,
        reduction: Literal["mean", "sum"] = "mean",
        root_joint: int = 0,
        root_relative: bool = True,
        recon_space: Literal["positions", "root_relative"] = "positions",
        velocity_weight: float = 0.0,
    ) -> None:
        super().__init__()
        self.num_joints = check_positive_int(num_joints, "num_joints")
        self.frames = check_positive_int(frames, "frames")
        check_positive_int(d_model, "d_model")
        check_positive_int(layers, "layers")
        check_positive_int(heads, "heads")
        check_positive_int(ff_mult, "ff_mult")
        self.hidden = check_positive_int(hidden, "hidden")
        check_positive_int(gru_layers, "gru_layers")
        self.downsample = _check_pow2(downsample, "downsample")
        if frames % downsample:
            raise ValueError(f"frames={frames} must be divisible by downsample={downsample}")
        if temporal not in ("gru", "gru-latent", "conv"):
            raise ValueError(f"temporal must be 'gru', 'gru-latent' or 'conv', got {temporal!r}")
        self.temporal = temporal
        if spatial not in ("transformer", "mlp"):
            raise ValueError(f"spatial must be 'transformer' or 'mlp', got {spatial!r}")
        self.spatial_encoder = spatial
        check_positive_int(conv_depth, "conv_depth")
        if pool not in ("mean", "cls", "flatten"):
            raise ValueError(f"pool must be 'mean', 'cls' or 'flatten', got {pool!r}")
        if decoder_head not in ("mlp", "transformer"):
            raise ValueError(f"decoder_head must be 'mlp' or 'transformer', got {decoder_head!r}")
        if reduction not in ("mean", "sum"):
            raise ValueError(f"reduction must be 'mean' or 'sum', got {reduction!r}")
        if not 0 <= root_joint < num_joints:
            raise ValueError(f"root_joint must lie in [0, {num_joints}), got {root_joint}")
        self.beta = check_nonnegative(beta, "beta")
        self.pool = pool
        self.decoder_head = decoder_head
        self.reduction = reduction
        self.root_joint = root_joint
        self.root_relative = bool(root_relative)
        if recon_space not in ("positions", "root_relative"):
            raise ValueError(f"recon_space must be 'positions' or 'root_relative', got {recon_space!r}")
        if recon_space == "root_relative" and not root_relative:
            raise ValueError("recon_space='root_relative' needs root_relative=True")
        self.recon_space = recon_space
        self.velocity_weight = check_nonnegative(velocity_weight, "velocity_weight")
        self.d_model = d_model
        self.code_dim = check_positive_int(code_dim, "code_dim")
        self.config: dict[str, Any] = {k: v for k, v in locals().items() if k not in ("self", "__class__")}

        J = num_joints
        # dataset statistics; identity until set_normalization() is called
        self.register_buffer("pos_mean", torch.zeros(J, 3))
        self.register_buffer("pos_std", torch.ones(J, 3))
        self.register_buffer("pos_scale", torch.tensor(1.0))

        # --- encoder
        if spatial == "transformer":
            self.joint_in = nn.Linear(3, d_model)
            self.spatial = JointTransformer(J, d_model, layers, heads, ff_mult, dropout)
            if pool == "cls":
                self.cls = nn.Parameter(torch.randn(1, 1, d_model) * 0.02)
            summary = J * d_model if pool == "flatten" else d_model
        else:
            self.frame_in = nn.Linear(J * 3, hidden)
            summary = hidden
        self.frame_proj = nn.Linear(summary, hidden)
        self.enc_temporal = self._temporal_model(hidden, gru_layers, bidirectional, conv_depth)
        steps = int(math.log2(downsample))
        self.down = nn.ModuleList([nn.Conv1d(hidden, hidden, 4, stride=2, padding=1) for _ in range(steps)])
        self.to_code = nn.Linear(hidden, code_dim)

        # --- quantiser
        self.quantizer = VectorQuantizer(num_codes, code_dim, ema, decay, reset_dead, reset_threshold, init_from_data)

        # --- decoder (mirror)
        self.from_code = nn.Linear(code_dim, hidden)
        self.up = nn.ModuleList([nn.Conv1d(hidden, hidden, 3, padding=1) for _ in range(steps)])
        self.dec_temporal = self._temporal_model(hidden, gru_layers, bidirectional, conv_depth)
        if decoder_head == "mlp":
            self.head = nn.Sequential(nn.Linear(hidden, hidden), nn.GELU(), nn.Linear(hidden, J * 3))
        else:
            self.head_in = nn.Linear(hidden, J * d_model)
            self.head_spatial = JointTransformer(J, d_model, decoder_layers, heads, ff_mult, dropout)
            self.head_out = nn.Linear(d_model, 3)
        self.act = nn.GELU()

    def _temporal_model(self, hidden: int, gru_layers: int, bidirectional: bool, conv_depth: int) -> nn.Module:
        if self.temporal == "conv":
            return DilatedResidualStack(hidden, conv_depth)
        return TemporalGRU(hidden, gru_layers, bidirectional)

    # ------------------------------------------------------------ representation
    def to_features(self, x: torch.Tensor) -> torch.Tensor:
        """Positions -> internal (un-normalised) features: root kept, others root-relative."""
        if not self.root_relative:
            return x
        r = self.root_joint
        root = x[:, :, r : r + 1]
        rel = x - root
        return torch.cat([rel[:, :, :r], root, rel[:, :, r + 1 :]], dim=2)

    def from_features(self, f: torch.Tensor) -> torch.Tensor:
        """Inverse of :meth:`to_features`."""
        if not self.root_relative:
            return f
        r = self.root_joint
        root = f[:, :, r : r + 1]
        return torch.cat([f[:, :, :r] + root, root, f[:, :, r + 1 :] + root], dim=2)

    # ------------------------------------------------------------ statistics
    @torch.no_grad()
    def set_normalization(self, windows: Union[torch.Tensor, np.ndarray], min_std: float = 1e-3) -> None:
        """Store per-joint, per-axis mean and std of training windows (N, T, J, 3) as buffers.

        The statistics are those of the internal features (see ``root_relative``).
        ``pos_scale`` (the RMS of the per-axis position stds, metres) is the unit of the
        reconstruction loss.

        Example:
            >>> m = MotionVQVAE(num_joints=2, frames=4, d_model=8, layers=1, heads=2, hidden=8,
            ...                 num_codes=4, code_dim=4)
            >>> m.set_normalization(torch.randn(5, 4, 2, 3)); m.pos_std.shape
            torch.Size([2, 3])
        """
        w = torch.as_tensor(np.asarray(windows) if not isinstance(windows, torch.Tensor) else windows).float()
        self._check_positions(w, "windows")
        flat = self.to_features(w).reshape(-1, self.num_joints, 3)
        self.pos_mean.copy_(flat.mean(0))
        self.pos_std.copy_(flat.std(0).clamp_min(min_std))
        self.pos_scale.copy_(w.reshape(-1, self.num_joints, 3).std(0).pow(2).mean().sqrt().clamp_min(min_std))

    # ------------------------------------------------------------ checks
    def _check_positions(self, x: Any, name: str) -> torch.Tensor:
        check_tensor(x, name, min_dim=1)
        if x.dim() != 4 or x.shape[-1] != 3:
            raise ValueError(f"{name} must have shape (B, T, J, 3), got {tuple(x.shape)}")
        if x.shape[2] != self.num_joints:
            raise ValueError(f"{name} has {x.shape[2]} joints but the model was built for num_joints={self.num_joints}")
        if x.shape[1] % self.downsample:
            raise ValueError(f"{name} has T={x.shape[1]} frames, not divisible by downsample={self.downsample}")
        return x

    # ------------------------------------------------------------ API
    def encode(self, x: torch.Tensor) -> torch.Tensor:
        """Positions (B, T, J, 3) in metres -> pre-quantisation latents z (B, T / downsample, code_dim)."""
        self._check_positions(x, "x")
        B, T, J, _ = x.shape
        xn = (self.to_features(x) - self.pos_mean) / self.pos_std
        if self.spatial_encoder == "mlp":
            h = self.act(self.frame_in(xn.reshape(B * T, J * 3)))
        else:
            tok = self.joint_in(xn.reshape(B * T, J, 3))  # one Transformer batch of B*T frames
            if self.pool == "cls":
                h = self.spatial(tok, extra=self.cls.expand(B * T, 1, -1))[:, -1]
            else:
                h = self.spatial(tok)
                h = h.mean(1) if self.pool == "mean" else h.reshape(B * T, J * self.d_model)
        h = self.act(self.frame_proj(h)).reshape(B, T, self.hidden).transpose(1, 2)  # (B, hidden, T)
        if self.temporal != "gru-latent":
            h = self.enc_temporal(h)
        for conv in self.down:
            h = self.act(conv(h))
        if self.temporal == "gru-latent":
            h = self.enc_temporal(h)
        return self.to_code(h.transpose(1, 2))

    def quantize(self, z: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, QuantizeStats]:
        """z (B, L, code_dim) -> (zq with straight-through gradients, codes (B, L), stats)."""
        check_tensor(z, "z", min_dim=1)
        if z.dim() != 3 or z.shape[-1] != self.code_dim:
            raise ValueError(f"z must have shape (B, L, {self.code_dim}), got {tuple(z.shape)}")
        return self.quantizer(z)

    def decode(self, zq: torch.Tensor) -> torch.Tensor:
        """Latents (B, L, code_dim) -> positions (B, L * downsample, J, 3) in metres."""
        check_tensor(zq, "zq", min_dim=1)
        if zq.dim() != 3 or zq.shape[-1] != self.code_dim:
            raise ValueError(f"zq must have shape (B, L, {self.code_dim}), got {tuple(zq.shape)}")
        B, L, _ = zq.shape
        h = self.from_code(zq).transpose(1, 2)
        if self.temporal == "gru-latent":
            h = self.dec_temporal(h)
        for conv in self.up:
            h = self.act(conv(nn.functional.interpolate(h, scale_factor=2, mode="nearest")))
        if self.temporal != "gru-latent":
            h = self.dec_temporal(h)
        h = h.transpose(1, 2)
        T = h.shape[1]
        J = self.num_joints
        if self.decoder_head == "mlp":
            xn = self.head(h).reshape(B, T, J, 3)
        else:
            tok = self.head_in(self.act(h)).reshape(B * T, J, self.d_model)
            xn = self.head_out(self.head_spatial(tok)).reshape(B, T, J, 3)
        return self.from_features(xn * self.pos_std + self.pos_mean)

    def decode_codes(self, codes: torch.Tensor) -> torch.Tensor:
        """Code indices (B, L) -> positions (B, L * downsample, J, 3)."""
        if not isinstance(codes, torch.Tensor) or codes.dim() != 2:
            raise ValueError(f"codes must be a (B, L) LongTensor, got {getattr(codes, 'shape', type(codes))}")
        return self.decode(self.quantizer.lookup(codes))

    def reconstruct(self, x: torch.Tensor) -> torch.Tensor:
        """Encode, quantise and decode (no statistics updated when in eval mode)."""
        return self.decode(self.quantize(self.encode(x))[0])

    def losses(self, x: torch.Tensor, x_hat: torch.Tensor, stats: QuantizeStats, codes: torch.Tensor) -> VQVAEOutput:
        """Paper eq. 3 from a reconstruction.

        recon = per-joint Euclidean error ||e - e_hat||_2 divided by ``pos_scale`` (so the
        loss is unit-free and its balance with the VQ terms does not depend on metres vs
        centimetres). ``reduction="mean"`` averages it over (B, T, J) and the VQ terms over
        latent elements; ``reduction="sum"`` sums over (T, J) and over (L, D) per window and
        averages over B (the paper's literal sums; T*J times larger recon gradients).
        """
        err = torch.linalg.vector_norm(x_hat - x, dim=-1)  # (B, T, J) metres
        if self.recon_space == "root_relative":
            y_hat, y = self.to_features(x_hat), self.to_features(x)
        else:
            y_hat, y = x_hat, x
        recon = (err if y is x else torch.linalg.vector_norm(y_hat - y, dim=-1)) / self.pos_scale
        velocity = None
        if self.velocity_weight > 0:
            velocity = torch.linalg.vector_norm(y_hat.diff(dim=1) - y.diff(dim=1), dim=-1) / self.pos_scale
        codebook, commit = stats.codebook_loss, stats.commit_loss
        if self.reduction == "mean":
            recon = recon.mean()
            velocity = None if velocity is None else velocity.mean()
        else:
            B = x.shape[0]
            n_latent = codes.numel() * self.code_dim / B
            recon = recon.sum() / B
            velocity = None if velocity is None else velocity.sum() / B
            codebook, commit = codebook * n_latent, commit * n_latent
        vq = commit * self.beta + (0.0 if self.quantizer.ema else codebook)
        loss = recon + vq if velocity is None else recon + self.velocity_weight * velocity + vq
        return VQVAEOutput(
            loss=loss,
            recon=recon,
            codebook=codebook.detach(),
            commit=commit,
            mpjpe_m=err.detach().mean(),
            perplexity=stats.perplexity,
            used_codes=stats.used_codes,
            reset_codes=stats.reset_codes,
            codes=codes,
            velocity=None if velocity is None else velocity.detach(),
        )

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, VQVAEOutput]:
        """x (B, T, J, 3) -> (x_hat (B, T, J, 3), loss terms :class:`VQVAEOutput`)."""
        z = self.encode(x)
        zq, codes, stats = self.quantize(z)
        x_hat = self.decode(zq)
        return x_hat, self.losses(x, x_hat, stats, codes)

    def num_parameters(self) -> dict[str, int]:
        """Trainable parameter counts by part (the codebook counts even when it is an EMA buffer)."""

        def count(mods: list[Optional[nn.Module]]) -> int:
            return sum(p.numel() for m in mods if m is not None for p in m.parameters())

        if self.spatial_encoder == "mlp":
            enc = [self.frame_in]
        else:
            enc = [self.joint_in, self.spatial]
        enc += [self.frame_proj, self.enc_temporal, self.down, self.to_code]
        enc_n = count(enc) + (self.cls.numel() if self.spatial_encoder == "transformer" and self.pool == "cls" else 0)
        dec = [self.from_code, self.up, self.dec_temporal]
        dec += [self.head] if self.decoder_head == "mlp" else [self.head_in, self.head_spatial, self.head_out]
        code_n = self.quantizer.codebook.numel()
        return {"encoder": enc_n, "decoder": count(dec), "codebook": code_n, "total": enc_n + count(dec) + code_n}


# ---------------------------------------------------------------------------- objective + metrics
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
    if out.velocity is not None:
        metrics["velocity"] = float(out.velocity)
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
