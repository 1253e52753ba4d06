"""The loss of the motion VQ-VAE (paper eq. 3) and its optional terms.

Loss (paper eq. 3): ``recon + codebook + beta * commit`` with recon the per-joint Euclidean
error ||e - e_hat||_2 (not squared); the extras (velocity, acceleration, foot contact,
twist, root rotation) are added with their weights. :class:`VQVAELosses` holds
:meth:`~VQVAELosses.losses`, which :class:`~flowkit_motion.vqvae.model.MotionVQVAE`
inherits: it reads the model's options, statistics and skeleton, so it is kept apart from
the network only to keep each file to one job.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Optional

import torch

from .body import contact_movement, root_rotation_target, twist_about
from .quantizer import QuantizeStats


@dataclass
class VQVAEOutput:
    """Loss terms of one forward pass (all tensors are scalars).

    Attributes:
        loss: recon + the weighted ``extras`` + codebook + beta * commit (what the optimiser
            minimises).
        recon: per-joint Euclidean error term, in units of ``pos_scale`` (see ``losses``).
        codebook: ||zq - sg(z)||^2 (mean over latent elements; constant when EMA is on).
        commit: ||sg(zq) - z||^2 (mean over latent elements).
        mpjpe_m: mean per-joint position error in metres (detached, no root alignment).
        perplexity: code perplexity of the batch.
        used_codes: distinct codes in the batch.
        reset_codes: dead codes reset in this call.
        codes: (B, L) code indices.
        velocity: frame-to-frame velocity error term (None unless ``velocity_weight`` > 0),
            unweighted, in units of ``pos_scale``.
        extras: every optional term that is on (``velocity``, ``acceleration``, ``contact``,
            ``twist``, ``root_rotation``), unweighted and detached, by name.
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
    extras: dict[str, torch.Tensor] = field(default_factory=dict)


class VQVAELosses:
    """The loss half of :class:`~flowkit_motion.vqvae.model.MotionVQVAE` (a mixin).

    It uses the model's options (``reduction``, ``recon_space``, ``beta``, ``code_dim`` and
    the ``*_weight`` options), its buffers (``pos_scale``, ``contact_joints``,
    ``twist_axes``), its ``layout``, ``quantizer`` and :meth:`to_features`.
    """

    def losses(
        self,
        x: torch.Tensor,
        x_hat: torch.Tensor,
        stats: QuantizeStats,
        codes: torch.Tensor,
        root_rotation: Optional[torch.Tensor] = None,
        rotations: Optional[torch.Tensor] = None,
    ) -> VQVAEOutput:
        """Paper eq. 3 from a reconstruction, plus the optional smoothness and body terms.

        recon = per-joint Euclidean error ||e - e_hat||_2 divided by ``pos_scale`` (so the
        loss is unit-free and its balance with the VQ terms does not depend on metres vs
        centimetres). ``reduction="mean"`` averages it over (B, T, J) and the VQ terms over
        latent elements; ``reduction="sum"`` sums over (T, J) and over (L, D) per window and
        averages over B (the paper's literal sums; T*J times larger recon gradients).

        The weighted extras (each off at weight 0): ``velocity`` and ``acceleration``, the
        per-joint error of the first / second frame differences in the recon space;
        ``contact``, the movement per frame of the predicted feet (world positions) on the
        frames where the real foot rests (within 5 cm of its lowest height in the window,
        moving under 5 mm per frame); ``twist``, the squared twist of each one-child joint's
        rotation about its child's rest bone (and of the root's heading-relative rotation
        about the vertical), which makes the decoder pick the rotations of the project's IK
        out of the ones that give the same positions (``rotations`` / ``root_rotation``
        from the body decoder); ``root_rotation``, the Frobenius distance of the decoded
        root rotation from the data's (Kabsch fit of the root's child bones).
        """
        err = torch.linalg.vector_norm(x_hat - x, dim=-1)  # (B, T, J) metres
        if self.recon_space == "root_relative":
            y_hat, y = self.to_features(x_hat), self.to_features(x)
        else:
            y_hat, y = x_hat, x
        recon = (err if y is x else torch.linalg.vector_norm(y_hat - y, dim=-1)) / self.pos_scale
        extras: dict[str, torch.Tensor] = {}
        if self.velocity_weight > 0:
            extras["velocity"] = torch.linalg.vector_norm(y_hat.diff(dim=1) - y.diff(dim=1), dim=-1) / self.pos_scale
        if self.acceleration_weight > 0:
            acc = y_hat.diff(n=2, dim=1) - y.diff(n=2, dim=1)
            extras["acceleration"] = torch.linalg.vector_norm(acc, dim=-1) / self.pos_scale
        if self.contact_weight > 0:
            extras["contact"] = contact_movement(x, x_hat, self.contact_joints) / self.pos_scale
        if self.twist_weight > 0 and rotations is not None and root_rotation is not None:
            joints = self._twist_joints[1:]  # [0] is the root, whose axis is +Y in its heading frame
            tw = twist_about(rotations[:, :, joints], self.twist_axes[1:]).pow(2)
            root_tw = twist_about(root_rotation, self.twist_axes[0]).pow(2).unsqueeze(-1)
            extras["twist"] = torch.cat([root_tw, tw], dim=-1)
        if self.root_rotation_weight > 0 and rotations is not None:
            assert self.layout is not None
            diff = rotations[:, :, self.layout.root] - root_rotation_target(x, self.layout)
            extras["root_rotation"] = torch.linalg.matrix_norm(diff)
        codebook, commit = stats.codebook_loss, stats.commit_loss
        if self.reduction == "mean":
            recon = recon.mean()
            extras = {k: v.mean() for k, v in extras.items()}
        else:
            B = x.shape[0]
            n_latent = codes.numel() * self.code_dim / B
            recon = recon.sum() / B
            extras = {k: v.sum() / B for k, v in extras.items()}
            codebook, commit = codebook * n_latent, commit * n_latent
        vq = commit * self.beta + (0.0 if self.quantizer.ema else codebook)
        weights = {
            "velocity": self.velocity_weight,
            "acceleration": self.acceleration_weight,
            "contact": self.contact_weight,
            "twist": self.twist_weight,
            "root_rotation": self.root_rotation_weight,
        }
        loss = recon + vq
        for name, value in extras.items():
            loss = loss + weights[name] * value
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
            velocity=extras["velocity"].detach() if "velocity" in extras else None,
            extras={k: v.detach() for k, v in extras.items()},
        )
