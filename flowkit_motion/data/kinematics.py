"""Kinematics of a skeleton: forward kinematics, the inverse fit of rotations to joint
positions, and resampling in joint space (numpy, vectorised over frames).

Conventions: rotation matrices act on column vectors (``v_parent = R @ v_local``); a
joint's translation is expressed in its parent's frame, the root's is its world position;
parents come before their children.
"""

from __future__ import annotations

from typing import List, Tuple

import numpy as np
from scipy.spatial.transform import Rotation

from flowkit_motion.data.motion import Motion
from flowkit_motion.data.rotations import kabsch, minimal_rotation

__all__ = ["forward_kinematics", "positions_to_rotations", "resample_motion", "children_of"]


def forward_kinematics(
    local_rot: np.ndarray, local_trans: np.ndarray, parents: np.ndarray
) -> Tuple[np.ndarray, np.ndarray]:
    """World rotations and positions from local ones.

    Args:
        local_rot: (T, J, 3, 3); local_trans: (T, J, 3) translation of each joint in its
            parent's frame (the root's is its world position); parents: (J,), parents first.
    Returns:
        (global rotations (T, J, 3, 3), global positions (T, J, 3)).
    """
    T, J = local_rot.shape[:2]
    gr = np.empty_like(local_rot)
    gp = np.empty((T, J, 3))
    for j in range(J):
        p = int(parents[j])
        if p < 0:
            gr[:, j] = local_rot[:, j]
            gp[:, j] = local_trans[:, j]
        else:
            if p >= j:
                raise ValueError(f"parents: joint {j} has parent {p}; parents must come first")
            gr[:, j] = gr[:, p] @ local_rot[:, j]
            gp[:, j] = gp[:, p] + np.einsum("tij,tj->ti", gr[:, p], local_trans[:, j])
    return gr, gp


def children_of(parents: np.ndarray) -> List[List[int]]:
    """Each joint's children, in joint order (``parents``: (J,), -1 for a root).

    Example:
        >>> children_of(np.array([-1, 0, 0, 1]))
        [[1, 2], [3], [], []]
    """
    ch: List[List[int]] = [[] for _ in range(len(parents))]
    for j, p in enumerate(parents):
        if p >= 0:
            ch[int(p)].append(j)
    return ch


def positions_to_rotations(positions: np.ndarray, parents: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """Local rotations that make FK with ``offsets`` reproduce the bone directions.

    Per-bone alignment against the rest pose, parents first:
    - one child: global rotation = minimal rotation taking the parent-rotated rest bone
      onto the current bone, times the parent's global rotation (twist inherited from the
      parent, so it is stable over time and never flips);
    - several children whose rest offsets span a plane: Kabsch fit of all child bones
      (the twist then comes from the sibling frame, e.g. hips from the two legs);
    - leaves: the parent's rotation (local identity).

    Args:
        positions: (T, J, 3); parents: (J,); offsets: (J, 3) rest offsets.
    Returns:
        (T, J, 3, 3) local rotation matrices.
    """
    pos = np.asarray(positions, np.float64)
    T, J = pos.shape[:2]
    ch = children_of(parents)
    glob = np.empty((T, J, 3, 3))
    local = np.empty((T, J, 3, 3))
    eye = np.broadcast_to(np.eye(3), (T, 3, 3))
    for j in range(J):
        p = int(parents[j])
        gp = eye if p < 0 else glob[:, p]
        kids = [c for c in ch[j] if np.linalg.norm(offsets[c]) > 1e-9]
        if not kids:
            g = gp
        else:
            src = np.stack([offsets[c] for c in kids])  # (K, 3)
            dst = np.stack([pos[:, c] - pos[:, j] for c in kids], axis=1)  # (T, K, 3)
            rank = np.linalg.matrix_rank(src, tol=1e-6 * max(1.0, np.abs(src).max())) if len(kids) > 1 else 1
            if rank >= 2:
                g = kabsch(np.broadcast_to(src, dst.shape), dst)
            else:
                # collinear children: align their mean direction
                rest = np.einsum("tij,j->ti", gp, src.mean(0))
                g = minimal_rotation(rest, dst.mean(1)) @ gp
        glob[:, j] = g
        local[:, j] = np.swapaxes(gp, -1, -2) @ g
    return local


def _slerp(q0: np.ndarray, q1: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Shortest-path slerp of unit quaternions (..., 4), weight w broadcast on (...)."""
    dot = np.sum(q0 * q1, axis=-1)
    q1 = np.where(dot[..., None] < 0, -q1, q1)
    dot = np.clip(np.abs(dot), -1.0, 1.0)
    theta = np.arccos(dot)
    sin = np.sin(theta)
    small = sin < 1e-6
    safe = np.where(small, 1.0, sin)
    w0 = np.where(small, 1.0 - w, np.sin((1.0 - w) * theta) / safe)
    w1 = np.where(small, w, np.sin(w * theta) / safe)
    q = w0[..., None] * q0 + w1[..., None] * q1
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def resample_motion(motion: Motion, fps: float) -> Motion:
    """Resample a BVH motion in joint space: slerp of local rotations, linear local
    translations, then FK, at t = k / fps (k = 0 .. last with t <= (T - 1) / src_fps).

    Unlike interpolating world positions, this keeps every bone at its length (linear
    interpolation of positions shortens fast-moving bones: up to 13 mm on Bandai hands).

    Example:
        >>> from flowkit_motion.data.bvh.parse import EXAMPLE, parse_bvh
        >>> m = parse_bvh(EXAMPLE)  # one frame: nothing to interpolate
        >>> resample_motion(m, 20.0) is m
        True
    """
    if motion.channel_values is None and (motion.rotations is None or motion.translations is None):
        raise ValueError("motion: needs local rotations and translations (a Motion read from BVH)")
    if not (np.isfinite(fps) and fps > 0):
        raise ValueError(f"fps: expected a positive number, got {fps!r}")
    T, J = motion.positions.shape[:2]
    src = motion.fps
    if T == 1 or fps == src:
        return motion
    n = int(np.floor((T - 1) * fps / src + 1e-9)) + 1
    u = np.arange(n) * (src / fps)
    i0 = np.minimum(np.floor(u + 1e-9).astype(np.int64), T - 1)
    i1 = np.minimum(i0 + 1, T - 1)
    w = u - i0
    q = Rotation.from_matrix(motion.local_rotations().reshape(-1, 3, 3)).as_quat().reshape(T, J, 4)
    qi = _slerp(q[i0], q[i1], np.broadcast_to(w[:, None], (n, J)))
    rots = Rotation.from_quat(qi.reshape(-1, 4)).as_matrix().reshape(n, J, 3, 3)
    tr = motion.local_translations()
    trans = (1.0 - w)[:, None, None] * tr[i0] + w[:, None, None] * tr[i1]
    _, pos = forward_kinematics(rots, trans, motion.parents)
    return Motion(
        positions=pos,
        fps=float(fps),
        joint_names=list(motion.joint_names),
        parents=motion.parents,
        offsets=motion.offsets,
        rotations=rots,
        channels=list(motion.channels),
        channel_values=None,
        end_sites=list(motion.end_sites),
        source=motion.source,
        translations=trans,
        scale=motion.scale,
    )
