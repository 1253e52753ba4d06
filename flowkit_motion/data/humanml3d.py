"""HumanML3D: the 263-dim feature files (``new_joint_vecs``) and joint files (``new_joints``).

Feature layout for the 22-joint ``t2m`` skeleton (4 + 63 + 126 + 66 + 4 = 263 per frame):
``[0]`` root angular velocity about Y, ``[1:3]`` root linear velocity on XZ in the root's
facing frame, ``[3]`` root height, ``[4:67]`` root-relative positions of joints 1..21
expressed in the facing frame ("ric"), ``[67:193]`` 6D local rotations, ``[193:259]``
local joint velocities, ``[259:263]`` foot contacts.

Recovery (our code, after the published description of HumanML3D's ``recover_from_ric``):
the heading angle a_t is the cumulative sum of the angular velocities of frames < t
(a_0 = 0); HumanML3D stores it as the quaternion (cos a, 0, sin a, 0), i.e. a rotation by
2a about +Y, and undoes it with the inverse, a rotation by -2a. The root's XZ position is
the cumulative sum of the de-rotated velocities of frames < t, its height is ``[3]``;
the other joints are the ric positions rotated by the same inverse heading, plus the
root's XZ.
"""

from __future__ import annotations

import warnings
from pathlib import Path
from typing import Optional, Tuple, Union

import numpy as np

from flowkit_motion.data.clips import MotionClips
from flowkit_motion.data.skeletons import get_skeleton

__all__ = ["recover_root", "recover_from_ric", "read_features", "read_joints", "load_humanml3d", "FEATURE_DIM"]

FEATURE_DIM = 263
NAME = "humanml3d-22"
FPS = 20.0


