"""Foot lock: an optional clean-up that pins feet in floor contact and bends the legs to follow.

Off by default and never in place of the model's own motions: ``evaluate --foot-lock`` adds
a row of its own, ``sample --foot-lock`` writes a second file beside the model's.

Per foot joint (the joints :func:`~flowkit_motion.eval.plausibility.foot_joints` finds):

1. Contact: the foot is within ``height`` (5 cm, the skating measure's threshold) of the
   motion's lowest foot height (over all its feet and frames) for at least ``min_frames``
   consecutive frames.
2. Lock: within a contact segment the foot's horizontal (x, z) position is held at the
   position of the segment's slowest frame; the correction fades in and out linearly over
   ``blend`` frames at both ends of the segment so nothing jumps. Heights are kept.
3. Leg IK (two bones, analytic): the ankle (the foot joint's parent) and everything below
   it move by the correction, rigidly; the hip stays; the knee is placed where the thigh
   and shin keep their lengths of that very frame, in the plane of hip, ankle and the
   original knee (so the knee bends the way it bent). An ankle out of the leg's reach is
   put on the reach sphere (the foot then locks as far as the leg allows).

Every bone keeps its length in every frame (the thigh and shin by construction, the foot
by rigid translation, the rest untouched), so the clean-up changes the skating figures and
never the bone figures. This module sits beside the plausibility measures because it uses
their definition of a foot and of contact, which is also why its row is reported apart.

Example:
    >>> import numpy as np
    >>> from flowkit_motion.data import get_skeleton
    >>> skel = get_skeleton("bandai-namco-2")
    >>> x = np.zeros((1, 20, 21, 3)); x[..., 1] = np.linspace(-0.9, 0.6, 21)
    >>> np.allclose(foot_lock(x, skel), x)  # feet already still: nothing moves
    True
"""

from __future__ import annotations

from typing import Any, Optional, Sequence, Union

import numpy as np

from flowkit_motion.data.skeletons import Skeleton, get_skeleton
from flowkit_motion.eval.plausibility import CONTACT_HEIGHT, foot_joints

__all__ = ["contact_segments", "foot_lock"]


def contact_segments(contact: np.ndarray, min_frames: int) -> list[tuple[int, int, int]]:
    """Runs of True in a (N, T) mask that last at least ``min_frames``: (motion, start, end + 1).

    Example:
        >>> contact_segments(np.array([[True, True, False, True, True, True]]), 3)
        [(0, 3, 6)]
    """
    n, t = contact.shape
    padded = np.zeros((n, t + 2), dtype=np.int8)
    padded[:, 1:-1] = contact
    edges = np.diff(padded, axis=1)
    starts, ends = np.nonzero(edges == 1), np.nonzero(edges == -1)
    # both come row-major: the k-th start and the k-th end are one run
    return [(int(i), int(s), int(e)) for i, s, e in zip(starts[0], starts[1], ends[1]) if e - s >= min_frames]


def _lock_offsets(foot: np.ndarray, low: np.ndarray, height: float, min_frames: int, blend: int) -> np.ndarray:
    """(N, T, 3) horizontal corrections that hold a foot (N, T, 3) still in its contact runs
    (heights within ``height`` of ``low`` (N,), the motion's lowest foot height)."""
    n, t, _ = foot.shape
    rel = foot[..., 1] - low[:, None]
    offsets = np.zeros_like(foot)
    speed = np.zeros((n, t))
    speed[:, 1:] = np.linalg.norm(np.diff(foot[..., [0, 2]], axis=1), axis=-1)
    speed[:, 0] = speed[:, 1] if t > 1 else 0.0
    for i, s, e in contact_segments(rel < height, min_frames):
        anchor = foot[i, s + int(np.argmin(speed[i, s:e])), [0, 2]]
        k = np.arange(e - s)
        # 1 in the middle of the run, falling linearly to 1 / (blend + 1) at its first and last frame
        w = np.minimum(1.0, np.minimum(k + 1, e - s - k) / (blend + 1.0))
        offsets[i, s:e][:, [0, 2]] = w[:, None] * (anchor - foot[i, s:e][:, [0, 2]])
    return offsets


