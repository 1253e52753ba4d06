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

import os
import re
from dataclasses import dataclass, field
from itertools import chain
from pathlib import Path
from typing import List, Optional, Tuple, Union

import numpy as np

from flowkit.fileio import atomic_write_text
from flowkit_motion.data.rotations import euler_to_matrix, kabsch, matrix_to_euler, minimal_rotation

__all__ = ["Motion", "read_bvh", "parse_bvh", "write_bvh", "positions_to_rotations", "forward_kinematics",
           "resample_motion"]

_CHANNELS = {
    "xposition": ("pos", 0), "yposition": ("pos", 1), "zposition": ("pos", 2),
    "xrotation": ("rot", "X"), "yrotation": ("rot", "Y"), "zrotation": ("rot", "Z"),
}
_CANON = {"xposition": "Xposition", "yposition": "Yposition", "zposition": "Zposition",
          "xrotation": "Xrotation", "yrotation": "Yrotation", "zrotation": "Zrotation"}


@dataclass
class Motion:
    """One motion clip.

    Attributes:
        positions: (T, J, 3) float64 world joint positions (metres with the default scale).
        fps: frames per second (1 / Frame Time).
        joint_names: J names. parents: (J,) int64 parent index, -1 for a root.
        offsets: (J, 3) rest offsets (scaled) from the HIERARCHY.
        rotations: (T, J, 3, 3) local rotation matrices (None when not read from BVH).
        channels: per joint, the tuple of channel names as written in the file.
        channel_values: (T, C) raw values of the MOTION section (file units, degrees).
        end_sites: (parent joint index, (3,) scaled offset) for each End Site.
        source: file name (for messages).
        translations: (T, J, 3) local translations FK used (OFFSET or position channels).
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
        return Skeleton(name=name or Path(self.source).stem, joint_names=tuple(self.joint_names),
                        parents=tuple(par), chains=chains, rest_offsets=tuple(map(tuple, self.offsets.tolist())))


def _err(src: str, line: int, msg: str) -> ValueError:
    return ValueError(f"{src}: line {line}: {msg}")


def _to_float(tok: str, src: str, line: int, what: str) -> float:
    try:
        v = float(tok)
    except ValueError:
        raise _err(src, line, f"non-numeric {what} {tok!r}") from None
    if not np.isfinite(v):
        raise _err(src, line, f"non-finite {what} {tok!r}")
    return v


def parse_bvh(text: str, source: str = "<string>", scale: float = 0.01,
              include_end_sites: bool = False) -> Motion:
    """Parse BVH text into a :class:`Motion` (see :func:`read_bvh`)."""
    if not (isinstance(scale, (int, float)) and np.isfinite(scale) and scale > 0):
        raise ValueError(f"scale: expected a positive finite number, got {scale!r}")
    src = str(source)
    lines = text.splitlines()  # handles LF, CRLF and CR
    # ---- hierarchy: tokens with their line numbers
    toks: List[Tuple[str, int]] = []
    motion_line = None
    for i, ln in enumerate(lines):
        s = ln.strip()
        if s.upper() == "MOTION":
            motion_line = i
            break
        toks.extend((t, i + 1) for t in s.split())
    if motion_line is None:
        raise _err(src, len(lines), "no MOTION section (truncated file?)")
    if not toks or toks[0][0].upper() != "HIERARCHY":
        raise _err(src, toks[0][1] if toks else 1, "file must start with HIERARCHY")

    names: List[str] = []
    parents: List[int] = []
    offsets: List[List[float]] = []
    channels: List[Tuple[str, ...]] = []
    chan_lines: List[int] = []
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
            raise _err(src, ln_, f"expected {word!r}, got {t!r}")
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
                raise _err(src, cnt_line, f"non-numeric channel count {cnt_tok!r}") from None
            if cnt < 0 or cnt > 6:
                raise _err(src, cnt_line, f"channel count must be 0..6, got {cnt}")
            pos += 1
            need(cnt)
            chans = []
            for k in range(cnt):
                c, cl = toks[pos + k]
                if c.lower() not in _CHANNELS:
                    raise _err(src, cl, f"unknown channel name {c!r}")
                chans.append(c)
            if len({c.lower() for c in chans}) != len(chans):
                raise _err(src, cnt_line, f"repeated channel in {chans}")
            pos += cnt
            names.append(name)
            parents.append(stack[-1] if stack else -1)
            offsets.append(off)
            channels.append(tuple(chans))
            chan_lines.append(cnt_line)
            stack.append(len(names) - 1)
        elif tu == "END":
            if not stack:
                raise _err(src, ln_, "End Site outside any joint")
            need(2)
            if toks[pos + 1][0].upper() != "SITE":
                raise _err(src, toks[pos + 1][1], f"expected 'Site', got {toks[pos + 1][0]!r}")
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
            raise _err(src, ln_, f"unexpected token {t!r} in HIERARCHY")
    if stack:
        raise _err(src, motion_line + 1, "HIERARCHY not closed before MOTION (missing '}')")
    if not names:
        raise _err(src, motion_line + 1, "no joints in HIERARCHY")

    # ---- motion header
    def header(idx: int, key: str, pattern: str) -> str:
        if idx >= len(lines):
            raise _err(src, idx, f"missing '{key}' line (truncated file?)")
        s = lines[idx].strip()
        m = re.match(pattern, s, flags=re.IGNORECASE)
        if not m:
            raise _err(src, idx + 1, f"expected '{key} <value>', got {s[:40]!r}")
        return m.group(1)

    li = motion_line + 1
    fr = header(li, "Frames:", r"frames\s*:\s*(\S+)$")
    try:
        num_frames = int(fr)
    except ValueError:
        raise _err(src, li + 1, f"non-integer frame count {fr!r}") from None
    if num_frames <= 0:
        raise _err(src, li + 1, f"zero frames (Frames: {num_frames})")
    ft = header(li + 1, "Frame Time:", r"frame\s+time\s*:\s*(\S+)$")
    frame_time = _to_float(ft, src, li + 2, "Frame Time")
    if frame_time <= 0:
        raise _err(src, li + 2, f"Frame Time must be positive, got {frame_time}")
    first = li + 2  # 0-based index of the first data line
    data = lines[first:]
    while data and not data[-1].strip():
        data.pop()  # trailing blank lines are harmless
    if len(data) != num_frames:
        where = first + min(len(data), num_frames) + 1
        raise _err(src, where, f"frame-count mismatch: header says {num_frames} frames, found {len(data)} data lines")
    num_ch = sum(len(c) for c in channels)
    split = [d.split() for d in data]
    bad = [k for k, s in enumerate(split) if len(s) != num_ch]
    if bad:
        k = bad[0]
        raise _err(src, first + k + 1, f"expected {num_ch} values, got {len(split[k])}")
    if num_ch:
        try:
            values = np.array(list(chain.from_iterable(split)), dtype=np.float64).reshape(num_frames, num_ch)
        except ValueError:
            for k, s in enumerate(split):  # slow path only to find the line
                for tok in s:
                    _to_float(tok, src, first + k + 1, "value")
            raise
        finite = np.isfinite(values)
        if not finite.all():
            k = int(np.argwhere(~finite)[0, 0])
            raise _err(src, first + k + 1, "non-finite value (NaN or inf)")
    else:
        values = np.zeros((num_frames, 0))
    fps = 1.0 / frame_time
    if round(fps) > 0 and abs(fps - round(fps)) < 1e-4 * fps:
        fps = float(round(fps))  # "Frame Time: 0.0333333" means 30 fps, not 30.00003
    motion = _build_motion(values, names, parents, offsets, channels, end_sites, fps,
                           scale, src, include_end_sites)
    ok = np.isfinite(motion.positions).reshape(num_frames, -1).all(axis=1)
    if not ok.all():  # finite but huge values can overflow in FK
        raise _err(src, first + int(np.argmin(ok)) + 1, "values overflow to inf in forward kinematics")
    return motion


def _build_motion(values, names, parents, offsets, channels, end_sites, fps, scale, src,
                  include_end_sites) -> Motion:
    T = values.shape[0]
    J = len(names)
    par = np.asarray(parents, dtype=np.int64)
    off = np.asarray(offsets, dtype=np.float64).reshape(J, 3)
    trans = np.broadcast_to(off, (T, J, 3)).copy()
    rots = np.empty((T, J, 3, 3))
    col = 0
    groups: dict = {}  # rotation order -> (joints, their value columns): one vectorised call per order
    for j, chans in enumerate(channels):
        order = ""
        rcols = []
        for c in chans:
            kind, ax = _CHANNELS[c.lower()]
            if kind == "pos":
                trans[:, j, ax] = values[:, col] * scale
            else:
                order += ax
                rcols.append(col)
            col += 1
        if order:
            g = groups.setdefault(order, ([], []))
            g[0].append(j)
            g[1].append(rcols)
        else:
            rots[:, j] = np.eye(3)
    for order, (joints, cols) in groups.items():
        rots[:, joints] = euler_to_matrix(values[:, np.asarray(cols)], order)  # (T, Jg, k) angles
    glob_r, glob_p = forward_kinematics(rots, trans, par)
    es = list(end_sites)
    if include_end_sites and es:
        extra = np.stack([glob_p[:, p] + np.einsum("tij,j->ti", glob_r[:, p], o) for p, o in es], axis=1)
        glob_p = np.concatenate([glob_p, extra], axis=1)
        names = list(names) + [f"{names[p]}_end" for p, _ in es]
        par = np.concatenate([par, np.asarray([p for p, _ in es], dtype=np.int64)])
        off = np.concatenate([off, np.stack([o for _, o in es])])
        rots = np.concatenate([rots, np.broadcast_to(np.eye(3), (T, len(es), 3, 3))], axis=1)
        channels = list(channels) + [()] * len(es)
    if include_end_sites and es:
        trans = np.concatenate([trans, np.broadcast_to(np.stack([o for _, o in es]), (T, len(es), 3))], axis=1)
    return Motion(positions=glob_p, fps=float(fps), joint_names=list(names), parents=par, offsets=off,
                  rotations=rots, channels=list(channels), channel_values=values, end_sites=es, source=src,
                  translations=trans)


def forward_kinematics(local_rot: np.ndarray, local_trans: np.ndarray, parents: np.ndarray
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

    if motion.rotations is None or motion.translations is None:
        raise ValueError("motion: needs local rotations and translations (a Motion read from BVH)")
    if not (np.isfinite(fps) and fps > 0):
        raise ValueError(f"fps: expected a positive number, got {fps!r}")
    T, J = motion.rotations.shape[:2]
    src = motion.fps
    if T == 1 or fps == src:
        return motion
    n = int(np.floor((T - 1) * fps / src + 1e-9)) + 1
    u = np.arange(n) * (src / fps)
    i0 = np.minimum(np.floor(u + 1e-9).astype(np.int64), T - 1)
    i1 = np.minimum(i0 + 1, T - 1)
    w = u - i0
    q = Rotation.from_matrix(motion.rotations.reshape(-1, 3, 3)).as_quat().reshape(T, J, 4)
    qi = _slerp(q[i0], q[i1], np.broadcast_to(w[:, None], (n, J)))
    rots = Rotation.from_quat(qi.reshape(-1, 4)).as_matrix().reshape(n, J, 3, 3)
    trans = (1.0 - w)[:, None, None] * motion.translations[i0] + w[:, None, None] * motion.translations[i1]
    _, pos = forward_kinematics(rots, trans, motion.parents)
    return Motion(positions=pos, fps=float(fps), joint_names=list(motion.joint_names), parents=motion.parents,
                  offsets=motion.offsets, rotations=rots, channels=list(motion.channels), channel_values=None,
                  end_sites=list(motion.end_sites), source=motion.source, translations=trans)


def read_bvh(path: Union[str, os.PathLike], scale: float = 0.01, include_end_sites: bool = False) -> Motion:
    """Read a BVH file and run forward kinematics.

    Args:
        path: the .bvh file.
        scale: factor applied to every length (0.01: centimetres -> metres).
        include_end_sites: append End Sites as extra joints.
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
    raw = p.read_bytes()
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = raw[: exc.start].count(b"\n") + 1
        raise ValueError(f"{p}: line {line}: not UTF-8/ASCII text") from None
    if "\x00" in text:
        line = text[: text.index("\x00")].count("\n") + 1
        raise ValueError(f"{p}: line {line}: NUL byte in text")
    return parse_bvh(text, source=str(p), scale=scale, include_end_sites=include_end_sites)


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
            src = np.stack([offsets[c] for c in kids])          # (K, 3)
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


