"""BVH reading (any hierarchy, any channel order) with forward kinematics.

We own this reader: it is numpy, vectorised over frames, about 7 ms of CPU per
Bandai-Namco clip with resampling, and it implements the two points where BVH readers
disagree in the way these files need (position channels on every joint; errors that
name the line). What the channels mean is in :mod:`flowkit_motion.data.bvh.motion`;
``scale`` multiplies every length in the file (the default 0.01 turns centimetres,
as in Bandai-Namco and most mocap BVH, into metres).
"""

from __future__ import annotations

import io
import os
import re
import warnings
from pathlib import Path
from typing import BinaryIO, List, Sequence, Tuple, Union

import numpy as np

from flowkit_motion.data.kinematics import forward_kinematics
from flowkit_motion.data.motion import CHANNELS, FPS_RANGE, Motion, channel_rotations, channel_translations

__all__ = ["read_bvh", "parse_bvh", "brief_list", "EXAMPLE"]


def brief_list(items: Sequence, noun: str = "items", limit: int = 8) -> str:
    """Comma-separated items, cut after ``limit`` so a message stays one readable line.

    Example:
        >>> brief_list([f"j{i}" for i in range(10000)], "joints", limit=3)
        'j0, j1, j2 ... and 9,997 more joints'
    """
    items = [str(i) for i in items]
    if len(items) <= limit:
        return ", ".join(items)
    return ", ".join(items[:limit]) + f" ... and {len(items) - limit:,} more {noun}"


# a two-joint file with an End Site (the docstring examples read it)
EXAMPLE = """HIERARCHY
ROOT a
{
  OFFSET 0 0 0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
  JOINT b
  {
    OFFSET 0 0 10
    CHANNELS 3 Zrotation Xrotation Yrotation
    End Site
    {
      OFFSET 0 5 0
    }
  }
}
MOTION
Frames: 1
Frame Time: 0.05
1 2 3 0 90 0 0 0 0
"""


def _err(src: str, line: int, msg: str) -> ValueError:
    return ValueError(f"{src}: line {line}: {msg}")


def _to_float(tok: str, src: str, line: int, what: str) -> float:
    try:
        v = float(tok)
    except ValueError:
        raise _err(src, line, f"non-numeric {what} {tok[:40]!r}") from None
    if not np.isfinite(v):
        raise _err(src, line, f"non-finite {what} {tok!r}")
    return v


_BLOCK = 1 << 20  # bytes of MOTION data parsed at a time: bounds the text held in memory
_MAX_HIERARCHY_LINE = 1 << 20  # bytes: a hierarchy line is a keyword and a few numbers
_FK_CHUNK = 2048  # frames per forward-kinematics pass: bounds the temporaries


def _decode(raw: bytes, src: str, line: int) -> str:
    if b"\x00" in raw:
        raise _err(src, line, "NUL byte in text")
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError:
        raise _err(src, line, "not UTF-8/ASCII text") from None


def parse_bvh(
    text: str, source: str = "<string>", scale: float = 0.01, include_end_sites: bool = False, strict: bool = False
) -> Motion:
    """Parse BVH text into a :class:`Motion` (see :func:`read_bvh`)."""
    if "\r" in text and "\n" not in text:
        text = text.replace("\r", "\n")  # old Mac line ends: one line per CR
    return _parse_stream(
        io.BytesIO(text.encode("utf-8")), str(source), scale, include_end_sites, strict, size_hint=len(text)
    )


