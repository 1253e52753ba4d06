"""The windows of a long take (:mod:`flowkit_motion.method.long`): held tokens, canonical frame, placing back.

What the encoder sees (:func:`encoder_context`) decides which latent tokens a window's
fixed frames determine (:func:`held_tokens`); each window is drawn in the model's own
heading (:func:`model_heading`, :func:`turned`) about its canonical origin
(:func:`window_origin`) and put back on the take's extended frame axis (:class:`TakePlan`)
by :func:`place_window`; an edit's frames are then fitted onto the clip's kept joints
(:func:`fit_to_kept`).
"""

from __future__ import annotations

from typing import Any, Optional, Sequence

import numpy as np
import torch

from flowkit_motion.data.clips import facing_angle
from flowkit_motion.data.rotations import yaw_matrix

TOKEN_TOL = 0.02  # a token "sees" a frame when moving it moves the token by 1/50 of the latents' std


_CONTEXT: dict[int, int] = {}


@torch.no_grad()
def encoder_context(pipe: Any) -> int:
    """Frames beyond a latent token's own span that still move it (measured on this encoder).

    A real-scale motion (a sampled window) is encoded, every frame from ``f`` on is moved
    by 0.3 m, and the last token that stays put tells how far the encoder sees ahead; the
    encoder's symmetric padding makes it the same behind.
    """
    key = id(pipe.vqvae)
    if key not in _CONTEXT:
        W, L = pipe.window, pipe.latent_shape[0]
        per = W // L
        x = pipe.decode(torch.zeros(1, *pipe.latent_shape))
        z = pipe.encode(x)
        seen = 0
        for f in range(per, W, per):
            moved = x.copy()
            moved[:, f:] += 0.3
            d = (pipe.encode(moved) - z).abs().amax(dim=(0, 2))
            changed = torch.nonzero(d > TOKEN_TOL).flatten()
            first = int(changed[0]) if len(changed) else L
            seen = max(seen, f - (first + 1) * per + 1)  # token ``first`` ends before f yet sees it
        _CONTEXT[key] = seen
    return _CONTEXT[key]


_HEADING: dict[int, float] = {}


@torch.no_grad()
def model_heading(pipe: Any, n: int = 64) -> float:
    """The heading (radians about +Y, 0 = facing +Z) the model's windows start with: the
    circular mean over ``n`` of its own samples' first frames (the data's capture
    convention, which the training windows keep). A window turned to it is in distribution.
    """
    key = id(pipe.model)
    if key not in _HEADING:
        x = pipe.sample(n, seed=0).positions[:, 0]
        a = np.array([facing_angle(p, pipe.skeleton) for p in x])
        _HEADING[key] = float(np.arctan2(np.sin(a).mean(), np.cos(a).mean()))
    return _HEADING[key]