def write_bvh(path: Union[str, os.PathLike], positions: np.ndarray, skeleton, fps: float,
              offsets: Optional[np.ndarray] = None, order: str = "ZXY", units_per_metre: float = 100.0) -> Path:
    """Export xyz joint positions of a known skeleton as BVH (atomic write).

    The root gets 6 channels (``Xposition Yposition Zposition`` + rotations), every other
    joint 3 rotation channels in ``order``. Rest offsets: ``offsets`` if given, else the
    skeleton's rest directions scaled to the clip's mean bone lengths, else frame 0 of the
    clip (so frame 0 then has identity local rotations). Bones of constant length come back
    exactly; varying lengths (generated motion) are made rigid at their mean length.

    Args:
        path: output .bvh; positions: (T, J, 3) metres; skeleton: a Skeleton or its name;
        fps: frame rate; offsets: optional (J, 3) rest offsets in metres; order: rotation
        channel order; units_per_metre: 100 writes centimetres (read back with scale=0.01).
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
        off = np.asarray(offsets, dtype=np.float64)
        if off.shape != (J, 3):
            raise ValueError(f"offsets: expected ({J}, 3), got {off.shape}")
    elif skel.rest_offsets is not None:
        dirs = np.asarray(skel.rest_offsets, dtype=np.float64)
        norm = np.linalg.norm(dirs, axis=-1, keepdims=True)
        lengths = np.linalg.norm(bones, axis=-1).mean(0)[:, None]
        off = np.where(norm > 1e-12, dirs / np.where(norm > 1e-12, norm, 1.0), 0.0) * lengths
    else:
        off = bones[0].copy()
    off[par < 0] = 0.0
    local = positions_to_rotations(pos, par, off)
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
        o = off[j] * u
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