def _parse_stream(
    fh: BinaryIO, src: str, scale: float, include_end_sites: bool, strict: bool, size_hint: int
) -> Motion:
    """The parser behind :func:`read_bvh` and :func:`parse_bvh`.

    The HIERARCHY is tokenised line by line; the MOTION section is read in blocks of
    ``_BLOCK`` bytes straight into a preallocated float64 table, so the peak memory is the
    table plus the FK arrays, never the text split into Python strings.
    """
    if not (isinstance(scale, (int, float)) and np.isfinite(scale) and scale > 0):
        raise ValueError(f"scale: expected a positive finite number, got {scale!r}")
    # ---- hierarchy: tokens with their line numbers
    toks: List[Tuple[str, int]] = []
    lineno = 0
    found_motion = False
    while True:
        raw = fh.readline(_MAX_HIERARCHY_LINE + 1)
        if not raw:
            break
        lineno += 1
        if len(raw) > _MAX_HIERARCHY_LINE:
            raise _err(src, lineno, f"a HIERARCHY line longer than {_MAX_HIERARCHY_LINE:,} bytes (not a BVH file?)")
        s = _decode(raw, src, lineno).strip()
        if s.upper() == "MOTION":
            found_motion = True
            break
        toks.extend((t, lineno) for t in s.split())
    if not found_motion:
        raise _err(src, max(lineno, 1), "no MOTION section (truncated file?)")
    motion_line = lineno  # 1-based line of MOTION
    if not toks or toks[0][0].upper() != "HIERARCHY":
        raise _err(src, toks[0][1] if toks else 1, "file must start with HIERARCHY")
    names, parents, offsets, channels, end_sites = _parse_hierarchy(toks, src, scale, motion_line)

    # ---- motion header
    def header(key: str, pattern: str) -> str:
        nonlocal lineno
        raw_ = fh.readline()
        if not raw_:
            raise _err(src, lineno, f"missing '{key}' line (truncated file?)")
        lineno += 1
        s_ = _decode(raw_, src, lineno).strip()
        m = re.match(pattern, s_, flags=re.IGNORECASE)
        if not m:
            raise _err(src, lineno, f"expected '{key} <value>', got {s_[:40]!r}")
        return m.group(1)

    fr = header("Frames:", r"frames\s*:\s*(\S+)$")
    try:
        num_frames = int(fr)
    except ValueError:
        raise _err(src, lineno, f"non-integer frame count {fr[:40]!r}") from None
    if num_frames <= 0:
        raise _err(src, lineno, f"zero frames (Frames: {num_frames})")
    ft = header("Frame Time:", r"frame\s+time\s*:\s*(\S+)$")
    frame_time = _to_float(ft, src, lineno, "Frame Time")
    lo, hi = FPS_RANGE
    if not 1.0 / hi <= frame_time <= 1.0 / lo:
        raise _err(src, lineno, f"Frame Time must be in [{1.0 / hi:g}, {1.0 / lo:g}] seconds, got {frame_time}")
    first = lineno + 1  # 1-based line of the first data line
    num_ch = sum(len(c) for c in channels)
    values = _read_table(fh, src, first, num_ch, num_frames, size_hint, strict)
    found = values.shape[0]
    if found != num_frames:
        msg = f"frame-count mismatch: header says {num_frames} frames, found {found} data lines"
        if strict or found == 0:
            raise _err(src, first + min(found, num_frames), msg)
        warnings.warn(f"{src}: {msg}; reading the {found} frames present (strict=True refuses)", stacklevel=3)
    fps = 1.0 / frame_time
    if round(fps) > 0 and abs(fps - round(fps)) < 1e-4 * fps:
        fps = float(round(fps))  # "Frame Time: 0.0333333" means 30 fps, not 30.00003
    motion = _build_motion(values, names, parents, offsets, channels, end_sites, fps, scale, src, include_end_sites)
    ok = np.isfinite(motion.positions).reshape(found, -1).all(axis=1)
    if not ok.all():  # finite but huge values can overflow in FK
        raise _err(src, first + int(np.argmin(ok)), "values overflow to inf in forward kinematics")
    return motion


