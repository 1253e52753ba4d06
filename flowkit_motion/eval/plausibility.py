"""Physical plausibility of motions: foot skating, standing-foot movement, floor contact,
acceleration and jerk, bone-length constancy (definitions: docs/metrics.md, "Plausibility").

Everything is computed from joint positions (N, T, J, 3) in metres, Y up, at ``fps``
frames per second, vectorised over motions and frames. A measure that needs frames
t-k .. t (a velocity: k = 1, an acceleration: 2, a jerk: 3) belongs to frame t; an optional
``frames`` mask keeps only the frames it marks, so the same functions measure a part of a
motion (e.g. the frames around a transition of a long take).

Per motion (:class:`Plausibility`, one (N,) array per measure):

- ``skating``: GMD's foot-skating ratio. A toe is in contact at frame t when its height is
  within 5 cm of the motion's lowest toe height at t and t-1; it skates when, in contact,
  its horizontal speed |dx, dz| * fps and that speed's centred 5-frame average (zeros past
  either end, as GMD's ``uniform_filter1d(mode="constant")``) both exceed 0.5 m/s. The
  share of frames (t = 1 .. T-1) in which a toe skates.
- ``skate_speed``: mean horizontal speed (m/s) of the skating toe-frames (NaN: none).
- ``contact_moving``: share of toe-contact toe-frames whose toe moves more than
  0.05 m/s / fps horizontally (2.5 mm per frame at 20 fps). Reported for standing actions.
- ``penetration`` / ``floating``: mean over frames of the depth below / height above the
  floor of the lowest foot joint (cm). The floor is a height in the motions' coordinates:
  :func:`floor_height` of real motions of the same convention.
- ``acceleration`` / ``jerk``: mean over joints and frames of |2nd / 3rd finite
  difference| * fps^2 / fps^3 (m/s^2, m/s^3); ``root_acceleration`` / ``root_jerk``: the
  same of the root joint's horizontal (x, z) components only.
- ``bone_std`` / ``bone_std_max``: each bone's length's standard deviation over frames
  (mm, population std), mean over bones / worst bone.
- ``bone_deviation``: mean over frames and bones of |length - rest length| / rest length (%),
  the rest lengths from the skeleton's rest offsets (NaN without them).

Per set (:meth:`Plausibility.summary`): each action's mean over its motions with the 95%
interval 1.96 * std / sqrt(n), and over all actions the mean of the per-action means (every
action weighs the same, so sets with different label histograms compare), with the
interval of that mean; ``contact_moving`` over all actions averages the standing ones only.

Example:
    >>> import numpy as np
    >>> from flowkit_motion.data import get_skeleton
    >>> skel = get_skeleton("smpl-24")
    >>> still = np.zeros((2, 30, 24, 3)); still[..., 1] = np.arange(24) / 24  # a rigid pose
    >>> glide = still + np.arange(30)[None, :, None, None] * np.array([0.05, 0.0, 0.0])  # 1 m/s along x
    >>> p = measure_plausibility(glide, skel, fps=20.0)
    >>> [round(float(v), 6) for v in (p.jerk.max(), p.bone_std.max(), p.skating[0], p.skate_speed[0])]
    [0.0, 0.0, 1.0, 1.0]
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Optional, Sequence, Union

import numpy as np
from scipy.ndimage import uniform_filter1d

from flowkit_motion.data.skeletons import Skeleton, foot_joints, get_skeleton

__all__ = [
    "METRICS",
    "Plausibility",
    "estimate",
    "floor_height",
    "foot_joints",
    "measure_plausibility",
    "standing_actions",
]

# GMD's thresholds (Karunratanakul et al. 2023, calculate_skating_ratio)
CONTACT_HEIGHT = 0.05  # m above the motion's lowest toe height
SKATE_SPEED = 0.5  # m/s, the toe's speed and its 5-frame average
SKATE_WINDOW = 5  # frames
STANDING_SPEED = 0.05  # m/s: 2.5 mm per frame at 20 fps
STANDING_ROOT_SPEED = 0.1  # m/s: an action whose clips' root travels slower (median) stands

# name -> (title, unit, direction): the order every table and the viewer use;
# "↓": lower is better, "→": closer to the Real row is better
METRICS: dict[str, tuple[str, str, str]] = {
    "skating": ("Skating", "share", "↓"),
    "skate_speed": ("Skate speed", "m/s", "↓"),
    "contact_moving": ("Standing foot moving", "share", "↓"),
    "penetration": ("Penetration", "cm", "↓"),
    "floating": ("Floating", "cm", "→"),
    "acceleration": ("Acceleration", "m/s²", "→"),
    "jerk": ("Jerk", "m/s³", "→"),
    "root_acceleration": ("Root accel. xz", "m/s²", "→"),
    "root_jerk": ("Root jerk xz", "m/s³", "→"),
    "bone_std": ("Bone std", "mm", "↓"),
    "bone_std_max": ("Worst bone std", "mm", "↓"),
    "bone_deviation": ("Bone dev.", "%", "↓"),
}


def floor_height(positions: np.ndarray, skeleton: Skeleton, feet: Optional[Sequence[str]] = None) -> float:
    """The floor of real motions: the median over motions of their lowest foot joint's
    lowest height (m). Real feet touch the floor in every motion, so this is the height of
    a foot joint standing on it, in the motions' own coordinates (windows whose first-frame
    root is the origin put it about 0.87 m below the origin on Bandai-Namco-2).

    Args:
        positions: (N, T, J, 3) real motions, metres, Y up.
        skeleton: their skeleton; feet: as in :func:`foot_joints`.
    Returns:
        the floor height.

    Example:
        >>> x = np.zeros((3, 4, 24, 3)); x[:, :, :, 1] = [[[0.1]], [[0.2]], [[0.4]]]
        >>> round(floor_height(x, get_skeleton("smpl-24")), 6)
        0.2
    """
    x = _positions(positions, skeleton)
    lowest = x[:, :, list(foot_joints(skeleton, feet)), 1].min(axis=(1, 2))
    return float(np.median(lowest))


def standing_actions(clips: Any, max_speed: float = STANDING_ROOT_SPEED) -> list[str]:
    """Actions of a dataset performed in place, measured on its clips: those whose clips'
    root travels, first to last frame, horizontally slower than ``max_speed`` (median over
    the action's clips). Bandai-Namco-2: the wave and raise-up actions (0.002-0.005 m/s;
    the walks and the run 0.8-2.7 m/s).

    Args:
        clips: a :class:`flowkit_motion.data.MotionClips` (labelled).
        max_speed: m/s.
    Returns:
        action names, in label order.

    Example:
        >>> standing_actions(load_dataset("bandai-namco-2", split="train"))  # doctest: +SKIP
        ['wave-both-hands', 'wave-left-hand', 'wave-right-hand', 'raise-up-both-hands', ...]
    """
    r = clips.skeleton.root
    speed = np.array(
        [
            float(np.hypot(*(p[-1, r, [0, 2]] - p[0, r, [0, 2]]))) * clips.fps / max(len(p) - 1, 1)
            for p in clips.positions
        ]
    )
    labels = np.asarray(clips.labels)
    return [
        name
        for c, name in enumerate(clips.label_names)
        if (labels == c).any() and float(np.median(speed[labels == c])) < max_speed
    ]


@dataclass
class Plausibility:
    """Per-motion plausibility measures (each an (N,) float64 array, units in :data:`METRICS`)
    and what they were measured with. NaN marks a measure a motion does not have (no
    skating frame for ``skate_speed``, no contact frame for ``contact_moving``, no frame
    left by the mask, no rest skeleton for ``bone_deviation``)."""

    skating: np.ndarray
    skate_speed: np.ndarray
    contact_moving: np.ndarray
    penetration: np.ndarray
    floating: np.ndarray
    acceleration: np.ndarray
    jerk: np.ndarray
    root_acceleration: np.ndarray
    root_jerk: np.ndarray
    bone_std: np.ndarray
    bone_std_max: np.ndarray
    bone_deviation: np.ndarray
    labels: Optional[np.ndarray] = None
    label_names: list[str] = field(default_factory=list)
    standing: list[str] = field(default_factory=list)
    floor: float = 0.0
    feet: list[str] = field(default_factory=list)
    fps: float = 20.0

    def __len__(self) -> int:
        return int(self.jerk.shape[0])

    def motion(self, i: int) -> dict[str, Optional[float]]:
        """Motion i's measures as plain floats (None for NaN)."""
        return {m: _finite_or_none(getattr(self, m)[i]) for m in METRICS}

    def summary(self) -> dict[str, Any]:
        """The set's measures per action and over all actions, with 95% intervals.

        Returns:
            {"metrics": [...], "all": {metric: {"mean", "interval", "n"}}, "actions":
            {action: {metric: {...}}} (labelled sets), "standing": [...], "floor", "feet",
            "fps"}. ``mean`` and ``interval`` are None where no motion has the measure.
            Over all actions: the mean of the per-action means, interval
            1.96 * sqrt(sum_a s_a^2 / n_a) / A; ``contact_moving`` over the standing actions
            only (None when none is known or the set is unlabelled). Unlabelled sets: plain
            means over motions.
        """
        groups: dict[str, np.ndarray] = {}
        labelled = self.labels is not None and len(self.labels) and bool((np.asarray(self.labels) >= 0).all())
        if labelled:
            for c, name in enumerate(self.label_names):
                rows = np.flatnonzero(np.asarray(self.labels) == c)
                if rows.size:
                    groups[name] = rows
        actions = {a: {m: estimate(getattr(self, m)[rows]) for m in METRICS} for a, rows in groups.items()}
        overall: dict[str, dict[str, Any]] = {}
        for m in METRICS:
            if m == "contact_moving":
                # which motions stand is known only from their actions
                overall[m] = _macro([actions[a][m] for a in actions if a in self.standing])
            else:
                overall[m] = _macro([actions[a][m] for a in actions]) if labelled else estimate(getattr(self, m))
        return {
            "metrics": list(METRICS),
            "all": overall,
            "actions": actions,
            "standing": list(self.standing),
            "floor": self.floor,
            "feet": list(self.feet),
            "fps": self.fps,
        }


