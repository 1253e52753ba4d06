"""BVH reading (any hierarchy, any channel order) with forward kinematics, and writing.

We own this reader: it is numpy, vectorised over frames, about 7 ms of CPU per
Bandai-Namco clip with resampling, and it implements the two points where BVH readers
disagree in the way these files need (position channels on every joint; errors that
name the line).

Semantics (documented in docs/motion-data.md):
- Position channels REPLACE the OFFSET translation on the axes they name, on any joint
  (Bandai-Namco puts 6 channels on every joint; their position values equal the OFFSET
  except on the root, where they carry the root motion).
- ``Zrotation Xrotation Yrotation`` means ``R_local = Rz @ Rx @ Ry`` (degrees); any order
  and any subset of rotation channels is accepted.
- End Sites are NOT joints by default (``include_end_sites=True`` appends them as joints
  named ``<parent>_end``); their offsets are kept in ``Motion.end_sites``.
- ``scale`` multiplies every length in the file; the default 0.01 turns centimetres
  (Bandai-Namco, most mocap BVH) into metres.
"""

from __future__ import annotations

import io
import os
import re
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import BinaryIO, List, Optional, Sequence, Tuple, Union

import numpy as np

from flowkit.fileio import atomic_write_text
from flowkit_motion.data.rotations import euler_to_matrix, kabsch, matrix_to_euler, minimal_rotation

__all__ = [
    "Motion",
    "read_bvh",
    "parse_bvh",
    "write_bvh",
    "positions_to_rotations",
    "forward_kinematics",
    "resample_motion",
    "brief_list",
]

