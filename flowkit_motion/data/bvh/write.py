"""BVH writing: xyz joint positions of a known skeleton as a BVH file (rotations fitted by
:func:`flowkit_motion.data.kinematics.positions_to_rotations`)."""

from __future__ import annotations

import os
from pathlib import Path
from typing import List, Optional, Union

import numpy as np

from flowkit.fileio import atomic_write_text
from flowkit_motion.data.kinematics import children_of, positions_to_rotations
from flowkit_motion.data.motion import check_fps
from flowkit_motion.data.rotations import matrix_to_euler
from flowkit_motion.data.skeletons import Skeleton, get_skeleton

__all__ = ["write_bvh"]


def write_bvh(
    path: Union[str, os.PathLike],
    positions: np.ndarray,
    skeleton,
    fps: float,
    offsets: Optional[np.ndarray] = None,
    order: str = "ZXY",
    units_per_metre: float = 100.0,
    rotations: Optional[np.ndarray] = None,
) -> Path:
    """Export xyz joint positions of a known skeleton as BVH (atomic write).

    The root gets 6 channels (``Xposition Yposition Zposition`` + rotations), every other
    joint 3 rotation channels in ``order``. Rest offsets: ``offsets`` if given, else the
    skeleton's rest directions scaled to the clip's mean bone lengths, else frame 0 of the
    clip (so frame 0 then has identity local rotations). Bones of constant length come back
    exactly; varying lengths (generated motion) are made rigid at their mean length.

    Args:
        path: output .bvh; positions: (T, J, 3) metres; skeleton: a Skeleton or its name;
        fps: frame rate; offsets: optional (J, 3) rest offsets in metres; order: rotation
        channel order; units_per_metre: 100 writes centimetres (read back with scale=0.01);
        rotations: optional (T, J, 3, 3) local rotations (a body decoder's own) written as
        they are instead of the ones inverse kinematics fits to ``positions`` (needs
        ``offsets``, the rest offsets they turn into ``positions``; the root's position
        channels still come from ``positions``).
    Returns:
        the written path.

    Example:
        >>> write_bvh("out.bvh", samples.positions[0], "bandai-namco-2", fps=20)  # doctest: +SKIP
    """
    skel = get_skeleton(skeleton) if isinstance(skeleton, str) else skeleton
    if not isinstance(skel, Skeleton):
        raise TypeError(f"skeleton: expected a Skeleton or a name, got {type(skeleton).__name__}")
    pos = np.asarray(positions, dtype=np.float64)
    J = len(skel.joint_names)
    if pos.ndim != 3 or pos.shape[1:] != (J, 3) or pos.shape[0] < 1:
        raise ValueError(f"positions: expected (T, {J}, 3) for skeleton {skel.name!r}, got {tuple(pos.shape)}")
    if not np.isfinite(pos).all():
        raise ValueError("positions: contains NaN or inf")
    fps = check_fps(fps)
    if len(order) != 3 or set(order.upper()) != {"X", "Y", "Z"}:
        raise ValueError(f"order: expected a permutation of 'XYZ', got {order!r}")
    order = order.upper()
    par = np.asarray(skel.parents, dtype=np.int64)
    bones = pos - np.where(par[None, :, None] >= 0, pos[:, np.maximum(par, 0)], pos)  # root bone = 0
    if offsets is not None:
        off = np.array(offsets, dtype=np.float64)  # a copy: the root entry is zeroed below
        if off.shape != (J, 3):
            raise ValueError(f"offsets: expected ({J}, 3), got {off.shape}")
    elif skel.rest_offsets is not None:
        dirs = np.asarray(skel.rest_offsets, dtype=np.float64)
        norm = np.linalg.norm(dirs, axis=-1, keepdims=True)
        lengths = np.linalg.norm(bones, axis=-1).mean(0)[:, None]
        off = np.where(norm > 1e-12, dirs / np.where(norm > 1e-12, norm, 1.0), 0.0) * lengths
    else:
        off = bones[0].copy()
    # a given root OFFSET is only a placement (the root's position channels replace it):
    # written as given so the hierarchy is the caller's, and left out of the rotation fit
    header_off = off.copy() if offsets is not None else None
    off[par < 0] = 0.0
    if rotations is None:
        local = positions_to_rotations(pos, par, off)
    else:
        if offsets is None:
            raise ValueError("rotations: need offsets= (the rest offsets the rotations are relative to)")
        local = np.asarray(rotations, dtype=np.float64)
        if local.shape != (pos.shape[0], J, 3, 3) or not np.isfinite(local).all():
            raise ValueError(f"rotations: expected finite ({pos.shape[0]}, {J}, 3, 3), got {tuple(local.shape)}")
    eul = matrix_to_euler(local, order)  # (T, J, 3)
    ch = children_of(par)
    rot_names = [f"{a}rotation" for a in order]
    u = float(units_per_metre)

    out_lines: List[str] = ["HIERARCHY"]

    def emit(j: int, depth: int) -> None:
        ind = "\t" * depth
        kw = "ROOT" if par[j] < 0 else "JOINT"
        out_lines.append(f"{ind}{kw} {skel.joint_names[j]}")
        out_lines.append(f"{ind}{{")
        o = (off if header_off is None else header_off)[j] * u
        out_lines.append(f"{ind}\tOFFSET {o[0]:.6f} {o[1]:.6f} {o[2]:.6f}")
        chans = (["Xposition", "Yposition", "Zposition"] if par[j] < 0 else []) + rot_names
        out_lines.append(f"{ind}\tCHANNELS {len(chans)} " + " ".join(chans))
        if ch[j]:
            for c in ch[j]:
                emit(c, depth + 1)
        else:
            # End Site along the incoming bone (a quarter of its length) so viewers draw a leaf bone
            e = off[j] * 0.25 * u
            out_lines.append(f"{ind}\tEnd Site")
            out_lines.append(f"{ind}\t{{")
            out_lines.append(f"{ind}\t\tOFFSET {e[0]:.6f} {e[1]:.6f} {e[2]:.6f}")
            out_lines.append(f"{ind}\t}}")
        out_lines.append(f"{ind}}}")

    order_joints: List[int] = []

    def walk(j: int) -> None:
        order_joints.append(j)
        for c in ch[j]:
            walk(c)

    for r in np.flatnonzero(par < 0):
        emit(int(r), 0)
        walk(int(r))
    T = pos.shape[0]
    out_lines += ["MOTION", f"Frames: {T}", f"Frame Time: {1.0 / fps:.8f}"]
    cols = []
    for j in order_joints:
        if par[j] < 0:
            cols.append(pos[:, j] * u)
        cols.append(eul[:, j])
    table = np.concatenate(cols, axis=1)
    body = "\n".join(" ".join(f"{v:.6f}" for v in row) for row in table)
    text = "\n".join(out_lines) + "\n" + body + "\n"
    return atomic_write_text(path, text)
