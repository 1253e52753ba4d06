"""Measures of long takes: seams, kept constraints, height drift, windows cut for FID.

All take positions (n, T, J, 3) in metres at ``fps``; Y is up.

- :func:`seam_ratios`: jerk and foot skating (:mod:`flowkit_motion.eval.plausibility`)
  within ``radius`` seconds of the given frames (transitions, window seams) over their
  values elsewhere (1 = no visible seam);
- :func:`constraint_error`: distance of kept frames / joints to the given ones;
- :func:`height_drift`: the change of root height and floor from the take's first to its
  last ``span`` seconds;
- :func:`cut_windows`: non-overlapping ``window``-frame windows cut from takes, each moved
  to the training windows' frame (first root at the origin), for FID and accuracy against
  single-window samples.

Example:
    >>> import numpy as np
    >>> x = np.zeros((1, 100, 24, 3)); x[..., 1] = np.linspace(0.0, 1.0, 24)      # a rigid pose
    >>> x[0, :, :, 0] += np.sin(np.arange(100) / 5)[:, None]                        # swaying
    >>> x[0, 50:, :, 0] += 0.2                                                        # a jump at 50
    >>> seam_ratios(x, [50], "smpl-24", fps=20)["jerk"] > 3
    True
"""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np

from flowkit_motion.eval.plausibility import measure_plausibility


def near(frames: Sequence[int], length: int, radius: int) -> np.ndarray:
    """(length,) True within ``radius`` frames of any of ``frames``."""
    mask = np.zeros(length, dtype=bool)
    for f in frames:
        mask[max(0, int(f) - radius) : int(f) + radius + 1] = True
    return mask


def seam_ratios(
    x: np.ndarray, frames: Sequence[int], skeleton: Any, fps: float, radius_s: float = 0.5
) -> dict[str, float]:
    """Jerk and foot skating within ``radius_s`` of ``frames`` over their values elsewhere.

    Both from :func:`flowkit_motion.eval.plausibility.measure_plausibility` on the frames
    near the seams and on the others (the first 3 frames of a take are in neither).

    Returns:
        ``{"jerk", "skating"}`` ratios (near / inside; 1 = no visible seam) and the means
        ``"jerk_near"``, ``"jerk_inside"`` (m/s^3), ``"skating_near"``, ``"skating_inside"``
        (share of toe-frames skating).
    """
    x = np.asarray(x)
    T = x.shape[1]
    seam = near(frames, T, int(round(radius_s * fps)))
    inside = ~seam
    seam[:3] = inside[:3] = False
    at, away = (measure_plausibility(x, skeleton, fps, frames=m) for m in (seam, inside))
    out = {}
    for name in ("jerk", "skating"):
        a, b = float(np.nanmean(getattr(at, name))), float(np.nanmean(getattr(away, name)))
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
    "constraint_error",
    "cut_windows",
    "height_drift",
    "near",
    "seam_ratios",
    "step_sizes",
]
