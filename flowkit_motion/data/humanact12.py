"""HumanAct12 readers (24 SMPL joints, 20 fps, 12 actions).

UNTESTED ON THE REAL RELEASE: the files cannot be obtained on the machines this was built
on. The readers follow the documented formats and are tested on fixtures generated in
exactly those formats:

- ``humanact12poses.pkl``: a dict with ``poses`` (list of (T, 72) SMPL axis-angle arrays),
  ``joints3D`` (list of (T, 24, 3)) and ``y`` (int labels 0-11). Unpickling is restricted
  to plain containers and numpy arrays, so a hostile pickle cannot run code.
- a folder of ``P{subject}G{group}R{rep}F{start}T{end}A{code}.npy`` files, one (T, 24, 3)
  array each; the coarse label is the first two digits of the action code minus 1.
"""

from __future__ import annotations

import pickle
import re
import warnings
from pathlib import Path
from typing import List, Tuple, Union

import numpy as np

from flowkit_motion.data.clips import MotionClips
from flowkit_motion.data.skeletons import get_skeleton
from flowkit_motion.data.split import make_split

__all__ = ["CLASS_NAMES", "read_humanact12_pkl", "read_humanact12_folder", "label_from_filename", "load_humanact12"]

CLASS_NAMES = [
    "warm_up",
    "walk",
    "run",
    "jump",
    "drink",
    "lift_dumbbell",
    "sit",
    "eat",
    "turn steering wheel",
    "phone",
    "boxing",
    "throw",
]
FPS = 20.0
_NAME_RE = re.compile(r"^P(\d+)G(\d+)R(\d+)F(\d+)T(\d+)A(\d{2,})\.npy$")


class _SafeUnpickler(pickle.Unpickler):
    _ALLOWED = {
        ("numpy.core.multiarray", "_reconstruct"),
        ("numpy._core.multiarray", "_reconstruct"),
        ("numpy.core.multiarray", "scalar"),
        ("numpy._core.multiarray", "scalar"),
        ("numpy", "ndarray"),
        ("numpy", "dtype"),
        ("numpy.core.numeric", "_frombuffer"),
        ("numpy._core.numeric", "_frombuffer"),
    }

    def find_class(self, module, name):
        if (module, name) in self._ALLOWED:
            return super().find_class(module, name)
        raise pickle.UnpicklingError(f"refusing to load {module}.{name}")


def label_from_filename(name: str) -> int:
    """Coarse label 0-11 of a ``P..G..R..F..T..A....npy`` name (ValueError when malformed)."""
    m = _NAME_RE.match(Path(name).name)
    if not m:
        raise ValueError(f"{name}: not a HumanAct12 clip name P..G..R..F..T..A....npy")
    label = int(m.group(6)[:2]) - 1
    if not 0 <= label < len(CLASS_NAMES):
        raise ValueError(f"{name}: action code {m.group(6)} gives label {label}, outside 0-11")
    return label


def _check_clip(a, where: str) -> np.ndarray:
    a = np.asarray(a)
    if a.ndim != 3 or a.shape[1:] != (24, 3) or a.shape[0] < 1:
        raise ValueError(f"{where}: expected (T, 24, 3) joints, got {a.shape}")
    if not np.issubdtype(a.dtype, np.number) or not np.isfinite(a).all():
        raise ValueError(f"{where}: joints must be finite numbers")
    return a.astype(np.float32)


def read_humanact12_pkl(path: Union[str, Path]) -> Tuple[List[np.ndarray], np.ndarray]:
    """(list of (T, 24, 3) float32 joints, (N,) int64 labels) from humanact12poses.pkl."""
    p = Path(path)
    try:
        with open(p, "rb") as fh:
            d = _SafeUnpickler(fh).load()
    except (pickle.UnpicklingError, EOFError, AttributeError, ImportError, IndexError, TypeError) as exc:
        raise ValueError(f"{p}: not a readable HumanAct12 pickle ({exc})") from None
    if not isinstance(d, dict) or "joints3D" not in d or "y" not in d:
        raise ValueError(f"{p}: expected a dict with 'joints3D' and 'y'")
    joints, y = d["joints3D"], np.asarray(d["y"])
    if len(joints) != len(y):
        raise ValueError(f"{p}: {len(joints)} joints3D entries but {len(y)} labels")
    if "poses" in d and len(d["poses"]) != len(y):
        raise ValueError(f"{p}: {len(d['poses'])} poses entries but {len(y)} labels")
    clips = [_check_clip(j, f"{p}: joints3D[{i}]") for i, j in enumerate(joints)]
    if y.size and (not np.issubdtype(y.dtype, np.integer) or y.min() < 0 or y.max() > 11):
        raise ValueError(f"{p}: labels y must be integers 0-11")
    return clips, y.astype(np.int64)


def read_humanact12_folder(folder: Union[str, Path], on_error: str = "raise"):
    """(clips, labels, names, skipped) from a folder of per-clip .npy files."""
    f = Path(folder)
    files = sorted(f.glob("*.npy"))
    if not files:
        raise ValueError(f"{f}: no .npy files")
    clips, labels, names, skipped = [], [], [], []
    for p in files:
        try:
            lab = label_from_filename(p.name)
            try:
                a = np.load(p, allow_pickle=False)
            except Exception as exc:
                raise ValueError(f"{p}: not a readable .npy ({exc})") from None
            clips.append(_check_clip(a, str(p)))
        except ValueError as exc:
            if on_error == "raise":
                raise
            skipped.append((p.name, str(exc)))
            continue
        labels.append(lab)
        names.append(p.stem)
    return clips, np.asarray(labels, np.int64), names, skipped


def load_humanact12(
    split: str = "all", root=None, on_error: str = "raise", test_fraction: float = 0.2, seed: int = 0
) -> MotionClips:
    """HumanAct12 as :class:`MotionClips` (skeleton "smpl-24", 20 fps).

    Args:
        split: "all", or "train"/"test" from a deterministic split stratified by label
            (:func:`flowkit_motion.data.split.make_split`; HumanAct12 has no official one).
        root: humanact12poses.pkl or a folder of P..G..R..F..T..A....npy files.
        on_error: "raise" or "skip" (folder only; skipped files in ``clips.skipped``).
    """
    if root is None:
        raise ValueError("root: HumanAct12 is not bundled; pass humanact12poses.pkl or the .npy folder")
    if on_error not in ("raise", "skip"):
        raise ValueError(f"on_error: expected 'raise' or 'skip', got {on_error!r}")
    r = Path(root)
    if r.is_file():
        clips, labels = read_humanact12_pkl(r)
        names, skipped = [f"{i:04d}" for i in range(len(clips))], []
    elif r.is_dir():
        clips, labels, names, skipped = read_humanact12_folder(r, on_error)
    else:
        raise FileNotFoundError(f"root: {r} does not exist")
    if skipped:
        warnings.warn(
            f"humanact12: skipped {len(skipped)} file(s): " + "; ".join(f"{a}: {b}" for a, b in skipped), stacklevel=2
        )
    out = MotionClips(
        positions=clips,
        labels=labels,
        label_names=list(CLASS_NAMES),
        names=names,
        fps=FPS,
        skeleton=get_skeleton("smpl-24"),
        dataset="humanact12",
        split="all",
        skipped=skipped,
        source=str(r),
    )
    if split == "all":
        return out
    if split not in ("train", "test"):
        raise ValueError(f"split: expected 'train', 'test' or 'all', got {split!r}")

    sp = set(make_split(names, labels, np.zeros(len(names)), test_fraction, seed)[split])
    return out.subset([i for i, n in enumerate(names) if n in sp], split=split)