def _parse_hierarchy(toks: List[Tuple[str, int]], src: str, scale: float, motion_line: int):
    names: List[str] = []
    parents: List[int] = []
    offsets: List[List[float]] = []
    channels: List[Tuple[str, ...]] = []
    end_sites: List[Tuple[int, np.ndarray]] = []
    pos = 1
    n = len(toks)

    def need(k: int) -> None:
        if pos + k > n:
            raise _err(src, toks[-1][1], "unexpected end of HIERARCHY (truncated file?)")

    def expect(word: str) -> None:
        nonlocal pos
        need(1)
        t, ln_ = toks[pos]
        if t.upper() != word.upper():
            raise _err(src, ln_, f"expected {word!r}, got {t[:40]!r}")
        pos += 1

    def read_offset() -> List[float]:
        nonlocal pos
        expect("OFFSET")
        need(3)
        vals = [_to_float(toks[pos + k][0], src, toks[pos + k][1], "OFFSET value") for k in range(3)]
        pos += 3
        return [v * scale for v in vals]

    # iterative parse with an explicit stack of joint indices (any depth, no recursion limit)
    stack: List[int] = []
    while pos < n:
        t, ln_ = toks[pos]
        tu = t.upper()
        if tu in ("ROOT", "JOINT"):
            if tu == "ROOT" and stack:
                raise _err(src, ln_, "ROOT inside another joint")
            if tu == "JOINT" and not stack:
                raise _err(src, ln_, "JOINT outside any ROOT")
            need(2)
            name = toks[pos + 1][0]
            pos += 2
            expect("{")
            off = read_offset()
            expect("CHANNELS")
            need(1)
            cnt_tok, cnt_line = toks[pos]
            try:
                cnt = int(cnt_tok)
            except ValueError:
                raise _err(src, cnt_line, f"non-numeric channel count {cnt_tok[:40]!r}") from None
            if cnt < 0 or cnt > 6:
                raise _err(src, cnt_line, f"channel count must be 0..6, got {cnt}")
            pos += 1
            need(cnt)
            chans = []
            for k in range(cnt):
                c, cl = toks[pos + k]
                if c.lower() not in CHANNELS:
                    raise _err(src, cl, f"unknown channel name {c[:40]!r}")
                chans.append(c)
            if len({c.lower() for c in chans}) != len(chans):
                raise _err(src, cnt_line, f"repeated channel in {chans}")
            pos += cnt
            names.append(name)
            parents.append(stack[-1] if stack else -1)
            offsets.append(off)
            channels.append(tuple(chans))
            stack.append(len(names) - 1)
        elif tu == "END":
            if not stack:
                raise _err(src, ln_, "End Site outside any joint")
            need(2)
            if toks[pos + 1][0].upper() != "SITE":
                raise _err(src, toks[pos + 1][1], f"expected 'Site', got {toks[pos + 1][0][:40]!r}")
            pos += 2
            expect("{")
            off = read_offset()
            expect("}")
            end_sites.append((stack[-1], np.asarray(off)))
        elif tu == "}":
            if not stack:
                raise _err(src, ln_, "unbalanced '}'")
            stack.pop()
            pos += 1
        else:
            raise _err(src, ln_, f"unexpected token {t[:40]!r} in HIERARCHY")
    if stack:
        raise _err(src, motion_line, "HIERARCHY not closed before MOTION (missing '}')")
    if not names:
        raise _err(src, motion_line, "no joints in HIERARCHY")
    return names, parents, offsets, channels, end_sites


