"""The sample file format: generated (or real) motions with labels, as one ``.npz``.

Fields (format version 1):
- ``positions``: (N, T, J, 3) float32, metres, Y up;
- ``labels``: (N,) int64 class index, -1 = none;
- ``label_names``: (C,) unicode class names (may be empty);
- ``skeleton``: 0-d unicode, a name known to :func:`get_skeleton`, or the JSON
  description of a custom skeleton (``Skeleton.to_dict``);
- ``fps``: 0-d float64;
- ``format_version``: 0-d int64 (= 1);
- optional ``styles``: (N,) int64 style index, -1 = none, with ``style_names`` (S,)
  (written only when the motions carry styles; files without them still load);
- optional ``rotations``: (N, T, J, 3, 3) float32 local joint rotations (relative to the
  parent; the root's is its world rotation) with ``rest_offsets`` (J, 3) float32 metres:
  the model's own body, of which ``positions`` is the forward kinematics (written only by
  a VQ-VAE that decodes rotations; BVH export then writes them as they are).
"""

from __future__ import annotations

import json
import math
import os
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import List, Optional, Sequence, Union

import numpy as np

from flowkit_motion.data.cache import atomic_save_npz
from flowkit_motion.data.motion import check_fps
from flowkit_motion.data.skeletons import Skeleton, get_skeleton, skeleton_ref

__all__ = ["MotionSamples", "save_samples", "load_samples", "declared_values", "SAMPLES_FORMAT_VERSION"]

SAMPLES_FORMAT_VERSION = 1
_FIELDS = ("positions", "labels", "label_names", "skeleton", "fps", "format_version")


@dataclass
class MotionSamples:
    """Motions loaded from a sample file.

    Attributes: positions (N, T, J, 3) float32; labels (N,) int64 (-1 none);
    label_names list of str; skeleton (Skeleton); fps float; path (source or None);
    styles (N,) int64 (-1 none) or None when the motions carry no styles; style_names;
    rotations (N, T, J, 3, 3) float32 local rotations and rest_offsets (J, 3) float32,
    or None when the motions are positions only (see the module docstring).
    """

    positions: np.ndarray
    labels: np.ndarray
    label_names: List[str]
    skeleton: Skeleton
    fps: float
    path: Optional[Path] = None
    styles: Optional[np.ndarray] = None
    style_names: List[str] = field(default_factory=list)
    rotations: Optional[np.ndarray] = None
    rest_offsets: Optional[np.ndarray] = None

    def __len__(self) -> int:
        return int(self.positions.shape[0])

    def label_name(self, i: int) -> str:
        """Name of sample i's label ('' when it has none)."""
        y = int(self.labels[i])
        return self.label_names[y] if 0 <= y < len(self.label_names) else ""

    def style_name(self, i: int) -> str:
        """Name of sample i's style ('' when it has none)."""
        if self.styles is None:
            return ""
        y = int(self.styles[i])
        return self.style_names[y] if 0 <= y < len(self.style_names) else ""


def _as_numpy(x, name: str) -> np.ndarray:
    if hasattr(x, "detach"):  # torch tensor without importing torch
        x = x.detach().cpu().numpy()
    try:
        return np.asarray(x)
    except Exception as exc:  # pragma: no cover - exotic inputs
        raise TypeError(f"{name}: cannot convert {type(x).__name__} to an array") from exc


