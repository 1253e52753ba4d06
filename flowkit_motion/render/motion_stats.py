"""Plausibility figures the viewer prints under each motion and each group.

Every motion gets its foot skating, jerk, root jerk and bone-length figures
(:func:`flowkit_motion.eval.measure_plausibility`); every group their mean over its motions
with the 95% interval. Motions of different lengths are measured length by length. None of
these depends on where the floor is (a page may mix windows that start at the origin with
whole clips in their own coordinates), and the standing-foot figure, which means something
only for actions performed in place, is left to ``flowkit-motion evaluate``.

Example:
    >>> import numpy as np
    >>> from flowkit_motion.data import get_skeleton
    >>> x = np.zeros((2, 30, 21, 3)); x[..., 1] = np.linspace(-0.9, 0.6, 21)  # two rigid, still figures
    >>> per, summary = group_stats(list(x), get_skeleton("bandai-namco-2"), fps=20.0)
    >>> per[0]["jerk"], summary["jerk"]["mean"], summary["jerk"]["n"]
    (0.0, 0.0, 2)
"""

from __future__ import annotations

from typing import Any, Optional, Sequence

import numpy as np

from flowkit_motion.data.skeletons import Skeleton
from flowkit_motion.eval.plausibility import estimate, foot_joints, measure_plausibility

__all__ = ["STATS", "group_stats"]

# the figures the page shows, in its order
STATS = ("skating", "jerk", "root_jerk", "bone_std", "bone_deviation")


def group_stats(
    motions: Sequence[np.ndarray],
    skeleton: Skeleton,
    fps: float,
    feet: Optional[Sequence[str]] = None,
) -> tuple[list[Optional[dict[str, Optional[float]]]], Optional[dict[str, Any]]]:
    """Per-motion figures and the group's means.

    Args:
        motions: (T_i, J, 3) arrays, metres, Y up.
        skeleton: their skeleton; fps: their frame rate.
        feet: joints touching the floor (default: by name).

    Returns:
        (one dict of :data:`STATS` -> value (None: the motion has none) per motion, or
        None for a motion under 4 frames; the group's {metric: {"mean", "interval", "n"}}),
        or ([None, ...], None) when the skeleton's feet cannot be found by name or rest pose.
    """
    try:
        foot_joints(skeleton, feet)
    except ValueError:
        return [None] * len(motions), None
    per: list[Optional[dict[str, Optional[float]]]] = [None] * len(motions)
    by_length: dict[int, list[int]] = {}
    for i, m in enumerate(motions):
        if len(m) >= 4:
            by_length.setdefault(len(m), []).append(i)
    for rows in by_length.values():
        p = measure_plausibility(np.stack([motions[i] for i in rows]), skeleton, fps, feet=feet)
        for k, i in enumerate(rows):
            per[i] = {m: v for m, v in p.motion(k).items() if m in STATS}
    measured = [d for d in per if d is not None]
    if not measured:
        return per, None
    return per, {m: estimate([np.nan if d[m] is None else d[m] for d in measured]) for m in STATS}
