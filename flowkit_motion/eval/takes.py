"""Measures of long takes: seams, kept constraints, height drift, windows cut for FID.

All take positions (n, T, J, 3) in metres at ``fps``; Y is up.

- :func:`jerk` and :func:`foot_skating`: per-frame magnitudes (third difference of the
  joints; horizontal speed of a foot joint while it is near the floor);
- :func:`seam_ratios`: their means within ``radius`` seconds of the given frames
  (transitions, window seams) over their means elsewhere (1 = no visible seam);
- :func:`constraint_error`: distance of kept frames / joints to the given ones;
- :func:`height_drift`: the change of root height and floor from the take's first to its
  last ``span`` seconds;
- :func:`cut_windows`: non-overlapping ``window``-frame windows cut from takes, each moved
  to the training windows' frame (first root at the origin), for FID and accuracy against
  single-window samples.

Example:
    >>> import numpy as np
    >>> x = np.zeros((1, 100, 2, 3)); x[0, :, :, 0] = np.arange(100)[:, None] * 0.01  # uniform glide
    >>> float(jerk(x, fps=20).max()) < 1e-9
    True
    >>> x[0, 50:, :, 0] += 0.2                                                           # a jump at 50
    >>> r = seam_ratios(x, [50], fps=20, feet=[0])
    >>> r["jerk"] > 10
    True
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

CONTACT_M = 0.05  # a foot joint within 5 cm of the take's floor counts as on the floor


def jerk(x: np.ndarray, fps: float) -> np.ndarray:
    """(n, T) mean over joints of |d^3 x / dt^3| (m/s^3), at the frame each difference ends on (0 for the first 3)."""
    x = np.asarray(x, dtype=np.float64)
    d3 = np.diff(x, n=3, axis=1) * fps**3
    out = np.zeros(x.shape[:2])
    out[:, 3:] = np.linalg.norm(d3, axis=-1).mean(-1)
    return out


def foot_skating(x: np.ndarray, feet: Sequence[int], fps: float) -> np.ndarray:
    """(n, T) mean over feet joints of the horizontal speed (m/s) where the joint is on the floor.

    The floor is each take's 10th percentile of its lowest foot joint; a joint off the floor
    (more than :data:`CONTACT_M` above it) contributes 0.
    """
    x = np.asarray(x, dtype=np.float64)
    f = x[:, :, list(feet)]
    floor = np.percentile(f[..., 1].min(axis=2), 10, axis=1)[:, None, None]
    v = np.zeros(f.shape[:3])
    v[:, 1:] = np.linalg.norm(np.diff(f[..., [0, 2]], axis=1), axis=-1) * fps
    return (v * (f[..., 1] - floor < CONTACT_M)).mean(-1)


def near(frames: Sequence[int], length: int, radius: int) -> np.ndarray:
    """(length,) True within ``radius`` frames of any of ``frames``."""
    mask = np.zeros(length, dtype=bool)
    for f in frames:
        mask[max(0, int(f) - radius) : int(f) + radius + 1] = True
    return mask


def seam_ratios(
    x: np.ndarray, frames: Sequence[int], fps: float, feet: Sequence[int], radius_s: float = 0.5
) -> dict[str, float]:
    """Jerk and foot skating within ``radius_s`` of ``frames`` over their values elsewhere.

    Returns:
        ``{"jerk", "skating"}`` ratios, and ``"jerk_near"``, ``"jerk_inside"``,
        ``"skating_near"``, ``"skating_inside"`` (the means; the first 3 frames left out).
    """
    x = np.asarray(x)
    T = x.shape[1]
    m = near(frames, T, int(round(radius_s * fps)))
    m[:3] = False
    inside = ~near(frames, T, int(round(radius_s * fps)))
    inside[:3] = False
    out = {}
    for name, v in (("jerk", jerk(x, fps)), ("skating", foot_skating(x, feet, fps))):
        a, b = float(v[:, m].mean()), float(v[:, inside].mean())
        out[f"{name}_near"], out[f"{name}_inside"] = a, b
        out[name] = a / b if b > 0 else float("inf")
    return out


def constraint_error(x: np.ndarray, given: np.ndarray, mask: np.ndarray) -> dict[str, float]:
    """Distance (m) of the masked joints to the given ones: ``{"mean", "max"}``.

    Args:
        x, given: (n, T, J, 3) or (T, J, 3) positions.
        mask: bool, broadcastable to (n, T, J) (True: kept).
    """
    d = np.linalg.norm(np.asarray(x, dtype=np.float64) - np.asarray(given, dtype=np.float64), axis=-1)
    sel = d[np.broadcast_to(mask, d.shape)]
    if sel.size == 0:
        raise ValueError("mask keeps nothing: no constraint to measure")
    return {"mean": float(sel.mean()), "max": float(sel.max())}


def height_drift(
    x: np.ndarray, feet: Sequence[int], fps: float, span_s: float = 5.0, root: int = 0
) -> dict[str, float]:
    """Mean |change| over takes of the root height and the floor, first ``span_s`` vs last ``span_s`` (m)."""
    x = np.asarray(x, dtype=np.float64)
    k = max(1, int(round(span_s * fps)))
    first, last = x[:, :k], x[:, -k:]

    def floor(y: np.ndarray) -> np.ndarray:
        return np.percentile(y[:, :, list(feet), 1].min(axis=2), 10, axis=1)

    return {
        "root": float(np.abs(last[:, :, root, 1].mean(1) - first[:, :, root, 1].mean(1)).mean()),
        "floor": float(np.abs(floor(last) - floor(first)).mean()),
    }


def cut_windows(x: np.ndarray, window: int, root: int = 0) -> np.ndarray:
    """Non-overlapping ``window``-frame windows of takes (n, T, J, 3), first root at the origin."""
    x = np.asarray(x, dtype=np.float32)
    starts = range(0, x.shape[1] - window + 1, window)
    w = np.stack([x[:, s : s + window] for s in starts], axis=1).reshape(-1, window, *x.shape[2:])
    return w - w[:, :1, root : root + 1]


def step_sizes(x: np.ndarray) -> np.ndarray:
    """(n, T - 1) mean over joints of the frame-to-frame displacement (m)."""
    return np.linalg.norm(np.diff(np.asarray(x, dtype=np.float64), axis=1), axis=-1).mean(-1)


__all__ = [
    "CONTACT_M",
    "constraint_error",
    "cut_windows",
    "foot_skating",
    "height_drift",
    "jerk",
    "near",
    "seam_ratios",
    "step_sizes",
]