def _read_table(
    fh: BinaryIO, src: str, first: int, num_ch: int, num_frames: int, size_hint: int, strict: bool
) -> np.ndarray:
    """The MOTION values (rows, num_ch) float64, checked line by line without tokenising in Python."""
    # never preallocate more rows than the bytes left could hold ("Frames: 10**12" must not allocate)
    cap = min(num_frames, size_hint // max(2 * num_ch, 1) + 1) if num_ch else num_frames
    table = np.empty((cap, num_ch))
    extra: List[np.ndarray] = []
    rows = 0  # data lines read
    line = first  # 1-based line number of the next line
    blank_at = 0  # first blank line seen (legal only if nothing follows)
    tail = b""
    # a data line holds num_ch numbers: generously 64 bytes each (a 200 MB single line was
    # otherwise gathered and parsed whole, at 846 MB of memory)
    max_line = 64 * max(num_ch, 1) + 256
    while True:
        chunk = fh.read(_BLOCK)
        data = tail + chunk
        if chunk:
            cut = data.rfind(b"\n") + 1
            if cut == 0:
                if len(data) > max_line:
                    raise _err(src, line, f"a MOTION line longer than {max_line:,} bytes for {num_ch} values")
                tail = data
                continue
            block, tail = data[:cut], data[cut:]
        else:
            block, tail = data, b""
        if block:
            lines = block.split(b"\n")
            if block.endswith(b"\n"):
                lines.pop()
            keep = []
            for k, ln in enumerate(lines):
                if ln.strip():
                    if blank_at:
                        raise _err(src, blank_at, f"expected {num_ch} values, got 0")
                    keep.append(ln)
                elif not blank_at:
                    blank_at = line + k
            nk = len(keep)
            if nk:
                vals = _block_values(keep, src, line, num_ch)
                take = max(0, min(nk, cap - rows))
                table[rows : rows + take] = vals[:take]
                if take < nk:
                    extra.append(vals[take:])
                rows += nk
            line += len(lines)
        if not chunk:
            break
    if extra:
        return np.concatenate([table[:cap]] + extra)
    return table[:rows] if rows < cap else table


def _block_values(lines: List[bytes], src: str, line0: int, num_ch: int) -> np.ndarray:
    """(len(lines), num_ch) values of consecutive non-blank data lines (line0: first's number).

    Fast path: numpy parses the joined block; every line must hold exactly ``num_ch``
    tokens (checked by counting tokens per line). Any failure re-reads the block
    token by token to name the first bad line.
    """
    n = len(lines)
    counts_ok = all(len(ln.split()) == num_ch for ln in lines)
    vals = None
    if counts_ok:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # numpy warns (and stops) on unparsable text
            try:
                vals = np.fromstring(b" ".join(lines), dtype=np.float64, sep=" ")
            except ValueError:
                vals = None
        if vals is not None and vals.size != n * num_ch:
            vals = None
    if vals is None or not np.isfinite(vals).all():
        # slow path, only to name the line; line numbers count blank lines too, so recompute them
        for k, ln in enumerate(lines):
            toks = _decode(ln, src, line0 + k).split()
            if len(toks) != num_ch:
                raise _err(src, line0 + k, f"expected {num_ch} values, got {len(toks)}")
            for tok in toks:
                _to_float(tok, src, line0 + k, "value")
        raise _err(src, line0, "unreadable values")  # pragma: no cover - the loop above names the line
    return vals.reshape(n, num_ch)


def _build_motion(values, names, parents, offsets, channels, end_sites, fps, scale, src, include_end_sites) -> Motion:
    T = values.shape[0]
    J = len(names)
    es = list(end_sites) if include_end_sites else []
    E = len(es)
    par = np.concatenate([np.asarray(parents, dtype=np.int64), np.asarray([p for p, _ in es], dtype=np.int64)])
    off = np.asarray(offsets, dtype=np.float64).reshape(J, 3)
    if E:
        off = np.concatenate([off, np.stack([o for _, o in es])])
    glob_p = np.empty((T, J + E, 3))
    # frames in chunks, local rotations and translations rebuilt per chunk: the Motion keeps
    # only the raw table and the positions (both on demand: local_rotations/local_translations)
    for s in range(0, T, _FK_CHUNK):
        v = values[s : s + _FK_CHUNK]
        glob_p[s : s + _FK_CHUNK] = forward_kinematics(
            channel_rotations(v, channels, J + E), channel_translations(v, off, channels, scale), par
        )[1]
    return Motion(
        positions=glob_p,
        fps=float(fps),
        joint_names=list(names) + [f"{names[p]}_end" for p, _ in es],
        parents=par,
        offsets=off,
        rotations=None,
        channels=list(channels) + [()] * E,
        channel_values=values,
        end_sites=list(end_sites),
        source=src,
        scale=scale,
    )


def read_bvh(
    path: Union[str, os.PathLike], scale: float = 0.01, include_end_sites: bool = False, strict: bool = False
) -> Motion:
    """Read a BVH file and run forward kinematics.

    Args:
        path: the .bvh file.
        scale: factor applied to every length (0.01: centimetres -> metres).
        include_end_sites: append End Sites as extra joints.
        strict: refuse a file whose ``Frames:`` header disagrees with its data lines
            (default: read the lines present and warn, naming the file and both counts).
    Returns:
        :class:`Motion` with world positions (T, J, 3).
    Raises:
        ValueError naming the file and line for malformed input.

    Example:
        >>> m = read_bvh("clip.bvh")            # doctest: +SKIP
        >>> m.positions.shape, m.fps             # doctest: +SKIP
        ((T, J, 3), 30.0)
    """
    p = Path(path)
    with open(p, "rb") as fh:
        head = fh.read(1 << 16)
        if b"\r" in head and b"\n" not in head:  # old Mac line ends: small files only, read whole
            return parse_bvh(
                _decode(head + fh.read(), str(p), 1),
                source=str(p),
                scale=scale,
                include_end_sites=include_end_sites,
                strict=strict,
            )
        fh.seek(0)
        return _parse_stream(fh, str(p), scale, include_end_sites, strict, size_hint=p.stat().st_size)
