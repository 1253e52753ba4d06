"""A labelled set of variable-length clips and the fixed-length windows models train on."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Dict, List, Optional, Sequence, Tuple

import numpy as np

from flowkit_motion.data.rotations import yaw_matrix
from flowkit_motion.data.skeletons import Skeleton

__all__ = ["MotionClips", "resample_linear", "facing_angle", "canonicalize_facing", "crop_or_pad"]


def resample_linear(positions: np.ndarray, src_fps: float, dst_fps: float) -> np.ndarray:
    """Linear interpolation of positions at times t = k / dst_fps, k = 0, 1, ...

    The last output frame is the last k with k / dst_fps <= (T - 1) / src_fps, so no
    frame is extrapolated (30 -> 20 fps: T frames -> floor((T - 1) * 2 / 3) + 1).

    Args:
        positions: (T, ...) array; src_fps, dst_fps: rates.
    Returns:
        (T', ...) array of the same dtype.
    """
    x = np.asarray(positions)
    T = x.shape[0]
    if src_fps == dst_fps or T == 1:
        return x.copy()
    n = int(np.floor((T - 1) * dst_fps / src_fps + 1e-9)) + 1
    u = np.arange(n) * (src_fps / dst_fps)
    i0 = np.minimum(np.floor(u + 1e-9).astype(np.int64), T - 1)
    w = (u - i0).reshape((n,) + (1,) * (x.ndim - 1))
    i1 = np.minimum(i0 + 1, T - 1)
    return ((1.0 - w) * x[i0] + w * x[i1]).astype(x.dtype)


def facing_angle(frame: np.ndarray, skeleton: Skeleton) -> float:
    """Heading (radians about +Y) of one pose (J, 3): 0 when facing +Z.

    forward = up x ((r_hip - l_hip) + (r_shoulder - l_shoulder)), projected on XZ.
    """
    rh, lh, rs, ls = skeleton.facing
    across = (frame[rh] - frame[lh]) + (frame[rs] - frame[ls])
    fwd = np.cross(np.array([0.0, 1.0, 0.0]), across)
    return float(np.arctan2(fwd[0], fwd[2]))


def canonicalize_facing(x: np.ndarray, skeleton: Skeleton) -> np.ndarray:
    """Rotate a clip (T, J, 3) about Y through the root so frame 0 faces +Z."""
    theta = facing_angle(x[0], skeleton)
    r = yaw_matrix(np.array(-theta))
    root = x[0, skeleton.root].copy()
    root[1] = 0.0
    return ((x - root) @ r.T + root).astype(x.dtype)


def crop_or_pad(x: np.ndarray, start: int, length: int) -> np.ndarray:
    """Frames [start, start + length), padding with the last pose past the end."""
    out = x[start : start + length]
    if out.shape[0] < length:
        pad = np.repeat(x[-1:], length - out.shape[0], axis=0)
        out = np.concatenate([out, pad], axis=0)
    return out


@dataclass
class MotionClips:
    """Clips of one dataset split.

    Attributes:
        positions: list of (T_i, J, 3) float32 arrays, metres, Y up, ``fps`` frames/s.
        labels: (N,) int64 action index into ``label_names``.
        styles: (N,) int64 style index into ``style_names`` (-1 where a dataset has none).
        names: clip names (file stems). fps: frame rate. skeleton: :class:`Skeleton`.
        dataset: dataset name. split: split name. skipped: (file, reason) of every file
            left out by ``on_error="skip"``. source: data folder. cache_file: parsed cache.
        source_frames / source_fps: frame counts and rate before resampling (when known).
    """

    positions: List[np.ndarray]
    labels: np.ndarray
    label_names: List[str]
    names: List[str]
    fps: float
    skeleton: Skeleton
    styles: np.ndarray = None  # type: ignore[assignment]
    style_names: List[str] = field(default_factory=list)
    dataset: str = ""
    split: str = "all"
    skipped: List[Tuple[str, str]] = field(default_factory=list)
    source: str = ""
    cache_file: str = ""
    source_frames: Optional[np.ndarray] = None
    source_fps: Optional[float] = None

    def __post_init__(self) -> None:
        self.labels = np.asarray(self.labels, dtype=np.int64)
        if self.styles is None:
            self.styles = np.full(len(self.positions), -1, dtype=np.int64)
        self.styles = np.asarray(self.styles, dtype=np.int64)
        n = len(self.positions)
        if not (len(self.labels) == len(self.names) == len(self.styles) == n):
            raise ValueError(
                f"MotionClips: {n} clips but {len(self.labels)} labels, "
                f"{len(self.styles)} styles, {len(self.names)} names"
            )

    def __len__(self) -> int:
        return len(self.positions)

    @property
    def lengths(self) -> np.ndarray:
        """(N,) frame counts."""
        return np.array([p.shape[0] for p in self.positions], dtype=np.int64)

    @property
    def num_classes(self) -> int:
        return len(self.label_names)

    def class_counts(self) -> Dict[str, int]:
        """Clips per action name."""
        c = np.bincount(self.labels[self.labels >= 0], minlength=len(self.label_names))
        return {n: int(k) for n, k in zip(self.label_names, c)}

    def subset(self, index: Sequence[int], split: Optional[str] = None) -> "MotionClips":
        """A new MotionClips with the clips at ``index`` (arrays are shared, not copied)."""
        idx = [int(i) for i in index]
        return MotionClips(
            positions=[self.positions[i] for i in idx],
            labels=self.labels[idx],
            label_names=list(self.label_names),
            names=[self.names[i] for i in idx],
            fps=self.fps,
            skeleton=self.skeleton,
            styles=self.styles[idx],
            style_names=list(self.style_names),
            dataset=self.dataset,
            split=split or self.split,
            skipped=list(self.skipped),
            source=self.source,
            cache_file=self.cache_file,
            source_frames=None if self.source_frames is None else np.asarray(self.source_frames)[idx],
            source_fps=self.source_fps,
        )

    def window_starts(self, length: int, mode: str, rng=None) -> np.ndarray:
        """Start frame of each clip's window: random in [0, T - length] or centred (eval)."""
        lens = self.lengths
        room = np.maximum(lens - length, 0)
        if mode == "eval":
            return room // 2
        if mode == "random":
            gen = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
            return np.floor(gen.random(len(lens)) * (room + 1)).astype(np.int64)
        raise ValueError(f"mode: expected 'eval' or 'random', got {mode!r}")

    def windows(
        self, length: int = 60, mode: str = "eval", rng=None, canonical: bool = False, root: str = "xyz"
    ) -> Tuple[np.ndarray, np.ndarray]:
        """One fixed-length window per clip.

        Args:
            length: frames per window (60 = 3 s at 20 fps).
            mode: "eval": the centred window, start = (T - length) // 2 (deterministic);
                "random": start uniform in [0, T - length] (training). Clips shorter than
                ``length`` start at 0 and are padded with their last pose.
            rng: numpy Generator or seed for "random".
            canonical: rotate about Y so the first frame faces +Z.
            root: subtract the first frame's root position: "xyz" (HumanAct12 convention,
                the default), "xz" (keep height) or "none".
        Returns:
            (x (N, length, J, 3) float32, labels (N,) int64).

        Example:
            >>> x, y = load_dataset("bandai-namco-2", split="test").windows(60)  # doctest: +SKIP
        """
        if not isinstance(length, (int, np.integer)) or length <= 0:
            raise ValueError(f"length: expected a positive int, got {length!r}")
        if root not in ("xyz", "xz", "none"):
            raise ValueError(f"root: expected 'xyz', 'xz' or 'none', got {root!r}")
        starts = self.window_starts(int(length), mode, rng)
        J = self.skeleton.num_joints
        out = np.empty((len(self), int(length), J, 3), dtype=np.float32)
        r = self.skeleton.root
        for i, (p, s) in enumerate(zip(self.positions, starts)):
            w = crop_or_pad(p, int(s), int(length)).astype(np.float32, copy=True)
            if canonical:
                w = canonicalize_facing(w, self.skeleton)
            if root != "none":
                off = w[0, r].copy()
                if root == "xz":
                    off[1] = 0.0
                w -= off
            out[i] = w
        return out, self.labels.copy()
