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
fixed: the encoder sees that far (measured once per pipeline,
:func:`~flowkit_motion.method.long_windows.encoder_context`),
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
  rigidly onto the clip's kept joints, which it takes
  (:func:`~flowkit_motion.method.long_windows.fit_to_kept`): guidance
  alone leaves them metres off on the shipped model. The rest is new.

Memory is flat in length: one window of latents at a time, no attention across windows.
The segments are read and checked in :mod:`~flowkit_motion.method.long_segments`, each
window is prepared and placed back by :mod:`~flowkit_motion.method.long_windows`.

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
from flowkit_motion.data.skeletons import foot_joints
from flowkit_motion.method.long_segments import MAX_SECONDS, Segment, frame_conditions, segment_frames, take_segments
from flowkit_motion.method.long_windows import (
    TakePlan,
    decoder_space,
    encoder_context,
    fill_free,
    fit_to_kept,
    held_tokens,
    model_heading,
    place_window,
    take_floor,
    turned,
    window_origin,
)
from flowkit_motion.method.stage2 import sampler_for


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
    segments = take_segments(pipe, seconds, sequence, label, style, edit, fps)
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
    counts = segment_frames(segments, fps)
    take_frames = int(sum(counts)) if edit is None else len(edit)
    if take_frames < 2:
        raise ValueError(f"--seconds: {total:g} s is under two frames at {fps:g} fps")
    head = None if start is None else np.asarray(start, dtype=np.float32)[-overlap:]
    tail = None if end is None else np.asarray(end, dtype=np.float32)[:overlap]
    plan = TakePlan(n, take_frames, head, tail, J, list(foot_joints(pipe.skeleton)))
    if edit is not None:  # the edited clip's floor
        plan.floor = np.full(n, take_floor(np.asarray(edit, dtype=np.float32)[None], plan.feet)[0])
    ext = max(plan.length, W)
    if ext > plan.length:  # a take shorter than a window: free frames past its end, cropped after
        pos = np.zeros((n, ext, J, 3), dtype=np.float32)
        fixed = np.zeros(ext, dtype=bool)
        given = np.zeros(ext, dtype=bool)
        pos[:, : plan.length], fixed[: plan.length], given[: plan.length] = plan.pos, plan.fixed, plan.given
        plan.given = given
        plan.pos, plan.fixed = pos, fixed
    actions, styles = frame_conditions(pipe, segments, counts, take_frames, plan.offset, ext)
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
        origin = window_origin(plan, s, fixed, None if edit is None else clip[s])
        world = plan.pos[:, s : s + W] - origin
        first = plan.pos[:, s] if fixed[0] else (None if edit is None else np.broadcast_to(clip[s], (n, J, 3)))
        turn = np.zeros(n) if first is None else heading - np.array([facing_angle(p, pipe.skeleton) for p in first])
        win = turned(world, turn)
        known = None
        if edit is not None:
            mask = np.repeat(keep_mask[s : s + W, :, None], 3, axis=2) | fixed[:, None, None]
            values = np.where(fixed[None, :, None, None], win, turned(clip[None, s : s + W] - origin, turn))
            known = Known(
                torch.as_tensor(np.broadcast_to(values, win.shape).copy()),
                torch.as_tensor(np.broadcast_to(mask, win.shape).copy()),
                space=decoder_space(pipe),
            )
        elif fixed.any():
            held = held_tokens(fixed, per, context)
            if held.any():
                z = pipe.encode(fill_free(win, fixed))
                mask = torch.as_tensor(held)[None, :, None].expand_as(z)
                known = Known(z, mask)
                if regenerate:  # drawn frames the held tokens do not cover are drawn again, in step with them
                    fixed = np.repeat(held, per) | plan.given[s : s + W]
            else:  # too few fixed frames to determine a token: guide the decoded frames towards them
                mask = np.broadcast_to(fixed[None, :, None, None], win.shape).copy()
                known = Known(torch.as_tensor(win.copy()), torch.as_tensor(mask), space=decoder_space(pipe))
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
        new = turned(pipe.decode(result.samples), -turn)
        place_window(plan, s, new, world, fixed, origin, ramp)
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


def _name(names: list[str], index: int) -> Optional[str]:
    return None if index < 0 else names[int(index)]


def _middle_of_new(fixed: np.ndarray, s: int) -> int:
    free = np.flatnonzero(~fixed)
    return s + (int(free[len(free) // 2]) if len(free) else len(fixed) // 2)


__all__ = ["LongTake", "generate"]