def _yaw(angle: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotation by ``angle`` about +Y (column vectors)."""
    c, s = np.cos(angle), np.sin(angle)
    o, z = np.ones_like(angle), np.zeros_like(angle)
    return np.stack([c, z, s, z, o, z, -s, z, c], axis=-1).reshape(angle.shape + (3, 3))


def _check_features(x: np.ndarray, joints: int) -> np.ndarray:
    x = np.asarray(x, dtype=np.float64)
    need = 4 + (joints - 1) * 3
    if x.ndim < 2 or x.shape[-1] < need:
        raise ValueError(f"features: expected (..., T, >= {need}) for {joints} joints, got {x.shape}")
    return x


def recover_root(features: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
    """Root heading rotations and positions from HumanML3D features.

    Args:
        features: (..., T, D) with D >= 4.
    Returns:
        (inverse-heading matrices (..., T, 3, 3), root positions (..., T, 3)).
    """
    x = np.asarray(features, dtype=np.float64)
    ang = np.zeros(x.shape[:-1])
    ang[..., 1:] = np.cumsum(x[..., :-1, 0], axis=-1)
    inv = _yaw(-2.0 * ang)  # inverse of HumanML3D's (cos a, 0, sin a, 0) quaternion
    vel = np.zeros(x.shape[:-1] + (3,))
    vel[..., 1:, 0] = x[..., :-1, 1]
    vel[..., 1:, 2] = x[..., :-1, 2]
    root = np.cumsum(np.einsum("...ij,...j->...i", inv, vel), axis=-2)
    root[..., 1] = x[..., 3]
    return inv, root


def recover_from_ric(features: np.ndarray, joints: int = 22) -> np.ndarray:
    """World joint positions (..., T, joints, 3) from HumanML3D features (..., T, 263).

    Example:
        >>> xyz = recover_from_ric(np.load("new_joint_vecs/012314.npy"))  # doctest: +SKIP
        >>> xyz.shape                                                      # doctest: +SKIP
        (170, 22, 3)
    """
    x = _check_features(features, joints)
    inv, root = recover_root(x)
    ric = x[..., 4 : 4 + (joints - 1) * 3].reshape(x.shape[:-1] + (joints - 1, 3))
    pos = np.einsum("...ij,...kj->...ki", inv, ric)
    pos[..., 0] += root[..., None, 0]
    pos[..., 2] += root[..., None, 2]
    return np.concatenate([root[..., None, :], pos], axis=-2)


def _load_npy(path: Path) -> np.ndarray:
    try:
        a = np.load(path, allow_pickle=False)
    except Exception as exc:
        raise ValueError(f"{path}: not a readable .npy file ({exc})") from None
    if not np.isfinite(a).all():
        raise ValueError(f"{path}: contains NaN or inf")
    return a


def read_features(
    path: Union[str, Path], mean: Optional[np.ndarray] = None, std: Optional[np.ndarray] = None
) -> np.ndarray:
    """A (T, 263) feature file; with ``mean``/``std`` given it is treated as normalised and
    de-normalised (x * std + mean)."""
    p = Path(path)
    a = _load_npy(p)
    if a.ndim != 2 or a.shape[1] != FEATURE_DIM:
        raise ValueError(f"{p}: expected (T, {FEATURE_DIM}) features, got {a.shape}")
    if mean is not None and std is not None:
        a = a * np.asarray(std) + np.asarray(mean)
    return a.astype(np.float32)


def read_joints(path: Union[str, Path]) -> np.ndarray:
    """A (T, 22, 3) joints file (metres, Y up, 20 fps)."""
    p = Path(path)
    a = _load_npy(p)
    if a.ndim != 3 or a.shape[1:] != (22, 3):
        raise ValueError(f"{p}: expected (T, 22, 3) joints, got {a.shape}")
    return a.astype(np.float32)


def load_humanml3d(split: str = "all", root=None, source: str = "auto", on_error: str = "raise") -> MotionClips:
    """HumanML3D clips (no action labels: labels are -1).

    Args:
        split: "all", or a split name with a ``{split}.txt`` list of ids in ``root``.
        root: folder with ``new_joints/`` and/or ``new_joint_vecs/``.
        source: "joints", "features" (recovered with :func:`recover_from_ric`) or "auto"
            (joints when present).
        on_error: "raise" or "skip" (skipped files listed in ``clips.skipped``).
    """
    if root is None:
        raise ValueError("root: HumanML3D is not bundled; pass the folder with new_joints/ or new_joint_vecs/")
    if on_error not in ("raise", "skip"):
        raise ValueError(f"on_error: expected 'raise' or 'skip', got {on_error!r}")
    r = Path(root)
    if source == "auto":
        source = "joints" if (r / "new_joints").is_dir() else "features"
    if source not in ("joints", "features"):
        raise ValueError(f"source: expected 'auto', 'joints' or 'features', got {source!r}")
    sub = r / ("new_joints" if source == "joints" else "new_joint_vecs")
    if not sub.is_dir():
        raise FileNotFoundError(f"root: {sub} does not exist")
    files = sorted(sub.glob("*.npy"))
    if split != "all":
        lst = r / f"{split}.txt"
        if not lst.is_file():
            raise ValueError(f"split: {lst} not found")
        ids = [s.strip() for s in lst.read_text().splitlines() if s.strip()]
        files = [sub / f"{i}.npy" for i in ids]
    pos, names, skipped = [], [], []
    for f in files:
        try:
            if not f.is_file():
                raise ValueError(f"{f}: listed in the split but missing")
            x = read_joints(f) if source == "joints" else recover_from_ric(read_features(f)).astype(np.float32)
        except ValueError as exc:
            if on_error == "raise":
                raise
            skipped.append((f.name, str(exc)))
            continue
        pos.append(x)
        names.append(f.stem)
    if skipped:
        warnings.warn(
            f"humanml3d: skipped {len(skipped)} file(s): " + "; ".join(f"{a}: {b}" for a, b in skipped), stacklevel=2
        )
    return MotionClips(
        positions=pos,
        labels=np.full(len(pos), -1),
        label_names=[],
        names=names,
        fps=FPS,
        skeleton=get_skeleton(NAME),
        dataset="humanml3d",
        split=split,
        skipped=skipped,
        source=str(r),
    )
