"""Long, continuous and controlled motion from a one-window model, by latent inpainting.

The model draws one ``window`` of frames (60 = 3 s at 20 fps). A take of any length is
cut into overlapping windows, drawn one after the other: each window is put in its
canonical frame (the training windows' own: the root of its first frame at the origin),
the frames already fixed (the previous window's, a start or end clip's) are encoded with
the pipeline's public :meth:`~flowkit_motion.method.pipeline.MotionPipeline.encode`, and
:class:`flowkit.samplers.InpaintingSampler` holds the latent tokens those frames determine
while the run's sampler fills in the rest. The decoded window is placed back by a
translation (the rigid transform fitted on its fixed frames' root) and its new frames are
corrected, fading over ``ramp`` frames, to meet the fixed frames exactly at each boundary.

A latent token is held only when every frame within ``context`` frames of its span is
fixed: the encoder sees that far (measured once per pipeline, :func:`encoder_context`),
so a token next to free frames would carry their placeholder poses.

What a take can be (:func:`generate`):

- any length (``seconds``), one action and style or unconditional;
- a sequence of segments (``"walk:4,run:3,wave-both-hands:2"``, action:seconds[:style]),
  each window conditioned on the segment under the middle of its new frames;
- a continuation (``start``: the take's first frame is the clip's last pose; the clip's
  last ``overlap`` frames are held, so the take continues its velocity);
- an in-between (``start`` and ``end``: the take also ends on the end clip's first pose);
- a body-part edit (``edit`` and ``keep``): the take has the clip's length; each window
  is guided through the decoder towards the clip's kept joints (reconstruction guidance
  in the space of the decoded joints, ``Known(space=decoder)``), then every frame is moved
  rigidly onto the clip's kept joints, which it takes (:func:`fit_to_kept`): guidance
  alone leaves them metres off on the shipped model. The rest is new.

Memory is flat in length: one window of latents at a time, no attention across windows.

Example:
    >>> from flowkit_motion.method.packed import load_pretrained
    >>> pipe = load_pretrained("bandai-namco-2", device="cpu")
    >>> take = generate(pipe, sequence="walk:4,run:3", seed=0)
    >>> take.samples.positions.shape, take.transitions
    ((1, 140, 21, 3), [80])
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any, Mapping, Optional, Sequence, Union

import numpy as np
import torch

from flowkit.samplers import InpaintingSampler, Known
from flowkit_motion.data import MotionSamples
from flowkit_motion.data.clips import facing_angle
from flowkit_motion.data.rotations import yaw_matrix
from flowkit_motion.data.skeletons import foot_joints
from flowkit_motion.method.stage2 import sampler_for

MAX_SECONDS = 600.0  # the default limit on a take's length (--max-seconds)
TOKEN_TOL = 0.02  # a token "sees" a frame when moving it moves the token by 1/50 of the latents' std


@dataclass(frozen=True)
class Segment:
    """One part of a sequence: an action (name or None), its length and an optional style."""

    action: Optional[str]
    seconds: float
    style: Optional[str] = None


@dataclass
class LongTake:
    """A generated take and how it was made.

    Attributes:
        samples: :class:`flowkit_motion.data.MotionSamples` of the takes (n, T, J, 3).
        frame_actions: (T,) action index of every frame (-1 where none).
        frame_styles: (T,) style index of every frame (-1 where none).
        transitions: take frames where a segment starts (after the first).
        windows: first frame of every window, in take frames (negative: inside a start clip).
        fixed: (T,) True where the frame was given (a start / end pose), not generated.
        nfe: model evaluations, all windows together.
        wall_s: seconds the generation took.
    """

    samples: MotionSamples
    frame_actions: np.ndarray
    frame_styles: np.ndarray
    transitions: list[int]
    windows: list[int]
    fixed: np.ndarray
    nfe: int = 0
    wall_s: float = 0.0
    segments: list[Segment] = field(default_factory=list)


def parse_sequence(text: str, arg: str = "--sequence") -> list[Segment]:
    """``"walk:4,run:3,wave-both-hands:2:elderly"`` -> segments (action:seconds[:style]).

    Raises:
        ValueError: an empty sequence, a part that is not action:seconds[:style], or a
            length that is not a positive number (each named).

    Example:
        >>> parse_sequence("walk:4,run:3.5:elderly")
        [Segment(action='walk', seconds=4.0, style=None), Segment(action='run', seconds=3.5, style='elderly')]
    """
    parts = [p.strip() for p in str(text).split(",") if p.strip()]
    if not parts:
        raise ValueError(f"{arg}: no segment given (expected action:seconds[:style], e.g. walk:4,run:3)")
    out = []
    for part in parts:
        fields = part.split(":")
        if len(fields) not in (2, 3) or not fields[0]:
            raise ValueError(f"{arg}: segment {part!r} is not action:seconds[:style]")
        try:
            seconds = float(fields[1])
        except ValueError:
            raise ValueError(f"{arg}: segment {part!r}: seconds {fields[1]!r} is not a number") from None
        check_seconds(seconds, f"{arg}: segment {part!r}: seconds")
        out.append(Segment(fields[0], seconds, fields[2] if len(fields) == 3 and fields[2] else None))
    return out


def check_seconds(seconds: Any, arg: str = "--seconds") -> float:
    """A finite length > 0 in seconds, as a float (ValueError naming ``arg`` otherwise)."""
    if isinstance(seconds, bool) or not isinstance(seconds, (int, float)) or not math.isfinite(seconds):
        raise ValueError(f"{arg} must be a number of seconds > 0, got {seconds!r}")
    if seconds <= 0:
        raise ValueError(f"{arg} must be > 0 seconds, got {seconds:g}")
    return float(seconds)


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


def _turned(x: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """Motions (n, T, J, 3) turned about +Y (through the origin) by ``angle`` (n,) radians."""
    r = yaw_matrix(np.asarray(angle, dtype=np.float64))  # (n, 3, 3)
    return np.einsum("nij,ntkj->ntki", r, x).astype(np.float32)


def _held_tokens(fixed: np.ndarray, per: int, context: int) -> np.ndarray:
    """(L,) True for the tokens whose span plus ``context`` frames either side is all fixed."""
    W = len(fixed)
    held = []
    for k in range(W // per):
        lo, hi = max(0, k * per - context), min(W, (k + 1) * per + context)
        held.append(bool(fixed[lo:hi].all()))
    return np.asarray(held)


def _fill_free(win: np.ndarray, fixed: np.ndarray) -> np.ndarray:
    """Free frames replaced by the nearest fixed frame (the placeholder the encoder sees)."""
    idx = np.flatnonzero(fixed)
    nearest = idx[np.abs(np.arange(len(fixed))[:, None] - idx[None, :]).argmin(1)]
    return win[:, nearest]


def _segment_frames(segments: Sequence[Segment], fps: float) -> list[int]:
    """Frame counts of the segments; the rounding error of each end goes to the next."""
    ends = np.round(np.cumsum([s.seconds for s in segments]) * fps).astype(int)
    return list(np.diff(np.concatenate([[0], ends])))


class _Plan:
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


def generate(
    pipe: Any,
    seconds: Optional[float] = None,
    sequence: Union[None, str, Sequence[Segment]] = None,
    *,
    label: Union[None, int, str] = None,
    style: Union[None, int, str] = None,
    start: Optional[np.ndarray] = None,
    end: Optional[np.ndarray] = None,
    edit: Optional[np.ndarray] = None,
    keep: Optional[Sequence[int]] = None,
    n: int = 1,
    seed: int = 0,
    guidance: Optional[float] = None,
    sampler: Optional[Mapping[str, Any]] = None,
    overlap: Optional[int] = None,
    ramp: Optional[int] = None,
    inpaint: str = "guide",
    inpaint_scale: float = 4.0,
    regenerate: bool = False,
    max_seconds: float = MAX_SECONDS,
) -> LongTake:
    """Generate ``n`` long takes with one pipeline (see the module docstring).

    Args:
        pipe: a :class:`flowkit_motion.method.pipeline.MotionPipeline` (e.g. the pretrained).
        seconds: the take's length (not with ``sequence``; with ``edit`` it is the clip's).
        sequence: segments, or their text form ``"walk:4,run:3[:style]"``.
        label, style: one action and style for the whole take (not with ``sequence``).
        start: (T, J, 3) clip the take continues (its last pose is the take's first frame).
        end: (T, J, 3) clip the take leads into (its first pose is the take's last frame).
        edit: (T, J, 3) clip to edit; ``keep``: the joint indices that follow it.
        n: takes drawn side by side (one batch per window).
        seed: seed of all the noise.
        guidance: classifier-free guidance scale (None: the run's).
        sampler: sampler override, as for :meth:`MotionPipeline.sample`.
        overlap: frames a window shares with what is fixed before it (default: half a window).
        ramp: frames over which new frames fade into a fixed boundary (default: ``overlap``;
            docs/long-takes.md measures 6 to 30).
        inpaint, inpaint_scale: the :class:`~flowkit.samplers.InpaintingSampler` mode and scale.
        regenerate: redraw the earlier-drawn frames of a window that its held tokens do not
            cover (they then follow on from the held ones); False keeps every drawn frame.
        max_seconds: the longest take accepted.

    Returns:
        A :class:`LongTake`.

    Raises:
        ValueError: zero, negative or too long a length, an unknown action or style (named),
            ``seconds`` together with ``sequence``, clips of another joint count, an empty
            ``keep``, or an ``edit`` without ``keep``.
    """
    t0 = time.perf_counter()
    J, W, fps = pipe.num_joints, pipe.window, pipe.fps
    L = pipe.latent_shape[0]
    per = W // L
    overlap = W // 2 if overlap is None else int(overlap)
    if not per <= overlap < W:
        raise ValueError(f"overlap must be between {per} and {W - 1} frames, got {overlap}")
    ramp = overlap if ramp is None else max(int(ramp), 1)
    segments = _segments(pipe, seconds, sequence, label, style, edit, fps)
    total = sum(s.seconds for s in segments)
    if total > max_seconds:
        raise ValueError(f"--seconds: a take of {total:g} s is over the maximum of {max_seconds:g} s (--max-seconds)")
    for name, clip in (("start", start), ("end", end), ("edit", edit)):
        if clip is not None and (np.ndim(clip) != 3 or np.shape(clip)[1:] != (J, 3) or len(clip) < 1):
            raise ValueError(
                f"{name}: clip of shape {np.shape(clip)} is not (T, {J}, 3) positions "
                f"of skeleton {pipe.skeleton.name!r}"
            )
    if edit is not None and not keep:
        raise ValueError("--keep: an edit needs the joints to keep (a group or joint names)")
    counts = _segment_frames(segments, fps)
    take_frames = int(sum(counts)) if edit is None else len(edit)
    if take_frames < 2:
        raise ValueError(f"--seconds: {total:g} s is under two frames at {fps:g} fps")
    head = None if start is None else np.asarray(start, dtype=np.float32)[-overlap:]
    tail = None if end is None else np.asarray(end, dtype=np.float32)[:overlap]
    plan = _Plan(n, take_frames, head, tail, J, list(foot_joints(pipe.skeleton)))
    if edit is not None:  # the edited clip's floor
        plan.floor = np.full(n, _take_floor(np.asarray(edit, dtype=np.float32)[None], plan.feet)[0])
    ext = max(plan.length, W)
    if ext > plan.length:  # a take shorter than a window: free frames past its end, cropped after
        pos = np.zeros((n, ext, J, 3), dtype=np.float32)
        fixed = np.zeros(ext, dtype=bool)
        given = np.zeros(ext, dtype=bool)
        pos[:, : plan.length], fixed[: plan.length], given[: plan.length] = plan.pos, plan.fixed, plan.given
        plan.given = given
        plan.pos, plan.fixed = pos, fixed
    actions, styles = _frame_conditions(pipe, segments, counts, take_frames, plan.offset, ext)
    keep_mask = None
    if edit is not None:
        keep_mask = np.zeros((ext, J), dtype=bool)
        keep_mask[plan.offset : plan.offset + take_frames, list(keep)] = True
        clip = np.zeros((ext, J, 3), dtype=np.float32)
        clip[plan.offset : plan.offset + take_frames] = edit
    # evenly spaced, each sharing at least ``overlap`` frames: the last window gets as many new frames as the others
    count = math.ceil((ext - W) / (W - overlap)) + 1
    starts = sorted({int(round(v)) for v in np.linspace(0, ext - W, count)})
    model = pipe.guided_model(guidance)
    base, _ = sampler_for(pipe.config, sampler)
    context = encoder_context(pipe)
    heading = model_heading(pipe)
    generator = torch.Generator().manual_seed(int(seed))
    nfe = 0
    for s in starts:
        fixed = plan.fixed[s : s + W].copy()
        origin = _origin(plan, s, fixed, None if edit is None else clip[s])
        world = plan.pos[:, s : s + W] - origin
        first = plan.pos[:, s] if fixed[0] else (None if edit is None else np.broadcast_to(clip[s], (n, J, 3)))
        turn = np.zeros(n) if first is None else heading - np.array([facing_angle(p, pipe.skeleton) for p in first])
        win = _turned(world, turn)
        known = None
        if edit is not None:
            mask = np.repeat(keep_mask[s : s + W, :, None], 3, axis=2) | fixed[:, None, None]
            values = np.where(fixed[None, :, None, None], win, _turned(clip[None, s : s + W] - origin, turn))
            known = Known(
                torch.as_tensor(np.broadcast_to(values, win.shape).copy()),
                torch.as_tensor(np.broadcast_to(mask, win.shape).copy()),
                space=_decoder(pipe),
            )
        elif fixed.any():
            held = _held_tokens(fixed, per, context)
            if held.any():
                z = pipe.encode(_fill_free(win, fixed))
                mask = torch.as_tensor(held)[None, :, None].expand_as(z)
                known = Known(z, mask)
                if regenerate:  # drawn frames the held tokens do not cover are drawn again, in step with them
                    fixed = np.repeat(held, per) | plan.given[s : s + W]
            else:  # too few fixed frames to determine a token: guide the decoded frames towards them
                mask = np.broadcast_to(fixed[None, :, None, None], win.shape).copy()
                known = Known(torch.as_tensor(win.copy()), torch.as_tensor(mask), space=_decoder(pipe))
        if known is None:
            run = base
        else:  # values in the decoder's space can only be guided towards
            mode = "guide" if known.space is not None else inpaint
            run = InpaintingSampler(base, known, mode=mode, scale=inpaint_scale)
        middle = _middle_of_new(fixed, s)
        cond = pipe.labels_for(
            n, label=_name(pipe.label_names, actions[middle]), style=_name(pipe.style_names, styles[middle])
        )
        z1 = torch.randn((n, *pipe.latent_shape), generator=generator)
        result = run.run(
            model, z1.to(pipe.device), cond=None if cond is None else cond.to(pipe.device), generator=generator
        )
        nfe += result.nfe
        new = _turned(pipe.decode(result.samples), -turn)
        _place(plan, s, new, world, fixed, origin, ramp)
    take = plan.pos[:, plan.offset : plan.offset + take_frames]
    if edit is not None:
        kept = set(keep)
        attach = sorted({p for j, p in enumerate(pipe.skeleton.parents) if p in kept and j not in kept})
        take = fit_to_kept(take, np.asarray(edit, dtype=np.float32), list(keep), attach)
    given = np.zeros(take_frames, dtype=bool)
    if start is not None:
        given[0] = True
    if end is not None:
        given[-1] = True
    frame_actions = actions[plan.offset : plan.offset + take_frames]
    frame_styles = styles[plan.offset : plan.offset + take_frames]
    transitions = list(np.cumsum(counts)[:-1]) if edit is None else []
    one = len({s.action for s in segments}) == 1
    with_styles = "style" in pipe.factors
    samples = MotionSamples(
        positions=np.ascontiguousarray(take),
        labels=np.full(n, int(frame_actions[0]) if one else -1, dtype=np.int64),
        label_names=list(pipe.label_names),
        skeleton=pipe.skeleton,
        fps=fps,
        styles=np.full(n, int(frame_styles[0]), dtype=np.int64) if with_styles else None,
        style_names=list(pipe.style_names) if with_styles else [],
    )
    return LongTake(
        samples=samples,
        frame_actions=frame_actions,
        frame_styles=frame_styles,
        transitions=[int(t) for t in transitions],
        windows=[s - plan.offset for s in starts],
        fixed=given,
        nfe=nfe,
        wall_s=time.perf_counter() - t0,
        segments=list(segments),
    )


def _segments(pipe, seconds, sequence, label, style, edit, fps) -> list[Segment]:
    if sequence is not None and (seconds is not None or label is not None):
        raise ValueError("--sequence: give the segments' lengths and actions in it, not --seconds or --label as well")
    if sequence is not None:
        segments = parse_sequence(sequence) if isinstance(sequence, str) else list(sequence)
        if not segments:
            raise ValueError("--sequence: no segment given")
    elif edit is not None:
        segments = [Segment(label, len(edit) / fps, style)]
    else:
        if seconds is None:
            raise ValueError("--seconds: give the take's length (or --sequence)")
        segments = [Segment(label, check_seconds(seconds), style)]
    for seg in segments:
        if seg.action is not None:
            try:
                pipe.labels_for(1, label=seg.action, style=seg.style)
            except ValueError as exc:
                raise ValueError(f"--sequence: segment {seg.action}:{seg.seconds:g}: {exc}") from None
        elif seg.style is not None:
            pipe.labels_for(1, style=seg.style)
    return segments


def _frame_conditions(pipe, segments, counts, take_frames, offset, ext) -> tuple[np.ndarray, np.ndarray]:
    """(ext,) action and style indices per extended frame (-1: none, the run chooses)."""
    acts, stys = [], []
    for seg, c in zip(segments, counts):
        a = -1 if seg.action is None else pipe.label_index(seg.action)
        st = -1 if seg.style is None else pipe.style_index(seg.style)
        acts += [a] * int(c)
        stys += [st] * int(c)
    acts = (acts + [acts[-1]] * take_frames)[:take_frames]
    stys = (stys + [stys[-1]] * take_frames)[:take_frames]
    before, after = offset, ext - offset - take_frames
    actions = np.array([acts[0]] * before + acts + [acts[-1]] * after, dtype=np.int64)
    styles = np.array([stys[0]] * before + stys + [stys[-1]] * after, dtype=np.int64)
    return actions, styles


def _name(names: list[str], index: int) -> Optional[str]:
    return None if index < 0 else names[int(index)]


def _middle_of_new(fixed: np.ndarray, s: int) -> int:
    free = np.flatnonzero(~fixed)
    return s + (int(free[len(free) // 2]) if len(free) else len(fixed) // 2)


def _origin(plan: _Plan, s: int, fixed: np.ndarray, edit_frame: Optional[np.ndarray]) -> np.ndarray:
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


def _take_floor(x: np.ndarray, feet: Sequence[int]) -> np.ndarray:
    """(n,) floor of motions (n, T, J, 3): the 10th percentile over frames of the lowest foot joint."""
    return np.percentile(x[:, :, list(feet), 1].min(axis=2), 10, axis=1)


def _place(plan: _Plan, s: int, new: np.ndarray, win: np.ndarray, fixed: np.ndarray, origin, ramp: int) -> None:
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
        plan.floor = _take_floor(placed if not fixed.any() else plan.pos[:, s : s + W][:, fixed], plan.feet)
    placed[..., 1] += (plan.floor - _take_floor(placed, plan.feet))[:, None, None]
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


def _decoder(pipe: Any):
    """Normalised latents -> decoded joints (n, window, J, 3), differentiable (for guidance)."""

    def decode(z: torch.Tensor) -> torch.Tensor:
        zz = pipe.stats.denormalize(z)
        if pipe.config["stage2"]["snap_to_codebook"]:
            zz = pipe.vqvae.quantize(zz)[0]
        return pipe.vqvae.decode(zz)

    return decode


__all__ = [
    "LongTake",
    "MAX_SECONDS",
    "Segment",
    "check_seconds",
    "encoder_context",
    "fit_to_kept",
    "generate",
    "parse_sequence",
]