def _validate(positions, labels, label_names, skeleton, fps, where: str):
    pos = _as_numpy(positions, "positions")
    if pos.ndim != 4 or pos.shape[-1] != 3:
        raise ValueError(f"{where}positions: expected (N, T, J, 3), got {tuple(pos.shape)}")
    if not np.issubdtype(pos.dtype, np.floating):
        raise ValueError(f"{where}positions: expected floats, got dtype {pos.dtype}")
    if not np.isfinite(pos).all():
        raise ValueError(f"{where}positions: contains NaN or inf")
    try:
        skel = get_skeleton(str(skeleton)) if not isinstance(skeleton, Skeleton) else skeleton
    except ValueError as exc:
        raise ValueError(f"{where}{exc}") from None
    if pos.shape[2] != skel.num_joints:
        raise ValueError(f"{where}positions: {pos.shape[2]} joints, skeleton {skel.name!r} has {skel.num_joints}")
    lab = _as_numpy(labels, "labels")
    if lab.shape != (pos.shape[0],):
        raise ValueError(f"{where}labels: expected shape ({pos.shape[0]},), got {tuple(lab.shape)}")
    if lab.size and not np.issubdtype(lab.dtype, np.integer):
        if not np.all(np.equal(np.mod(lab, 1), 0)):
            raise ValueError(f"{where}labels: expected integers, got dtype {lab.dtype}")
    lab = lab.astype(np.int64)
    names = [str(n) for n in label_names]
    if lab.size and (lab.min() < -1 or (lab.max() >= len(names) and lab.max() >= 0 and names)):
        raise ValueError(f"{where}labels: values must be -1 or in [0, {len(names)}), got [{lab.min()}, {lab.max()}]")
    if lab.size and not names and lab.max() >= 0:
        raise ValueError(f"{where}label_names: empty but labels go up to {lab.max()}")
    f = check_fps(fps, f"{where}fps")
    return pos.astype(np.float32), lab, names, skel, f


def _skeleton_text(skel: Skeleton) -> str:
    ref = skeleton_ref(skel)
    return ref if isinstance(ref, str) else json.dumps(ref)


def _validate_styles(styles, style_names, n: int, where: str):
    if styles is None:
        return None, []
    st = _as_numpy(styles, "styles").astype(np.int64)
    names = [str(v) for v in style_names]
    if st.shape != (n,):
        raise ValueError(f"{where}styles: expected shape ({n},), got {tuple(st.shape)}")
    if st.size and (st.min() < -1 or st.max() >= len(names)):
        raise ValueError(f"{where}styles: values must be -1 or in [0, {len(names)}), got [{st.min()}, {st.max()}]")
    return st, names


def _validate_body(rotations, rest_offsets, shape: tuple, where: str):
    if rotations is None and rest_offsets is None:
        return None, None
    if rotations is None or rest_offsets is None:
        raise ValueError(f"{where}rotations and rest_offsets go together (got only one of them)")
    rot = _as_numpy(rotations, "rotations").astype(np.float32)
    off = _as_numpy(rest_offsets, "rest_offsets").astype(np.float32)
    if rot.shape != tuple(shape) + (3, 3):
        raise ValueError(f"{where}rotations: expected {tuple(shape) + (3, 3)}, got {tuple(rot.shape)}")
    if off.shape != (shape[2], 3):
        raise ValueError(f"{where}rest_offsets: expected ({shape[2]}, 3), got {tuple(off.shape)}")
    if not (np.isfinite(rot).all() and np.isfinite(off).all()):
        raise ValueError(f"{where}rotations / rest_offsets: contain NaN or inf")
    return rot, off