def _finite_or_none(v: float) -> Optional[float]:
    v = float(v)
    return v if math.isfinite(v) else None


def estimate(values: Any) -> dict[str, Any]:
    """Mean of the finite values with the 95% interval 1.96 * std / sqrt(n) (ddof 1).

    Example:
        >>> e = estimate([1.0, 3.0, float("nan")])
        >>> e["mean"], e["n"], round(e["interval"], 4)
        (2.0, 2, 1.96)
    """
    v = np.asarray(values, dtype=np.float64)
    v = v[np.isfinite(v)]
    n = int(v.size)
    if n == 0:
        return {"mean": None, "interval": None, "n": 0, "std": None}
    std = float(v.std(ddof=1)) if n > 1 else 0.0
    return {"mean": float(v.mean()), "interval": 1.96 * std / math.sqrt(n), "n": n, "std": std}


def _macro(estimates: list[dict[str, Any]]) -> dict[str, Any]:
    """Mean of per-group means, each group weighing the same, and the interval of that mean."""
    have = [e for e in estimates if e["n"]]
    if not have:
        return {"mean": None, "interval": None, "n": 0, "std": None}
    a = len(have)
    mean = sum(e["mean"] for e in have) / a
    se2 = sum(e["std"] ** 2 / e["n"] for e in have) / a**2
    return {"mean": mean, "interval": 1.96 * math.sqrt(se2), "n": sum(e["n"] for e in have), "std": None}


