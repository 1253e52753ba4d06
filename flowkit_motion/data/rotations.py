"""Rotation helpers (numpy, vectorised over any leading batch shape).

Conventions: rotation matrices act on column vectors (``v_parent = R @ v_local``). BVH
channel order ``Zrotation Xrotation Yrotation`` means ``R = Rz @ Rx @ Ry`` (intrinsic
Z, then X, then Y), angles in degrees in the file.
"""

from __future__ import annotations

import warnings

import numpy as np
from scipy.spatial.transform import Rotation

__all__ = [
    "axis_rotation",
    "euler_to_matrix",
    "matrix_to_euler",
    "minimal_rotation",
    "kabsch",
    "yaw_matrix",
]

_AXES = {"X": 0, "Y": 1, "Z": 2}


def axis_rotation(axis: str, angle_rad: np.ndarray) -> np.ndarray:
    """Rotation matrices about one coordinate axis.

    Args:
        axis: "X", "Y" or "Z".
        angle_rad: angles in radians, any shape S.
    Returns:
        (S..., 3, 3) matrices.

    Example:
        >>> (axis_rotation("Z", np.array(np.pi / 2)) @ np.array([1.0, 0, 0])).round(6) + 0.0
        array([0., 1., 0.])
    """
    a = np.asarray(angle_rad, dtype=np.float64)
    c, s = np.cos(a), np.sin(a)
    o, z = np.ones_like(a), np.zeros_like(a)
    if axis == "X":
        m = [o, z, z, z, c, -s, z, s, c]
    elif axis == "Y":
        m = [c, z, s, z, o, z, -s, z, c]
    elif axis == "Z":
        m = [c, -s, z, s, c, z, z, z, o]
    else:
        raise ValueError(f"axis: expected 'X', 'Y' or 'Z', got {axis!r}")
    return np.stack(m, axis=-1).reshape(a.shape + (3, 3))


def euler_to_matrix(angles_deg: np.ndarray, order: str) -> np.ndarray:
    """Intrinsic Euler angles (degrees) in ``order`` (e.g. "ZXY") to matrices.

    Args:
        angles_deg: (..., k) angles, k = len(order), column i about axis order[i].
        order: axes string of length 1..3 (repeats allowed).
    Returns:
        (..., 3, 3) matrices ``R = R_order[0] @ R_order[1] @ ...``.
    """
    ang = np.deg2rad(np.asarray(angles_deg, dtype=np.float64))
    out = None
    for i, ax in enumerate(order):
        r = axis_rotation(ax, ang[..., i])
        out = r if out is None else out @ r
    if out is None:
        out = np.broadcast_to(np.eye(3), ang.shape[:-1] + (3, 3)).copy()
    return out


def matrix_to_euler(mats: np.ndarray, order: str) -> np.ndarray:
    """Inverse of :func:`euler_to_matrix` for 3 distinct axes (Tait-Bryan), degrees.

    At gimbal lock the split between the first and third angle is arbitrary but the
    matrix is still reproduced exactly.
    """
    if len(order) != 3 or len(set(order)) != 3:
        raise ValueError(f"order: expected three distinct axes such as 'ZXY', got {order!r}")
    m = np.asarray(mats, dtype=np.float64)
    flat = m.reshape(-1, 3, 3)
    with warnings.catch_warnings():
        # gimbal lock is handled by scipy (third angle set to 0); the matrix is exact
        warnings.simplefilter("ignore", UserWarning)
        e = Rotation.from_matrix(flat).as_euler(order.upper(), degrees=True)
    return e.reshape(m.shape[:-2] + (3,))


def minimal_rotation(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Smallest rotation taking direction ``a`` to direction ``b`` (no twist about them).

    Args:
        a, b: (..., 3) vectors (need not be unit; zero vectors give the identity).
    Returns:
        (..., 3, 3) matrices R with R @ a_hat = b_hat. Antiparallel inputs rotate by pi
        about an axis perpendicular to ``a``.
    """
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    a, b = np.broadcast_arrays(a, b)
    na = np.linalg.norm(a, axis=-1, keepdims=True)
    nb = np.linalg.norm(b, axis=-1, keepdims=True)
    zero = (na[..., 0] < 1e-12) | (nb[..., 0] < 1e-12)
    ua = a / np.where(na < 1e-12, 1.0, na)
    ub = b / np.where(nb < 1e-12, 1.0, nb)
    v = np.cross(ua, ub)
    c = np.sum(ua * ub, axis=-1)
    eye = np.broadcast_to(np.eye(3), a.shape[:-1] + (3, 3))
    vx = np.zeros(a.shape[:-1] + (3, 3))
    vx[..., 0, 1], vx[..., 0, 2] = -v[..., 2], v[..., 1]
    vx[..., 1, 0], vx[..., 1, 2] = v[..., 2], -v[..., 0]
    vx[..., 2, 0], vx[..., 2, 1] = -v[..., 1], v[..., 0]
    anti = c < -1.0 + 1e-9
    denom = np.where(anti, 1.0, 1.0 + c)[..., None, None]
    r = eye + vx + vx @ vx / denom
    if np.any(anti):
        # pi rotation about any axis perpendicular to a: R = 2 n n^T - I
        ua_anti = ua[anti]
        helper = np.where(np.abs(ua_anti[:, :1]) < 0.9, np.array([1.0, 0, 0]), np.array([0, 1.0, 0]))
        n = np.cross(ua_anti, helper)
        n /= np.linalg.norm(n, axis=-1, keepdims=True)
        r[anti] = 2 * n[:, :, None] * n[:, None, :] - np.eye(3)
    if np.any(zero):
        r[zero] = np.eye(3)
    return r


def kabsch(src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """Best rotation R (least squares) with R @ src_k ~ dst_k.

    Args:
        src: (..., K, 3) rest vectors; dst: (..., K, 3) target vectors.
    Returns:
        (..., 3, 3) proper rotations (det +1).
    """
    h = np.swapaxes(np.asarray(dst, np.float64), -1, -2) @ np.asarray(src, np.float64)  # sum dst src^T
    u, _, vt = np.linalg.svd(h)
    d = np.sign(np.linalg.det(u @ vt))
    d = np.where(d == 0, 1.0, d)
    diag = np.ones(h.shape[:-2] + (3,))
    diag[..., 2] = d
    return (u * diag[..., None, :]) @ vt


def yaw_matrix(angle_rad: np.ndarray) -> np.ndarray:
    """Rotation about the vertical Y axis (Y up)."""
    return axis_rotation("Y", angle_rad)