_CHANNELS = {
    "xposition": ("pos", 0),
    "yposition": ("pos", 1),
    "zposition": ("pos", 2),
    "xrotation": ("rot", "X"),
    "yrotation": ("rot", "Y"),
    "zrotation": ("rot", "Z"),
}
_CANON = {
    "xposition": "Xposition",
    "yposition": "Yposition",
    "zposition": "Zposition",
    "xrotation": "Xrotation",
    "yrotation": "Yrotation",
    "zrotation": "Zrotation",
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
            >>> m = parse_bvh(_EXAMPLE, scale=1.0)
            >>> m.local_rotations()[0, 0].round(6).tolist()
            [[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]]
        """
        if self.rotations is not None:
            return self.rotations
        if self.channel_values is None:
            raise ValueError("motion: has neither rotations nor channel values")
        return _local_rotations(self.channel_values, self.channels, len(self.joint_names))

    def local_translations(self) -> np.ndarray:
        """(T, J, 3) translations FK used: ``translations`` when set, else rebuilt from the
        OFFSETs and the position channels of ``channel_values`` (a parsed file keeps only
        the raw table, which halves its memory).

        Example:
            >>> m = parse_bvh(_EXAMPLE, scale=1.0)
            >>> m.local_translations()[0].tolist()
            [[1.0, 2.0, 3.0], [0.0, 0.0, 10.0]]
        """
        if self.translations is not None:
            return self.translations
        if self.channel_values is None:
            raise ValueError("motion: has neither translations nor channel values")
        return _local_translations(self.channel_values, self.offsets, self.channels, self.scale)

    @property
    def num_frames(self) -> int:
        return int(self.positions.shape[0])

    @property
    def num_joints(self) -> int:
        return int(self.positions.shape[1])

    def skeleton(self, name: str = ""):
        """An ad-hoc :class:`Skeleton` of this file's hierarchy (every bone its own chain)."""
        from flowkit_motion.data.skeletons import Skeleton

        par = [int(p) for p in self.parents]
        chains = tuple((p, j) for j, p in enumerate(par) if p >= 0)
        return Skeleton(
            name=name or Path(self.source).stem,
            joint_names=tuple(self.joint_names),
            parents=tuple(par),
            chains=chains,
            rest_offsets=tuple(map(tuple, self.offsets.tolist())),
        )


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


_EXAMPLE = """HIERARCHY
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
        raw = fh.readline()
        if not raw:
            break
        lineno += 1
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
    if frame_time <= 0:
        raise _err(src, lineno, f"Frame Time must be positive, got {frame_time}")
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
                if c.lower() not in _CHANNELS:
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
    while True:
        chunk = fh.read(_BLOCK)
        data = tail + chunk
        if chunk:
            cut = data.rfind(b"\n") + 1
            if cut == 0:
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


def _local_translations(values: np.ndarray, offsets: np.ndarray, channels, scale: float) -> np.ndarray:
    """(T, J, 3) translation of each joint in its parent's frame: the OFFSET, with position
    channels replacing the axes they name (joints past ``channels`` keep their offset)."""
    trans = np.empty((values.shape[0],) + offsets.shape)
    trans[:] = offsets
    col = 0
    for j, chans in enumerate(channels):
        for c in chans:
            kind, ax = _CHANNELS[c.lower()]
            if kind == "pos":
                trans[:, j, ax] = values[:, col] * scale
            col += 1
    return trans


def _local_rotations(values: np.ndarray, channels, num_joints: int) -> np.ndarray:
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
            kind, ax = _CHANNELS[c.lower()]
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
            _local_rotations(v, channels, J + E), _local_translations(v, off, channels, scale), par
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


def forward_kinematics(
    local_rot: np.ndarray, local_trans: np.ndarray, parents: np.ndarray
) -> Tuple[np.ndarray, np.ndarray]:
    """World rotations and positions from local ones.

    Args:
        local_rot: (T, J, 3, 3); local_trans: (T, J, 3) translation of each joint in its
            parent's frame (the root's is its world position); parents: (J,), parents first.
    Returns:
        (global rotations (T, J, 3, 3), global positions (T, J, 3)).
    """
    T, J = local_rot.shape[:2]
    gr = np.empty_like(local_rot)
    gp = np.empty((T, J, 3))
    for j in range(J):
        p = int(parents[j])
        if p < 0:
            gr[:, j] = local_rot[:, j]
            gp[:, j] = local_trans[:, j]
        else:
            if p >= j:
                raise ValueError(f"parents: joint {j} has parent {p}; parents must come first")
            gr[:, j] = gr[:, p] @ local_rot[:, j]
            gp[:, j] = gp[:, p] + np.einsum("tij,tj->ti", gr[:, p], local_trans[:, j])
    return gr, gp


def _slerp(q0: np.ndarray, q1: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Shortest-path slerp of unit quaternions (..., 4), weight w broadcast on (...)."""
    dot = np.sum(q0 * q1, axis=-1)
    q1 = np.where(dot[..., None] < 0, -q1, q1)
    dot = np.clip(np.abs(dot), -1.0, 1.0)
    theta = np.arccos(dot)
    sin = np.sin(theta)
    small = sin < 1e-6
    safe = np.where(small, 1.0, sin)
    w0 = np.where(small, 1.0 - w, np.sin((1.0 - w) * theta) / safe)
    w1 = np.where(small, w, np.sin(w * theta) / safe)
    q = w0[..., None] * q0 + w1[..., None] * q1
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def resample_motion(motion: Motion, fps: float) -> Motion:
    """Resample a BVH motion in joint space: slerp of local rotations, linear local
    translations, then FK, at t = k / fps (k = 0 .. last with t <= (T - 1) / src_fps).

    Unlike interpolating world positions, this keeps every bone at its length (linear
    interpolation of positions shortens fast-moving bones: up to 13 mm on Bandai hands).

    Example:
        >>> m20 = resample_motion(read_bvh("clip.bvh"), 20)  # doctest: +SKIP
    """
    from scipy.spatial.transform import Rotation

    if motion.channel_values is None and (motion.rotations is None or motion.translations is None):
        raise ValueError("motion: needs local rotations and translations (a Motion read from BVH)")
    if not (np.isfinite(fps) and fps > 0):
        raise ValueError(f"fps: expected a positive number, got {fps!r}")
    T, J = motion.positions.shape[:2]
    src = motion.fps
    if T == 1 or fps == src:
        return motion
    n = int(np.floor((T - 1) * fps / src + 1e-9)) + 1
    u = np.arange(n) * (src / fps)
    i0 = np.minimum(np.floor(u + 1e-9).astype(np.int64), T - 1)
    i1 = np.minimum(i0 + 1, T - 1)
    w = u - i0
    q = Rotation.from_matrix(motion.local_rotations().reshape(-1, 3, 3)).as_quat().reshape(T, J, 4)
    qi = _slerp(q[i0], q[i1], np.broadcast_to(w[:, None], (n, J)))
    rots = Rotation.from_quat(qi.reshape(-1, 4)).as_matrix().reshape(n, J, 3, 3)
    tr = motion.local_translations()
    trans = (1.0 - w)[:, None, None] * tr[i0] + w[:, None, None] * tr[i1]
    _, pos = forward_kinematics(rots, trans, motion.parents)
    return Motion(
        positions=pos,
        fps=float(fps),
        joint_names=list(motion.joint_names),
        parents=motion.parents,
        offsets=motion.offsets,
        rotations=rots,
        channels=list(motion.channels),
        channel_values=None,
        end_sites=list(motion.end_sites),
        source=motion.source,
        translations=trans,
        scale=motion.scale,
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


# ------------------------------------------------------------------------------------ writer


def _children(parents: np.ndarray) -> List[List[int]]:
    ch: List[List[int]] = [[] for _ in range(len(parents))]
    for j, p in enumerate(parents):
        if p >= 0:
            ch[int(p)].append(j)
    return ch


def positions_to_rotations(positions: np.ndarray, parents: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """Local rotations that make FK with ``offsets`` reproduce the bone directions.

    Per-bone alignment against the rest pose, parents first:
    - one child: global rotation = minimal rotation taking the parent-rotated rest bone
      onto the current bone, times the parent's global rotation (twist inherited from the
      parent, so it is stable over time and never flips);
    - several children whose rest offsets span a plane: Kabsch fit of all child bones
      (the twist then comes from the sibling frame, e.g. hips from the two legs);
    - leaves: the parent's rotation (local identity).

    Args:
        positions: (T, J, 3); parents: (J,); offsets: (J, 3) rest offsets.
    Returns:
        (T, J, 3, 3) local rotation matrices.
    """
    pos = np.asarray(positions, np.float64)
    T, J = pos.shape[:2]
    ch = _children(parents)
    glob = np.empty((T, J, 3, 3))
    local = np.empty((T, J, 3, 3))
    eye = np.broadcast_to(np.eye(3), (T, 3, 3))
    for j in range(J):
        p = int(parents[j])
        gp = eye if p < 0 else glob[:, p]
        kids = [c for c in ch[j] if np.linalg.norm(offsets[c]) > 1e-9]
        if not kids:
            g = gp
        else:
            src = np.stack([offsets[c] for c in kids])  # (K, 3)
            dst = np.stack([pos[:, c] - pos[:, j] for c in kids], axis=1)  # (T, K, 3)
            rank = np.linalg.matrix_rank(src, tol=1e-6 * max(1.0, np.abs(src).max())) if len(kids) > 1 else 1
            if rank >= 2:
                g = kabsch(np.broadcast_to(src, dst.shape), dst)
            else:
                # collinear children: align their mean direction
                rest = np.einsum("tij,j->ti", gp, src.mean(0))
                g = minimal_rotation(rest, dst.mean(1)) @ gp
        glob[:, j] = g
        local[:, j] = np.swapaxes(gp, -1, -2) @ g
    return local


def write_bvh(
    path: Union[str, os.PathLike],
    positions: np.ndarray,
    skeleton,
    fps: float,
    offsets: Optional[np.ndarray] = None,
    order: str = "ZXY",
    units_per_metre: float = 100.0,
    rotations: Optional[np.ndarray] = None,
) -> Path:
    """Export xyz joint positions of a known skeleton as BVH (atomic write).

    The root gets 6 channels (``Xposition Yposition Zposition`` + rotations), every other
    joint 3 rotation channels in ``order``. Rest offsets: ``offsets`` if given, else the
    skeleton's rest directions scaled to the clip's mean bone lengths, else frame 0 of the
    clip (so frame 0 then has identity local rotations). Bones of constant length come back
    exactly; varying lengths (generated motion) are made rigid at their mean length.

    Args:
        path: output .bvh; positions: (T, J, 3) metres; skeleton: a Skeleton or its name;
        fps: frame rate; offsets: optional (J, 3) rest offsets in metres; order: rotation
        channel order; units_per_metre: 100 writes centimetres (read back with scale=0.01);
        rotations: optional (T, J, 3, 3) local rotations (a body decoder's own) written as
        they are instead of the ones inverse kinematics fits to ``positions`` (needs
        ``offsets``, the rest offsets they turn into ``positions``; the root's position
        channels still come from ``positions``).
    Returns:
        the written path.

    Example:
        >>> write_bvh("out.bvh", samples.positions[0], "bandai-namco-2", fps=20)  # doctest: +SKIP
    """
    from flowkit_motion.data.skeletons import Skeleton, get_skeleton

    skel = get_skeleton(skeleton) if isinstance(skeleton, str) else skeleton
    if not isinstance(skel, Skeleton):
        raise TypeError(f"skeleton: expected a Skeleton or a name, got {type(skeleton).__name__}")
    pos = np.asarray(positions, dtype=np.float64)
    J = len(skel.joint_names)
    if pos.ndim != 3 or pos.shape[1:] != (J, 3) or pos.shape[0] < 1:
        raise ValueError(f"positions: expected (T, {J}, 3) for skeleton {skel.name!r}, got {tuple(pos.shape)}")
    if not np.isfinite(pos).all():
        raise ValueError("positions: contains NaN or inf")
    if not (np.isfinite(fps) and fps > 0):
        raise ValueError(f"fps: expected a positive number, got {fps!r}")
    if len(order) != 3 or set(order.upper()) != {"X", "Y", "Z"}:
        raise ValueError(f"order: expected a permutation of 'XYZ', got {order!r}")
    order = order.upper()
    par = np.asarray(skel.parents, dtype=np.int64)
    bones = pos - np.where(par[None, :, None] >= 0, pos[:, np.maximum(par, 0)], pos)  # root bone = 0
    if offsets is not None:
        off = np.array(offsets, dtype=np.float64)  # a copy: the root entry is zeroed below
        if off.shape != (J, 3):
            raise ValueError(f"offsets: expected ({J}, 3), got {off.shape}")
    elif skel.rest_offsets is not None:
        dirs = np.asarray(skel.rest_offsets, dtype=np.float64)
        norm = np.linalg.norm(dirs, axis=-1, keepdims=True)
        lengths = np.linalg.norm(bones, axis=-1).mean(0)[:, None]
        off = np.where(norm > 1e-12, dirs / np.where(norm > 1e-12, norm, 1.0), 0.0) * lengths
    else:
        off = bones[0].copy()
    # a given root OFFSET is only a placement (the root's position channels replace it):
    # written as given so the hierarchy is the caller's, and left out of the rotation fit
    header_off = off.copy() if offsets is not None else None
    off[par < 0] = 0.0
    if rotations is None:
        local = positions_to_rotations(pos, par, off)
    else:
        if offsets is None:
            raise ValueError("rotations: need offsets= (the rest offsets the rotations are relative to)")
        local = np.asarray(rotations, dtype=np.float64)
        if local.shape != (pos.shape[0], J, 3, 3) or not np.isfinite(local).all():
            raise ValueError(f"rotations: expected finite ({pos.shape[0]}, {J}, 3, 3), got {tuple(local.shape)}")
    eul = matrix_to_euler(local, order)  # (T, J, 3)
    ch = _children(par)
    rot_names = [f"{a}rotation" for a in order]
    u = float(units_per_metre)

    out_lines: List[str] = ["HIERARCHY"]

    def emit(j: int, depth: int) -> None:
        ind = "\t" * depth
        kw = "ROOT" if par[j] < 0 else "JOINT"
        out_lines.append(f"{ind}{kw} {skel.joint_names[j]}")
        out_lines.append(f"{ind}{{")
        o = (off if header_off is None else header_off)[j] * u
        out_lines.append(f"{ind}\tOFFSET {o[0]:.6f} {o[1]:.6f} {o[2]:.6f}")
        chans = (["Xposition", "Yposition", "Zposition"] if par[j] < 0 else []) + rot_names
        out_lines.append(f"{ind}\tCHANNELS {len(chans)} " + " ".join(chans))
        if ch[j]:
            for c in ch[j]:
                emit(c, depth + 1)
        else:
            # End Site along the incoming bone (a quarter of its length) so viewers draw a leaf bone
            e = off[j] * 0.25 * u
            out_lines.append(f"{ind}\tEnd Site")
            out_lines.append(f"{ind}\t{{")
            out_lines.append(f"{ind}\t\tOFFSET {e[0]:.6f} {e[1]:.6f} {e[2]:.6f}")
            out_lines.append(f"{ind}\t}}")
        out_lines.append(f"{ind}}}")

    order_joints: List[int] = []

    def walk(j: int) -> None:
        order_joints.append(j)
        for c in ch[j]:
            walk(c)

    for r in np.flatnonzero(par < 0):
        emit(int(r), 0)
        walk(int(r))
    T = pos.shape[0]
    out_lines += ["MOTION", f"Frames: {T}", f"Frame Time: {1.0 / fps:.8f}"]
    cols = []
    for j in order_joints:
        if par[j] < 0:
            cols.append(pos[:, j] * u)
        cols.append(eul[:, j])
    table = np.concatenate(cols, axis=1)
    body = "\n".join(" ".join(f"{v:.6f}" for v in row) for row in table)
    text = "\n".join(out_lines) + "\n" + body + "\n"
    return atomic_write_text(path, text)