def _positions(positions: Any, skeleton: Skeleton) -> np.ndarray:
    if hasattr(positions, "detach"):  # a torch tensor, without importing torch
        positions = positions.detach().cpu().numpy()
    x = np.asarray(positions, dtype=np.float64)
    if x.ndim != 4 or x.shape[-1] != 3:
        raise ValueError(f"positions: expected (N, T, J, 3), got {tuple(x.shape)}")
    if x.shape[2] != skeleton.num_joints:
        raise ValueError(f"positions: {x.shape[2]} joints, skeleton {skeleton.name!r} has {skeleton.num_joints}")
    if not np.isfinite(x).all():
        raise ValueError("positions: contains NaN or inf")
    return x


def _frame_mask(frames: Any, n: int, t: int) -> np.ndarray:
    if frames is None:
        return np.ones((n, t), dtype=bool)
    m = np.asarray(frames)
    if m.dtype != bool:
        raise ValueError(f"frames: expected a boolean mask of shape ({t},) or ({n}, {t}), got dtype {m.dtype}")
    try:
        return np.broadcast_to(m, (n, t))
    except ValueError:
        raise ValueError(f"frames: expected shape ({t},) or ({n}, {t}), got {m.shape}") from None


def _norm(v: np.ndarray) -> np.ndarray:
    """Euclidean norm over the last axis (einsum: a third of np.linalg.norm's time on (..., 3))."""
    return np.sqrt(np.einsum("...i,...i->...", v, v))


