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
   -> de-normalise -> x_hat (B, T, J, 3) in metres. With ``output="body"`` the head emits
   joint rotations and the root's motion instead, optionally as B-spline control points
   (``output_spacing``), and x_hat is their forward kinematics (:mod:`.body`).

Loss (paper eq. 3): ``recon + codebook + beta * commit`` with recon the per-joint Euclidean
error ||e - e_hat||_2 (not squared). See :meth:`MotionVQVAE.losses` for the normalisation.

The encoder and decoder parts are in :mod:`.blocks`, the loss in :mod:`.losses`, the
Trainer objective and MPJPE in :mod:`.objective`.
"""

from __future__ import annotations

import math
from typing import Any, Literal, Optional, Sequence, Union

import numpy as np
import torch
from torch import nn

from flowkit.checks import check_nonnegative, check_positive_int, check_tensor

from .blocks import DilatedResidualStack, JointTransformer, TemporalGRU
from .body import Body, BodyLayout, body_from_channels, body_statistics, bspline_upsample
from .losses import VQVAELosses, VQVAEOutput
from .quantizer import QuantizeStats, VectorQuantizer


def _check_pow2(value: int, name: str) -> int:
    check_positive_int(value, name)
    if value & (value - 1):
        raise ValueError(f"{name} must be a power of two (1, 2, 4, ...), got {value}")
    return value


class MotionVQVAE(VQVAELosses, nn.Module):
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
        acceleration_weight: weight of the same error on second frame differences (0 = off).
        contact_weight: weight of the movement of the predicted feet on the frames where
            the real feet rest (:func:`~flowkit_motion.vqvae.body.contact_movement`; the
            feet are the joints lowest below the root in the training windows; 0 = off).
        twist_weight: weight of the squared twist of each one-child joint's rotation about
            its bone (``output="body"`` only): rotations that FK maps to the same positions
            differ by such twists, and this picks the project's IK choice, so exported BVH
            rotations look like the data's (0 = off).
        root_rotation_weight: weight of the Frobenius distance between the decoded root
            rotation and the data's (:func:`~flowkit_motion.vqvae.body.root_rotation_target`,
            ``output="body"`` only): the heading and tilt of the hips get a direct target
            instead of only the few joints they move (0 = off).
        output: what the decoder's per-frame head emits: "positions" (free joint positions,
            the paper's decoder) or "body" (6-D local rotations of the joints with children,
            root height, planar root displacement and heading rate; positions by forward
            kinematics on ``rest_offsets``, so bones keep their rest lengths and the root
            path is integrated: :mod:`flowkit_motion.vqvae.body`). "body" needs
            ``decoder_head="mlp"``, ``parents`` and ``rest_offsets``.
        output_spacing: frames per head output (power of two dividing ``downsample``); above
            1 the frames are a cubic B-spline through the head's outputs
            (:func:`~flowkit_motion.vqvae.body.bspline_upsample`), twice continuously
            differentiable in time, and the decoder upsamples ``output_spacing`` times less.
        parents, rest_offsets: the skeleton of ``output="body"`` (J parent indices, parents
            first; (J, 3) rest offsets in metres). :func:`~flowkit_motion.vqvae.train.train_vqvae`
            fills them from the training data.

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
        acceleration_weight: float = 0.0,
        contact_weight: float = 0.0,
        twist_weight: float = 0.0,
        root_rotation_weight: float = 0.0,
        output: Literal["positions", "body"] = "positions",
        output_spacing: int = 1,
        parents: Optional[Sequence[int]] = None,
        rest_offsets: Optional[Sequence[Sequence[float]]] = None,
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
        self.acceleration_weight = check_nonnegative(acceleration_weight, "acceleration_weight")
        self.contact_weight = check_nonnegative(contact_weight, "contact_weight")
        self.twist_weight = check_nonnegative(twist_weight, "twist_weight")
        self.root_rotation_weight = check_nonnegative(root_rotation_weight, "root_rotation_weight")
        if output not in ("positions", "body"):
            raise ValueError(f"output must be 'positions' or 'body', got {output!r}")
        self.output = output
        self.output_spacing = _check_pow2(output_spacing, "output_spacing")
        if downsample % output_spacing:
            raise ValueError(f"output_spacing={output_spacing} must divide downsample={downsample}")
        self.layout: Optional[BodyLayout] = None
        if output == "body":
            if parents is None or rest_offsets is None:
                raise ValueError(
                    "output='body' needs the skeleton: parents and rest_offsets (train_vqvae fills them from the data)"
                )
            if decoder_head != "mlp":
                raise ValueError(f"output='body' needs decoder_head='mlp', got {decoder_head!r}")
            if len(parents) != num_joints:
                raise ValueError(f"parents has {len(parents)} entries for num_joints={num_joints}")
            parents = [int(p) for p in parents]
            rest_offsets = [[float(v) for v in o] for o in rest_offsets]
            self.layout = BodyLayout.from_skeleton(parents, rest_offsets)
            if self.layout.root != root_joint:
                raise ValueError(f"root_joint={root_joint} but the skeleton's root is joint {self.layout.root}")
        elif twist_weight > 0 or root_rotation_weight > 0:
            raise ValueError(
                "twist_weight / root_rotation_weight need output='body' (free positions have no rotations)"
            )
        self.d_model = d_model
        self.code_dim = check_positive_int(code_dim, "code_dim")
        self.config: dict[str, Any] = {k: v for k, v in locals().items() if k not in ("self", "__class__")}

        J = num_joints
        # dataset statistics; identity until set_normalization() is called
        self.register_buffer("pos_mean", torch.zeros(J, 3))
        self.register_buffer("pos_std", torch.ones(J, 3))
        self.register_buffer("pos_scale", torch.tensor(1.0))
        # joints the contact term watches (set from the data; training only, not saved)
        self.register_buffer("contact_joints", torch.zeros(J, dtype=torch.bool), persistent=False)
        if self.layout is not None:
            C = self.layout.num_channels
            self.register_buffer("rest_offsets", self.layout.offsets.clone())
            # statistics of the decoder's body channels (6-D rotations and root), as pos_mean / pos_std
            self.register_buffer("body_mean", torch.zeros(C))
            self.register_buffer("body_std", torch.ones(C))
            twist_joints, twist_axes = self.layout.twist_axes()
            self._twist_joints = twist_joints
            self.register_buffer("twist_axes", twist_axes, persistent=False)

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
        up_steps = int(math.log2(downsample // output_spacing))  # the B-spline does the rest
        self.up = nn.ModuleList([nn.Conv1d(hidden, hidden, 3, padding=1) for _ in range(up_steps)])
        self.dec_temporal = self._temporal_model(hidden, gru_layers, bidirectional, conv_depth)
        out_channels = J * 3 if self.layout is None else self.layout.num_channels
        if decoder_head == "mlp":
            self.head = nn.Sequential(nn.Linear(hidden, hidden), nn.GELU(), nn.Linear(hidden, out_channels))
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
        rel_height = flat[:, :, 1] - (0.0 if self.root_relative else flat[:, self.root_joint : self.root_joint + 1, 1])
        if self.root_relative:
            rel_height = rel_height.clone()
            rel_height[:, self.root_joint] = 0.0
        depth = rel_height.mean(0)
        # the feet: the joints lowest below the root on average (toes and ankles), for the contact term
        self.contact_joints.copy_(depth <= depth.min() + 0.1)
        if self.layout is not None:
            self._set_body_normalization(w)

    @torch.no_grad()
    def _set_body_normalization(self, windows: torch.Tensor) -> None:
        """Mean and std of the body channels of the training windows (see :func:`body_statistics`)."""
        assert self.layout is not None
        mean, std = body_statistics(windows, self.layout)
        self.body_mean.copy_(mean)
        self.body_std.copy_(std)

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
        return self.decode_body(zq).positions

    def decode_body(self, zq: torch.Tensor) -> Body:
        """Latents (B, L, code_dim) -> :class:`~flowkit_motion.vqvae.body.Body`: positions
        (B, L * downsample, J, 3) in metres and, with ``output="body"``, the local joint
        rotations (B, T, J, 3, 3) that forward kinematics on ``rest_offsets`` turns into them."""
        check_tensor(zq, "zq", min_dim=1)
        if zq.dim() != 3 or zq.shape[-1] != self.code_dim:
            raise ValueError(f"zq must have shape (B, L, {self.code_dim}), got {tuple(zq.shape)}")
        positions, rotations, _ = self._decode(zq)
        return Body(positions, rotations)

    def _decode(self, zq: torch.Tensor) -> tuple[torch.Tensor, Optional[torch.Tensor], Optional[torch.Tensor]]:
        """(positions, local rotations or None, the root's heading-relative rotation or None)."""
        B, L, _ = zq.shape
        h = self.from_code(zq).transpose(1, 2)
        if self.temporal == "gru-latent":
            h = self.dec_temporal(h)
        for conv in self.up:
            h = self.act(conv(nn.functional.interpolate(h, scale_factor=2, mode="nearest")))
        if self.temporal != "gru-latent":
            h = self.dec_temporal(h)
        h = h.transpose(1, 2)
        J = self.num_joints
        if self.decoder_head == "mlp":
            out = self.head(h)  # (B, T / output_spacing, channels)
        else:
            tok = self.head_in(self.act(h)).reshape(B * h.shape[1], J, self.d_model)
            out = self.head_out(self.head_spatial(tok)).reshape(B, h.shape[1], J * 3)
        if self.output_spacing > 1:
            out = bspline_upsample(out.transpose(1, 2), self.output_spacing).transpose(1, 2)
        T = out.shape[1]
        if self.layout is None:
            xn = out.reshape(B, T, J, 3)
            return self.from_features(xn * self.pos_std + self.pos_mean), None, None
        return body_from_channels(out * self.body_std + self.body_mean, self.layout, self.rest_offsets)

    def decode_codes(self, codes: torch.Tensor) -> torch.Tensor:
        """Code indices (B, L) -> positions (B, L * downsample, J, 3)."""
        if not isinstance(codes, torch.Tensor) or codes.dim() != 2:
            raise ValueError(f"codes must be a (B, L) LongTensor, got {getattr(codes, 'shape', type(codes))}")
        return self.decode(self.quantizer.lookup(codes))

    def reconstruct(self, x: torch.Tensor) -> torch.Tensor:
        """Encode, quantise and decode (no statistics updated when in eval mode)."""
        return self.decode(self.quantize(self.encode(x))[0])

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, VQVAEOutput]:
        """x (B, T, J, 3) -> (x_hat (B, T, J, 3), loss terms :class:`VQVAEOutput`)."""
        z = self.encode(x)
        zq, codes, stats = self.quantize(z)
        x_hat, rotations, root_rotation = self._decode(zq)
        return x_hat, self.losses(x, x_hat, stats, codes, root_rotation=root_rotation, rotations=rotations)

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