def turned(x: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """Motions (n, T, J, 3) turned about +Y (through the origin) by ``angle`` (n,) radians."""
    r = yaw_matrix(np.asarray(angle, dtype=np.float64))  # (n, 3, 3)
    return np.einsum("nij,ntkj->ntki", r, x).astype(np.float32)


def held_tokens(fixed: np.ndarray, per: int, context: int) -> np.ndarray:
    """(L,) True for the tokens whose span plus ``context`` frames either side is all fixed."""
    W = len(fixed)
    held = []
    for k in range(W // per):
        lo, hi = max(0, k * per - context), min(W, (k + 1) * per + context)
        held.append(bool(fixed[lo:hi].all()))
    return np.asarray(held)


def fill_free(win: np.ndarray, fixed: np.ndarray) -> np.ndarray:
    """Free frames replaced by the nearest fixed frame (the placeholder the encoder sees)."""
    idx = np.flatnonzero(fixed)
    nearest = idx[np.abs(np.arange(len(fixed))[:, None] - idx[None, :]).argmin(1)]
    return win[:, nearest]


class TakePlan:
    """The extended frame axis of a take: optional start frames, the take, optional end frames."""

    def __init__(
        self, n: int, take_frames: int, head: Optional[np.ndarray], tail: Optional[np.ndarray], J: int, feet: list[int]
    ):
        self.head = 0 if head is None else len(head)
        self.offset = max(self.head - 1, 0)  # extended index of the take's first frame
        self.tail = 0 if tail is None else len(tail)
        self.length = self.offset + take_frames + max(self.tail - 1, 0)
        self.frames = take_frames
        self.feet = feet
        self.floor: Optional[np.ndarray] = None  # (n,) world floor height, set by the first placed window
        self.pos = np.zeros((n, self.length, J, 3), dtype=np.float32)
        self.fixed = np.zeros(self.length, dtype=bool)
        self.given = np.zeros(self.length, dtype=bool)  # frames of the given clips: never redrawn
        if head is not None:
            self.pos[:, : self.head] = head
            self.fixed[: self.head] = True
            self.given[: self.head] = True
        if tail is not None:
            self.pos[:, self.length - self.tail :] = tail
            self.fixed[self.length - self.tail :] = True
            self.given[self.length - self.tail :] = True


def window_origin(plan: TakePlan, s: int, fixed: np.ndarray, edit_frame: Optional[np.ndarray]) -> np.ndarray:
    """(n, 1, 1, 3) world position of the window's canonical origin (its first frame's root)."""
    root = 0
    n = plan.pos.shape[0]
    if fixed[0]:
        return plan.pos[:, s, root][:, None, None, :].copy()
    if edit_frame is not None:
        return np.broadcast_to(edit_frame[root], (n, 1, 1, 3)).copy()
    first = np.flatnonzero(fixed)
    if len(first):  # only an end clip: start where it is, on its floor
        return plan.pos[:, s + first[0], root][:, None, None, :].copy()
    return np.zeros((n, 1, 1, 3), dtype=np.float32)


def take_floor(x: np.ndarray, feet: Sequence[int]) -> np.ndarray:
    """(n,) floor of motions (n, T, J, 3): the 10th percentile over frames of the lowest foot joint."""
    return np.percentile(x[:, :, list(feet), 1].min(axis=2), 10, axis=1)


def place_window(
    plan: TakePlan, s: int, new: np.ndarray, win: np.ndarray, fixed: np.ndarray, origin, ramp: int
) -> None:
    """Put a decoded window back: translate it onto its fixed frames, meet them at each boundary.

    Across: the mean root offset over the fixed frames. Up: the take's floor, a world
    constant (set by the first window or the given clip), so the height cannot drift.
    """
    W = len(fixed)
    if fixed.any():
        shift = (win[:, fixed, :1] - new[:, fixed, :1]).mean(axis=1, keepdims=True)  # root, over fixed frames
        new = new + shift
    placed = new + origin
    if plan.floor is None:
        plan.floor = take_floor(placed if not fixed.any() else plan.pos[:, s : s + W][:, fixed], plan.feet)
    placed[..., 1] += (plan.floor - take_floor(placed, plan.feet))[:, None, None]
    out = plan.pos[:, s : s + W]
    idx = np.flatnonzero(fixed)
    for f in np.flatnonzero(~fixed):
        left, right = idx[idx < f][-1:], idx[idx > f][:1]
        if len(left) and len(right):  # between two fixed frames: the two offsets interpolated, exact at both
            a, b = int(left[0]), int(right[0])
            u = (f - a) / (b - a)
            placed[:, f] += (1 - u) * (out[:, a] - placed[:, a]) + u * (out[:, b] - placed[:, b])
        elif len(idx):  # one fixed side: its offset fades out over ``ramp`` frames
            b = int((left if len(left) else right)[0])
            placed[:, f] += max(0.0, 1.0 - abs(f - b) / ramp) * (out[:, b] - placed[:, b])
        out[:, f] = placed[:, f]
    plan.fixed[s : s + W] = True


def fit_to_kept(x: np.ndarray, clip: np.ndarray, keep: Sequence[int], attach: Sequence[int] = ()) -> np.ndarray:
    """Each frame moved rigidly (a turn about Y and a shift) onto the clip's kept joints, which it then takes.

    Guidance alone leaves the kept joints metres off on the shipped model
    (docs/long-takes.md); this per-frame fit (2-D Procrustes in XZ, mean height) keeps the
    new joints' bones and puts the kept ones exactly on the clip.

    Args:
        x: (n, T, J, 3) generated takes; clip: (T, J, 3); keep: kept joint indices.
        attach: kept joints that are parents of new ones; the shift puts them on the clip.
    """
    g, c = x[:, :, keep].astype(np.float64), clip[None, :, keep].astype(np.float64)
    gm, cm = g.mean(axis=2, keepdims=True), c.mean(axis=2, keepdims=True)
    gx, cx = g - gm, c - cm
    # the yaw that best turns the generated XZ offsets onto the clip's (closed form, 2-D Kabsch)
    dot = (gx[..., 0] * cx[..., 0] + gx[..., 2] * cx[..., 2]).sum(2)
    cross = (gx[..., 2] * cx[..., 0] - gx[..., 0] * cx[..., 2]).sum(2)
    yaw = np.arctan2(cross, dot)[:, :, None]
    cos, sin = np.cos(yaw), np.sin(yaw)
    d = x - gm
    out = np.empty_like(x, dtype=np.float64)
    out[..., 0] = cos * d[..., 0] + sin * d[..., 2]
    out[..., 2] = -sin * d[..., 0] + cos * d[..., 2]
    out[..., 1] = d[..., 1]
    out += cm
    if attach:  # the kept joints the new ones hang from: on the clip exactly, so the joining bones keep their length
        a = list(attach)
        out += clip[None, :, a].mean(axis=2, keepdims=True) - out[:, :, a].mean(axis=2, keepdims=True)
    out[:, :, keep] = clip[None, :, keep]
    return out.astype(np.float32)


def decoder_space(pipe: Any):
    """Normalised latents -> decoded joints (n, window, J, 3), differentiable (for guidance)."""

    def decode(z: torch.Tensor) -> torch.Tensor:
        zz = pipe.stats.denormalize(z)
        if pipe.config["stage2"]["snap_to_codebook"]:
            zz = pipe.vqvae.quantize(zz)[0]
        return pipe.vqvae.decode(zz)

    return decode


# the other names are parts of flowkit_motion.method.long.generate
__all__ = [
    "encoder_context",
    "fit_to_kept",
]