def _masked_mean(values: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Mean over axis 1 of (N, K) values where mask (N, K) holds; NaN where it holds nowhere."""
    count = mask.sum(axis=1)
    total = np.where(mask, values, 0.0).sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(count > 0, total / np.maximum(count, 1), np.nan)


def _ratio(hits: np.ndarray, base: np.ndarray) -> np.ndarray:
    """sum(hits) / sum(base) over every axis but the first (NaN where base is empty)."""
    axes = tuple(range(1, base.ndim))
    num, den = hits.sum(axis=axes), base.sum(axis=axes)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(den > 0, num / np.maximum(den, 1), np.nan)


def measure_plausibility(
    positions: Any,
    skeleton: Union[Skeleton, str],
    fps: float,
    labels: Optional[Sequence[int]] = None,
    label_names: Optional[Sequence[str]] = None,
    *,
    feet: Optional[Sequence[str]] = None,
    floor: Optional[float] = None,
    standing: Optional[Sequence[str]] = None,
    frames: Optional[np.ndarray] = None,
) -> Plausibility:
    """Plausibility measures of every motion (definitions in the module docstring).

    Args:
        positions: (N, T, J, 3) joint positions, metres, Y up (numpy or torch); T >= 4.
        skeleton: their skeleton (or its name).
        fps: frame rate.
        labels: optional (N,) action indices into ``label_names`` (for per-action summaries).
        label_names: action names.
        feet: joint names that touch the floor (default :func:`foot_joints` by name).
        floor: floor height in the motions' coordinates (default: :func:`floor_height` of
            these very motions, right for real data; pass the real data's floor when
            measuring generated motions).
        standing: the action names performed in place (:func:`standing_actions`); the set
            summary of ``contact_moving`` averages these.
        frames: optional boolean mask (T,) or (N, T): only the frames it marks count (a
            measure over frames t-k .. t belongs to frame t).

    Returns:
        a :class:`Plausibility`.

    Example:
        >>> from flowkit_motion.data import get_skeleton
        >>> x = np.zeros((1, 10, 24, 3)); x[..., 1] = np.linspace(0.0, 1.0, 24)
        >>> floor = floor_height(x, get_skeleton("smpl-24"))  # its lowest foot joint on the floor
        >>> p = measure_plausibility(x - [0.0, 0.02, 0.0], "smpl-24", fps=20.0, floor=floor)  # 2 cm lower
        >>> round(float(p.penetration[0]), 6), float(p.floating[0])
        (2.0, 0.0)
    """
    skel = get_skeleton(skeleton)
    x = _positions(positions, skel)
    fps = float(fps)
    if not (math.isfinite(fps) and fps > 0):
        raise ValueError(f"fps: expected a positive number, got {fps!r}")
    n, t = x.shape[:2]
    if t < 4:
        raise ValueError(f"positions: {t} frames; the jerk needs at least 4")
    names = [str(v) for v in (label_names or [])]
    lab = None
    if labels is not None:
        lab = np.asarray(labels, dtype=np.int64)
        if lab.shape != (n,):
            raise ValueError(f"labels: expected shape ({n},), got {lab.shape}")
        if lab.size and lab.max() >= len(names) and (lab >= 0).any():
            raise ValueError(f"labels: values up to {lab.max()} but {len(names)} label_names")
    stand = [str(s) for s in (standing or [])]
    unknown = [s for s in stand if names and s not in names]
    if unknown:
        raise ValueError(f"standing: {unknown} are not action names (actions: {names})")
    mask = _frame_mask(frames, n, t)
    foot = list(foot_joints(skel, feet))
    floor = floor_height(x, skel, [skel.joint_names[j] for j in foot]) if floor is None else float(floor)

    # toes: contact, horizontal speed (transition t-1 -> t belongs to frame t)
    toes = x[:, :, foot]  # (N, T, F, 3)
    height = toes[..., 1] - toes[..., 1].min(axis=(1, 2), keepdims=True)
    step = _norm(np.diff(toes[..., [0, 2]], axis=1))  # (N, T-1, F) metres per frame
    speed = step * fps
    speed_avg = uniform_filter1d(speed, size=SKATE_WINDOW, axis=1, mode="constant", origin=0)
    contact = (height[:, :-1] < CONTACT_HEIGHT) & (height[:, 1:] < CONTACT_HEIGHT)
    m1 = mask[:, 1:, None]
    skate = contact & (speed > SKATE_SPEED) & (speed_avg > SKATE_SPEED)
    skating = _masked_mean(skate.any(axis=-1).astype(np.float64), mask[:, 1:])
    skate_speed = _ratio(np.where(skate & m1, speed, 0.0), skate & m1)
    contact_moving = _ratio(contact & m1 & (step > STANDING_SPEED / fps), contact & m1)

    # floor: the lowest foot joint of each frame
    lowest = x[:, :, foot, 1].min(axis=-1)
    penetration = _masked_mean(np.maximum(floor - lowest, 0.0), mask) * 100.0
    floating = _masked_mean(np.maximum(lowest - floor, 0.0), mask) * 100.0

    # smoothness
    d2 = np.diff(x, 2, axis=1)
    d3 = np.diff(d2, 1, axis=1)
    r = skel.root
    acceleration = _masked_mean(_norm(d2).mean(axis=-1) * fps**2, mask[:, 2:])
    jerk = _masked_mean(_norm(d3).mean(axis=-1) * fps**3, mask[:, 3:])
    root_acceleration = _masked_mean(_norm(d2[:, :, r, [0, 2]]) * fps**2, mask[:, 2:])
    root_jerk = _masked_mean(_norm(d3[:, :, r, [0, 2]]) * fps**3, mask[:, 3:])

    # bones
    child = np.array([j for j, p in enumerate(skel.parents) if p >= 0])
    parent = np.array([skel.parents[j] for j in child])
    if child.size:
        length = _norm(x[:, :, child] - x[:, :, parent])  # (N, T, B)
        w = mask[:, :, None].astype(np.float64)
        count = w.sum(axis=1)  # (N, 1)
        with np.errstate(invalid="ignore", divide="ignore"):
            mean_len = (length * w).sum(axis=1) / count
            std = np.sqrt((((length - mean_len[:, None]) ** 2) * w).sum(axis=1) / count) * 1000.0  # (N, B) mm
        bone_std, bone_std_max = std.mean(axis=1), std.max(axis=1)
        if skel.rest_offsets is not None:
            rest = _norm(np.asarray(skel.rest_offsets, dtype=np.float64)[child])
            keep = rest > 1e-3  # zero-length offsets (a joint on its parent) have no relative deviation
            dev = np.abs(length[..., keep] - rest[keep]) / rest[keep] * 100.0
            bone_deviation = _masked_mean(dev.mean(axis=-1), mask) if keep.any() else np.full(n, np.nan)
        else:
            bone_deviation = np.full(n, np.nan)
    else:
        bone_std = bone_std_max = bone_deviation = np.full(n, np.nan)

    return Plausibility(
        skating=skating,
        skate_speed=skate_speed,
        contact_moving=contact_moving,
        penetration=penetration,
        floating=floating,
        acceleration=acceleration,
        jerk=jerk,
        root_acceleration=root_acceleration,
        root_jerk=root_jerk,
        bone_std=bone_std,
        bone_std_max=bone_std_max,
        bone_deviation=bone_deviation,
        labels=lab,
        label_names=names,
        standing=stand,
        floor=floor,
        feet=[skel.joint_names[j] for j in foot],
        fps=fps,
    )
