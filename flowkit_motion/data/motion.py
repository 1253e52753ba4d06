"""One motion clip as a BVH file holds it (:class:`Motion`), and the decoding of its channel table.

Semantics (documented in docs/motion-data.md):
- Position channels REPLACE the OFFSET translation on the axes they name, on any joint
  (Bandai-Namco puts 6 channels on every joint; their position values equal the OFFSET
  except on the root, where they carry the root motion).
- ``Zrotation Xrotation Yrotation`` means ``R_local = Rz @ Rx @ Ry`` (degrees); any order
  and any subset of rotation channels is accepted.
- End Sites are NOT joints by default (``include_end_sites=True`` appends them as joints
  named ``<parent>_end``); their offsets are kept in ``Motion.end_sites``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import List, Optional, Tuple

import numpy as np

from flowkit_motion.data.rotations import euler_to_matrix
from flowkit_motion.data.skeletons import Skeleton

__all__ = ["Motion", "CHANNELS", "FPS_RANGE", "channel_rotations", "channel_translations", "check_fps"]

# frame rates a motion may have: beyond them a file is broken or hostile (fps = 1e-300
# made render compute a 1e300-second frame time and overflow)
FPS_RANGE = (0.1, 10_000.0)


def check_fps(fps: object, what: str = "fps") -> float:
    """``fps`` as a float within :data:`FPS_RANGE`.

    Raises:
        ValueError: not a number, or outside the range (the message names ``what``).

    Example:
        >>> check_fps(20)
        20.0
    """
    try:
        f = float(fps)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise ValueError(f"{what}: expected a number, got {fps!r}") from None
    lo, hi = FPS_RANGE
    if not (np.isfinite(f) and lo <= f <= hi):
        raise ValueError(f"{what}: expected a frame rate in [{lo:g}, {hi:g}] frames per second, got {fps!r}")
    return f


# channel name (lower case) -> ("pos", axis index) or ("rot", axis letter)
CHANNELS = {
    "xposition": ("pos", 0),
    "yposition": ("pos", 1),
    "zposition": ("pos", 2),
    "xrotation": ("rot", "X"),
    "yrotation": ("rot", "Y"),
    "zrotation": ("rot", "Z"),
}


@dataclass
class Motion:
    """One motion clip.

    Attributes:
        positions: (T, J, 3) float64 world joint positions (metres with the default scale).
        fps: frames per second (1 / Frame Time).
        joint_names: J names. parents: (J,) int64 parent index, -1 for a root.
        offsets: (J, 3) rest offsets (scaled) from the HIERARCHY.
        rotations: (T, J, 3, 3) local rotation matrices, or None: a parsed file keeps only
            the raw table (a third of the memory); :meth:`local_rotations` rebuilds them.
        channels: per joint, the tuple of channel names as written in the file.
        channel_values: (T, C) raw values of the MOTION section (file units, degrees).
        end_sites: (parent joint index, (3,) scaled offset) for each End Site.
        source: file name (for messages).
        translations: (T, J, 3) local translations FK used (OFFSET or position channels),
            or None (parsed file): :meth:`local_translations` rebuilds them.
        scale: the length factor the file was read with.
    """

    positions: np.ndarray
    fps: float
    joint_names: List[str]
    parents: np.ndarray
    offsets: np.ndarray
    rotations: Optional[np.ndarray] = None
    channels: List[Tuple[str, ...]] = field(default_factory=list)
    channel_values: Optional[np.ndarray] = None
    end_sites: List[Tuple[int, np.ndarray]] = field(default_factory=list)
    source: str = ""
    translations: Optional[np.ndarray] = None
    scale: float = 0.01

    def local_rotations(self) -> np.ndarray:
        """(T, J, 3, 3) local rotation matrices: ``rotations`` when set, else rebuilt from
        the rotation channels of ``channel_values``.

        Example:
            >>> from flowkit_motion.data.bvh.parse import EXAMPLE, parse_bvh
            >>> m = parse_bvh(EXAMPLE, scale=1.0)
            >>> m.local_rotations()[0, 0].round(6).tolist()
            [[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]]
        """
        if self.rotations is not None:
            return self.rotations
        if self.channel_values is None:
            raise ValueError("motion: has neither rotations nor channel values")
        return channel_rotations(self.channel_values, self.channels, len(self.joint_names))

    def local_translations(self) -> np.ndarray:
        """(T, J, 3) translations FK used: ``translations`` when set, else rebuilt from the
        OFFSETs and the position channels of ``channel_values`` (a parsed file keeps only
        the raw table, which halves its memory).

        Example:
            >>> from flowkit_motion.data.bvh.parse import EXAMPLE, parse_bvh
            >>> m = parse_bvh(EXAMPLE, scale=1.0)
            >>> m.local_translations()[0].tolist()
            [[1.0, 2.0, 3.0], [0.0, 0.0, 10.0]]
        """
        if self.translations is not None:
            return self.translations
        if self.channel_values is None:
            raise ValueError("motion: has neither translations nor channel values")
        return channel_translations(self.channel_values, self.offsets, self.channels, self.scale)

    @property
    def num_frames(self) -> int:
        return int(self.positions.shape[0])

    @property
    def num_joints(self) -> int:
        return int(self.positions.shape[1])

    def skeleton(self, name: str = "") -> Skeleton:
        """An ad-hoc :class:`Skeleton` of this file's hierarchy (every bone its own chain)."""
        par = [int(p) for p in self.parents]
        chains = tuple((p, j) for j, p in enumerate(par) if p >= 0)
        return Skeleton(
            name=name or Path(self.source).stem,
            joint_names=tuple(self.joint_names),
            parents=tuple(par),
            chains=chains,
            rest_offsets=tuple(map(tuple, self.offsets.tolist())),
        )


def channel_translations(values: np.ndarray, offsets: np.ndarray, channels, scale: float) -> np.ndarray:
    """(T, J, 3) translation of each joint in its parent's frame: the OFFSET, with position
    channels replacing the axes they name (joints past ``channels`` keep their offset)."""
    trans = np.empty((values.shape[0],) + offsets.shape)
    trans[:] = offsets
    col = 0
    for j, chans in enumerate(channels):
        for c in chans:
            kind, ax = CHANNELS[c.lower()]
            if kind == "pos":
                trans[:, j, ax] = values[:, col] * scale
            col += 1
    return trans


def channel_rotations(values: np.ndarray, channels, num_joints: int) -> np.ndarray:
    """(T, num_joints, 3, 3) local rotations from the rotation channels (identity for joints
    without any, and for joints past ``channels`` such as End Sites)."""
    rots = np.empty((values.shape[0], num_joints, 3, 3))
    rots[:] = np.eye(3)
    col = 0
    groups: dict = {}  # rotation order -> (joints, their value columns): one vectorised call per order
    for j, chans in enumerate(channels):
        order = ""
        rcols = []
        for c in chans:
            kind, ax = CHANNELS[c.lower()]
            if kind == "rot":
                order += ax
                rcols.append(col)
            col += 1
        if order:
            g = groups.setdefault(order, ([], []))
            g[0].append(j)
            g[1].append(rcols)
    for order, (joints, cols) in groups.items():
        rots[:, joints] = euler_to_matrix(values[:, np.asarray(cols)], order)  # (T, Jg, k) angles
    return rots
