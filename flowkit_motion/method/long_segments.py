"""The segments of a long take (:mod:`flowkit_motion.method.long`): parsed, checked, per frame.

A take is a sequence of :class:`Segment` (action, seconds, style), given as text
(``"walk:4,run:3:elderly"``, :func:`parse_sequence`) or built from ``seconds`` / ``label``
/ ``style``; :func:`frame_conditions` gives every frame of the take its action and style.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Optional, Sequence

import numpy as np

MAX_SECONDS = 600.0  # the default limit on a take's length (--max-seconds)


@dataclass(frozen=True)
class Segment:
    """One part of a sequence: an action (name or None), its length and an optional style."""

    action: Optional[str]
    seconds: float
    style: Optional[str] = None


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


def segment_frames(segments: Sequence[Segment], fps: float) -> list[int]:
    """Frame counts of the segments; the rounding error of each end goes to the next."""
    ends = np.round(np.cumsum([s.seconds for s in segments]) * fps).astype(int)
    return list(np.diff(np.concatenate([[0], ends])))


def take_segments(pipe, seconds, sequence, label, style, edit, fps) -> list[Segment]:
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


def frame_conditions(pipe, segments, counts, take_frames, offset, ext) -> tuple[np.ndarray, np.ndarray]:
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


# the other functions are parts of flowkit_motion.method.long.generate
__all__ = [
    "MAX_SECONDS",
    "Segment",
    "check_seconds",
    "parse_sequence",
]