def _subtree(j: int, parents: Sequence[int]) -> list[int]:
    out = [j]
    for k in range(len(parents)):
        p = k
        while p >= 0 and p != j:
            p = parents[p]
        if p == j and k != j:
            out.append(k)
    return out


def _norm(v: np.ndarray) -> np.ndarray:
    return np.sqrt(np.einsum("...i,...i->...", v, v))


def foot_lock(
    positions: Any,
    skeleton: Union[Skeleton, str],
    *,
    feet: Optional[Sequence[str]] = None,
    height: float = CONTACT_HEIGHT,
    min_frames: int = 3,
    blend: int = 3,
) -> np.ndarray:
    """The motions with their feet locked in contact (see the module docstring).

    Args:
        positions: (N, T, J, 3) joint positions, metres, Y up.
        skeleton: their skeleton (or its name); every foot joint needs three ancestors
            (ankle, knee, hip).
        feet: the joints that touch the floor (default: by name, as the plausibility measures).
        height: contact height above the motion's lowest foot height (m).
        min_frames: shortest contact run that is locked.
        blend: frames over which a lock fades in and out.

    Returns:
        (N, T, J, 3) float64 positions; the input is not changed.

    Raises:
        ValueError: bad positions, a foot joint without a two-bone leg above it, or bad options.
    """
    skel = get_skeleton(skeleton)
    x = np.array(positions.detach().cpu().numpy() if hasattr(positions, "detach") else positions, dtype=np.float64)
    if x.ndim != 4 or x.shape[-1] != 3 or x.shape[2] != skel.num_joints:
        raise ValueError(f"positions: expected (N, T, {skel.num_joints}, 3), got {tuple(x.shape)}")
    if not np.isfinite(x).all():
        raise ValueError("positions: contains NaN or inf")
    if not (isinstance(min_frames, int) and min_frames >= 1):
        raise ValueError(f"min_frames: expected an int >= 1, got {min_frames!r}")
    if not (isinstance(blend, int) and blend >= 0):
        raise ValueError(f"blend: expected an int >= 0, got {blend!r}")
    if not height > 0:
        raise ValueError(f"height: expected a positive number of metres, got {height!r}")
    parents = list(skel.parents)
    toes = foot_joints(skel, feet)
    low = x[:, :, list(toes), 1].min(axis=(1, 2))
    for toe in toes:
        ankle = parents[toe]
        knee = parents[ankle] if ankle >= 0 else -1
        hip = parents[knee] if knee >= 0 else -1
        if hip < 0:
            raise ValueError(
                f"feet: {skel.joint_names[toe]!r} has no ankle, knee and hip above it; the foot lock bends "
                "a two-bone leg"
            )
        offset = _lock_offsets(x[:, :, toe], low, height, min_frames, blend)
        moved = offset[..., [0, 2]].any(axis=-1)  # (N, T) frames this foot is corrected in
        if not moved.any():
            continue
        h, k, a = x[:, :, hip], x[:, :, knee], x[:, :, ankle]
        thigh, shin = _norm(k - h), _norm(a - k)
        target = a + offset
        v = target - h
        d = np.maximum(_norm(v), 1e-9)
        reach = np.clip(d, np.abs(thigh - shin) + 1e-6, thigh + shin - 1e-6)
        target = h + v * (reach / d)[..., None]  # an ankle out of reach goes onto the reach sphere
        u = v / d[..., None]
        pole = (k - h) - np.einsum("...i,...i->...", k - h, u)[..., None] * u
        pole_len = _norm(pole)
        bent = pole_len > 1e-9  # a straight leg keeps its knee on the line hip-ankle
        w = np.where(bent[..., None], pole / np.maximum(pole_len, 1e-12)[..., None], 0.0)
        along = (thigh**2 - shin**2 + reach**2) / (2 * reach)
        side = np.sqrt(np.maximum(thigh**2 - along**2, 0.0))
        new_knee = h + along[..., None] * u + side[..., None] * w
        shift = np.where(moved[..., None], target - a, 0.0)
        x[:, :, knee] = np.where(moved[..., None], new_knee, k)
        for j in _subtree(ankle, parents):
            x[:, :, j] += shift
    return x
