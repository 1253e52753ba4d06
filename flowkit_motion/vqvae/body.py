"""The differentiable body of the ``output="body"`` decoder: 6-D rotations, root path, FK, smooth frames.

The decoder of :class:`~flowkit_motion.vqvae.MotionVQVAE` with ``output="body"`` emits,
per frame, a rotation of every joint that has children (6-D, Zhou et al. 2019), the root
height, the root's planar displacement in its heading frame, the heading rate and the
first frame's heading. This module turns those channels into joint positions by forward
kinematics on the skeleton's rest offsets (torch, batched over every frame, differentiable):

- bones keep their rest lengths by construction;
- the heading is integrated from its rate and the root path from its displacements, so the
  root cannot jump from one frame to the next the way a free per-frame position can;
- the frames are optionally a cubic B-spline of the decoder's outputs
  (:func:`bspline_upsample`), which makes every channel twice continuously differentiable
  in time (no per-frame jitter whatever the latent).

Conventions are those of :mod:`flowkit_motion.data.rotations` (Y up; rotation matrices act
on column vectors; a joint's local rotation is relative to its parent). The heading of a
rotation is its twist about the vertical axis (swing-twist decomposition), so
``G_root = yaw(heading) @ S`` with ``S`` free of any twist about Y.

Example:
    >>> import torch
    >>> R = rotation_6d_to_matrix(torch.tensor([1.0, 0, 0, 0, 1, 0]))
    >>> R.tolist()
    [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Optional, Sequence

import numpy as np
import torch
from torch import nn

from flowkit_motion.data.kinematics import positions_to_rotations

__all__ = [
    "Body",
    "BodyLayout",
    "body_from_channels",
    "body_statistics",
    "bspline_upsample",
    "channels_from_rotations",
    "contact_movement",
    "chain_kinematics",
    "heading_angle",
    "matrix_to_rotation_6d",
    "root_rotation_target",
    "rotation_6d_to_matrix",
    "twist_about",
    "yaw_rotation",
]

ROOT_CHANNELS = ("height", "step_x", "step_z", "heading_rate", "heading_cos", "heading_sin")


@dataclass
class Body:
    """What a body decoder produces for a batch of windows.

    Attributes:
        positions: (B, T, J, 3) joint positions in metres (FK of ``rotations`` on the rest
            offsets, the root at ``positions[:, :, root]``).
        rotations: (B, T, J, 3, 3) local rotation matrices (relative to the parent; the
            root's is its world rotation), or None when the decoder emits free positions.
    """

    positions: torch.Tensor
    rotations: Optional[torch.Tensor] = None


def rotation_6d_to_matrix(d6: torch.Tensor) -> torch.Tensor:
    """(..., 6) -> (..., 3, 3): Gram-Schmidt of the two columns (Zhou et al. 2019).

    The first three numbers are the first column's direction, the last three the second
    column's before orthogonalisation; the third column is their cross product.
    """
    a1, a2 = d6[..., :3], d6[..., 3:]
    b1 = nn.functional.normalize(a1, dim=-1, eps=1e-8)
    b2 = nn.functional.normalize(a2 - (b1 * a2).sum(-1, keepdim=True) * b1, dim=-1, eps=1e-8)
    b3 = torch.linalg.cross(b1, b2, dim=-1)
    return torch.stack([b1, b2, b3], dim=-1)


def matrix_to_rotation_6d(mat: torch.Tensor) -> torch.Tensor:
    """(..., 3, 3) -> (..., 6): the first two columns (inverse of :func:`rotation_6d_to_matrix`).

    Example:
        >>> R = yaw_rotation(torch.tensor(0.3))
        >>> bool(torch.allclose(rotation_6d_to_matrix(matrix_to_rotation_6d(R)), R, atol=1e-6))
        True
    """
    return torch.cat([mat[..., :, 0], mat[..., :, 1]], dim=-1)


def yaw_rotation(theta: torch.Tensor) -> torch.Tensor:
    """Rotations about +Y by ``theta`` radians, (...) -> (..., 3, 3)."""
    c, s = torch.cos(theta), torch.sin(theta)
    o, z = torch.ones_like(theta), torch.zeros_like(theta)
    return torch.stack([c, z, s, z, o, z, -s, z, c], dim=-1).reshape(theta.shape + (3, 3))


def heading_angle(mat: torch.Tensor) -> torch.Tensor:
    """Twist angle about +Y of rotations (..., 3, 3) in radians (swing-twist decomposition).

    For a quaternion (w, x, y, z) the twist about Y is ``2 atan2(y, w)``; in matrix terms
    ``atan2(R02 - R20, R00 + R22)``, exact for any rotation whose swing is below pi.

    Example:
        >>> round(float(heading_angle(yaw_rotation(torch.tensor(1.2)))), 6)
        1.2
    """
    return torch.atan2(mat[..., 0, 2] - mat[..., 2, 0], mat[..., 0, 0] + mat[..., 2, 2])


def twist_about(mat: torch.Tensor, axis: torch.Tensor) -> torch.Tensor:
    """sin(angle) * (rotation axis . ``axis``) of rotations (..., 3, 3): zero exactly when a
    rotation (below pi) has no twist about ``axis`` (..., 3) (unit vectors).

    A rotation with no twist about ``a`` is the minimal rotation taking ``a`` to ``R a``,
    which is how the project's inverse kinematics
    (:func:`flowkit_motion.data.bvh.positions_to_rotations`) picks a one-child joint's
    rotation: this is the penalty that makes a decoder choose the same one.
    """
    vee = torch.stack(
        [mat[..., 2, 1] - mat[..., 1, 2], mat[..., 0, 2] - mat[..., 2, 0], mat[..., 1, 0] - mat[..., 0, 1]], dim=-1
    )
    return 0.5 * (vee * axis).sum(-1)


def chain_kinematics(
    local_rot: torch.Tensor, root_pos: torch.Tensor, parents: Sequence[int], offsets: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """World rotations and positions from local rotations on rigid rest offsets.

    Args:
        local_rot: (..., J, 3, 3) local rotations (the root's is its world rotation).
        root_pos: (..., 3) world position of the root joint.
        parents: J parent indices (-1 for the root), parents first.
        offsets: (J, 3) rest offsets of each joint in its parent's frame (metres).

    Returns:
        (world rotations (..., J, 3, 3), world positions (..., J, 3)).

    Example:
        >>> R = torch.eye(3).expand(1, 2, 3, 3)
        >>> _, p = chain_kinematics(R, torch.zeros(1, 3), [-1, 0], torch.tensor([[0.0, 0, 0], [0, 1.0, 0]]))
        >>> p[0, 1].tolist()
        [0.0, 1.0, 0.0]
    """
    glob: list[torch.Tensor] = []
    pos: list[torch.Tensor] = []
    for j, p in enumerate(parents):
        if p < 0:
            glob.append(local_rot[..., j, :, :])
            pos.append(root_pos)
        else:
            glob.append(glob[p] @ local_rot[..., j, :, :])
            pos.append(pos[p] + (glob[p] @ offsets[j].unsqueeze(-1)).squeeze(-1))
    return torch.stack(glob, dim=-3), torch.stack(pos, dim=-2)


def _cubic_bspline(u: np.ndarray) -> np.ndarray:
    u = np.abs(u)
    return np.where(u < 1, 2.0 / 3.0 - u**2 + u**3 / 2.0, np.where(u < 2, (2.0 - u) ** 3 / 6.0, 0.0))


def bspline_kernel(factor: int) -> tuple[torch.Tensor, int]:
    """Taps of the uniform cubic B-spline sampled at ``factor`` frames per control point,
    and the crop offset that centres control point i on frames [i * factor, (i+1) * factor)."""
    offset = math.ceil(3.5 * factor - 0.5)
    m = np.arange(4 * factor + 1)
    taps = _cubic_bspline((m - offset + 0.5 + 1.5 * factor) / factor)
    return torch.tensor(taps, dtype=torch.float64), offset


def bspline_upsample(control: torch.Tensor, factor: int) -> torch.Tensor:
    """(B, C, L) control points -> (B, C, L * factor) frames of a uniform cubic B-spline.

    Control point i sits at the centre of frames [i * factor, (i + 1) * factor); the two
    ends are extended by repeating the first and last control points. The result is a
    fixed linear map of the controls (a transposed convolution, so any L works: the
    decoder stays fully convolutional in time), twice continuously differentiable in time.
    ``factor`` 1 returns the input.

    Example:
        >>> c = torch.ones(1, 2, 5)
        >>> bool(torch.allclose(bspline_upsample(c, 2), torch.ones(1, 2, 10)))  # partition of unity
        True
    """
    if factor == 1:
        return control
    B, C, L = control.shape
    taps, offset = bspline_kernel(factor)
    padded = torch.cat([control[..., :1].expand(B, C, 2), control, control[..., -1:].expand(B, C, 2)], dim=-1)
    # conv_transpose1d(x, w)[n] = sum_i x[i] w[n - i * factor]: frame t is n = t + offset
    w = taps.to(control).reshape(1, 1, -1)
    out = nn.functional.conv_transpose1d(padded.reshape(B * C, 1, L + 4), w, stride=factor)
    return out[..., offset : offset + L * factor].reshape(B, C, L * factor)


@dataclass(frozen=True)
class BodyLayout:
    """Which channels of the decoder's per-frame output are what, for one skeleton.

    Attributes:
        parents: J parent indices (parents first, one root).
        offsets: (J, 3) rest offsets in metres.
        rotating: indices of the joints whose rotation is emitted (those with children;
            a leaf's rotation moves no joint, so it is the identity, as the project's IK
            makes it).
        root: index of the root joint.
    """

    parents: tuple[int, ...]
    offsets: torch.Tensor
    rotating: tuple[int, ...]
    root: int

    @classmethod
    def from_skeleton(cls, parents: Sequence[int], offsets: Sequence[Sequence[float]]) -> "BodyLayout":
        par = tuple(int(p) for p in parents)
        roots = [j for j, p in enumerate(par) if p < 0]
        if len(roots) != 1:
            raise ValueError(f"parents: a body decoder needs exactly one root joint, got {len(roots)}")
        if any(not (-1 <= p < j) for j, p in enumerate(par)):
            raise ValueError("parents: every parent must come before its child (index < joint)")
        # on the CPU whatever the default device (a config check builds models on 'meta')
        off = torch.as_tensor(np.asarray(offsets, dtype=np.float32), device="cpu")
        if off.shape != (len(par), 3):
            raise ValueError(f"rest_offsets: expected ({len(par)}, 3) for {len(par)} joints, got {tuple(off.shape)}")
        has_child = {p for p in par if p >= 0}
        rotating = tuple(j for j in range(len(par)) if j in has_child or par[j] < 0)
        return cls(par, off, rotating, roots[0])

    @property
    def num_channels(self) -> int:
        """6 per rotating joint plus the root's 6 (:data:`ROOT_CHANNELS`)."""
        return 6 * len(self.rotating) + len(ROOT_CHANNELS)

    def twist_axes(self) -> tuple[list[int], torch.Tensor]:
        """Joints with exactly one child and the unit rest offset of that child (the axis
        their rotation must not twist about, as in the project's IK); the root's heading-
        relative rotation uses +Y (its twist about Y is the heading)."""
        kids: dict[int, list[int]] = {}
        for j, p in enumerate(self.parents):
            if p >= 0:
                kids.setdefault(p, []).append(j)
        joints, axes = [], []
        for j in self.rotating:
            if j == self.root:
                joints.append(j)
                axes.append(torch.tensor([0.0, 1.0, 0.0], device="cpu"))
            elif len(kids.get(j, [])) == 1 and float(self.offsets[kids[j][0]].norm()) > 1e-9:
                joints.append(j)
                axes.append(nn.functional.normalize(self.offsets[kids[j][0]], dim=0))
        return joints, torch.stack(axes)


def body_from_channels(
    channels: torch.Tensor, layout: BodyLayout, offsets: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Decoder channels (B, T, C) in physical units -> (positions, local rotations, heading-relative root rotation).

    ``channels`` holds the 6-D rotation of every joint of ``layout.rotating`` (the root's
    relative to its heading frame) followed by :data:`ROOT_CHANNELS`: root height (m),
    root displacement since the previous frame in the heading frame (m), heading change
    since the previous frame (rad) and the first frame's heading as (cos, sin). The root
    starts at x = z = 0 (as every training window does) and moves by the displacements;
    frame 0's displacement and rate are not used.

    Returns:
        positions (B, T, J, 3); local rotations (B, T, J, 3, 3) (identity for the leaves);
        the root's rotation relative to its heading frame (B, T, 3, 3) (for the twist penalty).
    """
    B, T, _ = channels.shape
    J = len(layout.parents)
    n_rot = len(layout.rotating)
    rot = rotation_6d_to_matrix(channels[..., : 6 * n_rot].reshape(B, T, n_rot, 6))
    height, step, rate = channels[..., 6 * n_rot], channels[..., 6 * n_rot + 1 : 6 * n_rot + 3], channels[..., -3]
    heading0 = torch.atan2(channels[:, 0, -1], channels[:, 0, -2])  # (B,)
    rate = torch.cat([torch.zeros_like(rate[:, :1]), rate[:, 1:]], dim=1)
    heading = heading0[:, None] + torch.cumsum(rate, dim=1)  # (B, T)
    c, s = torch.cos(heading), torch.sin(heading)
    # yaw(heading) applied to the (x, z) displacement: x' = c x + s z, z' = -s x + c z
    dx = c * step[..., 0] + s * step[..., 1]
    dz = -s * step[..., 0] + c * step[..., 1]
    world = torch.stack([dx, dz], dim=-1)
    world = torch.cat([torch.zeros_like(world[:, :1]), world[:, 1:]], dim=1)
    path = torch.cumsum(world, dim=1)
    root_pos = torch.stack([path[..., 0], height, path[..., 1]], dim=-1)
    k = layout.rotating.index(layout.root)
    relative = rot[:, :, k]
    eye = torch.eye(3, dtype=channels.dtype, device=channels.device).expand(B, T, J, 3, 3)
    index = torch.tensor(layout.rotating, device=channels.device)
    world_root = yaw_rotation(heading) @ relative
    rot = torch.cat([rot[:, :, :k], world_root.unsqueeze(2), rot[:, :, k + 1 :]], dim=2)
    local = eye.index_copy(2, index, rot) if n_rot < J else rot
    _, positions = chain_kinematics(local, root_pos, layout.parents, offsets)
    return positions, local, relative


def channels_from_rotations(local: np.ndarray, root_pos: np.ndarray, layout: BodyLayout) -> np.ndarray:
    """Inverse of :func:`body_from_channels` for training statistics: (N, T, J, 3, 3) local
    rotations and (N, T, 3) root positions (numpy) -> (N, T, C) channels."""
    loc = torch.as_tensor(local, dtype=torch.float64)
    root = torch.as_tensor(root_pos, dtype=torch.float64)
    g0 = loc[:, :, layout.root]
    heading = heading_angle(g0)  # (N, T)
    relative = yaw_rotation(-heading) @ g0
    rot = loc[:, :, list(layout.rotating)].clone()
    rot[:, :, layout.rotating.index(layout.root)] = relative
    d6 = matrix_to_rotation_6d(rot).reshape(*rot.shape[:2], -1)
    delta = torch.diff(root, dim=1, prepend=root[:, :1])
    c, s = torch.cos(heading), torch.sin(heading)
    # the inverse yaw of the world displacement: x = c dx - s dz, z = s dx + c dz
    step_x = c * delta[..., 0] - s * delta[..., 2]
    step_z = s * delta[..., 0] + c * delta[..., 2]
    rate = torch.diff(heading, dim=1, prepend=heading[:, :1])
    rate = torch.atan2(torch.sin(rate), torch.cos(rate))
    extra = torch.stack([root[..., 1], step_x, step_z, rate, c, s], dim=-1)
    return torch.cat([d6, extra], dim=-1).numpy()


@torch.no_grad()
def body_statistics(
    windows: torch.Tensor, layout: BodyLayout, max_windows: int = 256
) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-channel mean and std of the body channels of training windows (N, T, J, 3).

    The channels come from the project's inverse kinematics
    (:func:`~flowkit_motion.data.bvh.positions_to_rotations`, exact on rigid skeletons: the
    targets forward kinematics reproduces) on an evenly spaced subsample of at most
    ``max_windows`` windows. The displacements and heading rate are measured from frame 1
    (frame 0 has none); the first frame's heading (cos, sin) is left unscaled (it enters
    through atan2, which is scale-free).

    Returns:
        (mean (C,), std (C,) clamped at 0.01), float32.
    """
    pick = torch.linspace(0, windows.shape[0] - 1, min(max_windows, windows.shape[0])).round().long()
    x = windows[pick].double().numpy()
    N, T, J = x.shape[:3]
    flat = x.reshape(N * T, J, 3)
    local = positions_to_rotations(flat, np.array(layout.parents), layout.offsets.double().numpy())
    ch = torch.from_numpy(channels_from_rotations(local.reshape(N, T, J, 3, 3), x[:, :, layout.root], layout)).float()
    flat_ch = ch.reshape(-1, ch.shape[-1])
    mean, std = flat_ch.mean(0), flat_ch.std(0)
    moving = ch[:, 1:, -5:-2].reshape(-1, 3)
    mean[-5:-2], std[-5:-2] = moving.mean(0), moving.std(0)
    mean[-2:], std[-2:] = 0.0, 1.0
    return mean, std.clamp_min(1e-2)


def contact_movement(x: torch.Tensor, x_hat: torch.Tensor, feet: torch.Tensor) -> torch.Tensor:
    """(B, T - 1, F) movement per frame (metres) of the predicted feet where the real ones rest.

    A real foot rests between frames t - 1 and t when it is within 5 cm of its lowest
    height in the window at both frames and moves under 5 mm; elsewhere the term is 0.

    Args:
        x, x_hat: (B, T, J, 3) real and predicted positions (metres).
        feet: (J,) bool mask of the joints watched.

    Example:
        >>> x = torch.zeros(1, 3, 1, 3); x_hat = x.clone(); x_hat[0, 2, 0, 0] = 0.1
        >>> contact_movement(x, x_hat, torch.tensor([True]))[0, :, 0].tolist()
        [0.0, 0.10000000149011612]
    """
    idx = feet.nonzero().squeeze(-1)
    f, f_hat = x[:, :, idx], x_hat[:, :, idx]
    height = f[..., 1]
    low = height - height.min(dim=1, keepdim=True).values < 0.05
    still = torch.linalg.vector_norm(f.diff(dim=1), dim=-1) < 0.005
    rest = low[:, 1:] & low[:, :-1] & still
    moved = torch.linalg.vector_norm(f_hat.diff(dim=1), dim=-1)
    return torch.where(rest, moved, torch.zeros_like(moved))


def root_rotation_target(x: torch.Tensor, layout: BodyLayout) -> torch.Tensor:
    """(B, T, 3, 3) world rotation of the root of positions (B, T, J, 3): the Kabsch fit of
    its child bones onto their rest offsets, as the project's inverse kinematics finds it
    (:func:`~flowkit_motion.data.kinematics.positions_to_rotations`), in torch.

    Example:
        >>> lay = BodyLayout.from_skeleton([-1, 0, 0], [[0, 0, 0], [1.0, 0, 0], [0, 1.0, 0]])
        >>> x = torch.tensor([[0.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]]).expand(1, 1, 3, 3)  # a quarter turn about +Y
        >>> bool(torch.allclose(root_rotation_target(x, lay)[0, 0], yaw_rotation(torch.tensor(math.pi / 2)), atol=1e-6))
        True
    """
    kids = [j for j, p in enumerate(layout.parents) if p == layout.root and float(layout.offsets[j].norm()) > 1e-9]
    src = layout.offsets[kids].to(x)  # (K, 3)
    dst = x[:, :, kids] - x[:, :, layout.root : layout.root + 1]  # (B, T, K, 3)
    h = dst.transpose(-1, -2) @ src  # sum_k dst_k src_k^T
    u, _, vt = torch.linalg.svd(h)
    d = torch.sign(torch.linalg.det(u @ vt))
    d = torch.where(d == 0, torch.ones_like(d), d)
    diag = torch.stack([torch.ones_like(d), torch.ones_like(d), d], dim=-1)
    return (u * diag[..., None, :]) @ vt