def save_samples(
    path: Union[str, os.PathLike],
    positions,
    labels,
    label_names: Sequence[str],
    skeleton: Union[str, Skeleton],
    fps: float,
    styles=None,
    style_names: Sequence[str] = (),
    rotations=None,
    rest_offsets=None,
) -> Path:
    """Write a sample file atomically (temp file + os.replace).

    Args:
        path: output ``.npz``; positions: (N, T, J, 3) metres (numpy or torch);
        labels: (N,) ints, -1 = none; label_names: class names; skeleton: name or Skeleton;
        fps: frame rate; styles: optional (N,) style indices (-1 = none) into
        style_names; rotations, rest_offsets: optional (N, T, J, 3, 3) local rotations and
        the (J, 3) rest offsets whose forward kinematics ``positions`` is.
    Returns:
        the path written.

    Example:
        >>> save_samples("gen.npz", x, y, ds.label_names, "bandai-namco-2", 20)  # doctest: +SKIP
    """
    pos, lab, names, skel, f = _validate(positions, labels, label_names, skeleton, fps, "")
    st, st_names = _validate_styles(styles, style_names, pos.shape[0], "")
    path = Path(path)
    if path.suffix != ".npz":
        raise ValueError(f"path: sample files end in .npz, got {path}")
    rot, off = _validate_body(rotations, rest_offsets, pos.shape[:3], "")
    extra = {} if st is None else {"styles": st, "style_names": np.asarray(st_names, dtype=np.str_)}
    if rot is not None:
        extra.update(rotations=rot, rest_offsets=off)
    return atomic_save_npz(
        path,
        positions=pos,
        labels=lab,
        label_names=np.asarray(names, dtype=np.str_),
        skeleton=np.asarray(_skeleton_text(skel)),
        fps=np.asarray(f, dtype=np.float64),
        format_version=np.asarray(SAMPLES_FORMAT_VERSION, dtype=np.int64),
        **extra,
    )


def load_samples(path: Union[str, os.PathLike]) -> MotionSamples:
    """Read and validate a sample file; errors name the file and the field.

    Example:
        >>> s = load_samples("gen.npz")  # doctest: +SKIP
        >>> s.positions.shape             # doctest: +SKIP
        (N, T, J, 3)
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such sample file")
    try:
        with np.load(path, allow_pickle=False) as z:
            data = {k: z[k] for k in z.files}
    except Exception as exc:
        raise ValueError(f"{path}: not a readable .npz sample file ({exc})") from None
    missing = [k for k in _FIELDS if k not in data]
    if missing:
        raise ValueError(f"{path}: missing field(s) {', '.join(missing)}")
    ver = int(data["format_version"])
    if ver != SAMPLES_FORMAT_VERSION:
        raise ValueError(f"{path}: format_version {ver} is not supported (expected {SAMPLES_FORMAT_VERSION})")
    pos, lab, names, skel, f = _validate(
        data["positions"],
        data["labels"],
        data["label_names"].tolist(),
        str(data["skeleton"]),
        float(data["fps"]),
        f"{path}: ",
    )
    st, st_names = _validate_styles(
        data.get("styles"), data["style_names"].tolist() if "style_names" in data else [], pos.shape[0], f"{path}: "
    )
    rot, off = _validate_body(data.get("rotations"), data.get("rest_offsets"), pos.shape[:3], f"{path}: ")
    return MotionSamples(
        positions=pos,
        labels=lab,
        label_names=names,
        skeleton=skel,
        fps=f,
        path=path,
        styles=st,
        style_names=st_names,
        rotations=rot,
        rest_offsets=off,
    )


def declared_values(path: Union[str, os.PathLike], key: str = "positions") -> int:
    """How many values the array ``key`` of the ``.npz`` ``path`` declares, read from its
    header alone (a 0.9 MB file of zeros can declare 900 MB of motions).

    Raises:
        ValueError: the file or its member is not a readable .npz array (names the file).

    Example:
        >>> import tempfile, pathlib
        >>> p = pathlib.Path(tempfile.mkdtemp()) / "z.npz"
        >>> np.savez(p, positions=np.zeros((600, 60, 21, 3), np.float32))
        >>> declared_values(p)
        2268000
    """
    try:
        with zipfile.ZipFile(path) as zf, zf.open(f"{key}.npy") as fh:
            version = np.lib.format.read_magic(fh)
            read = np.lib.format.read_array_header_1_0 if version == (1, 0) else np.lib.format.read_array_header_2_0
            shape, _, _ = read(fh)
    except (OSError, ValueError, KeyError, zipfile.BadZipFile) as exc:
        raise ValueError(f"{path}: not a readable .npz sample file ({exc})") from None
    return math.prod(shape)
