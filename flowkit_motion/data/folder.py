"""``bvh-folder``: any folder of BVH files (any skeleton, any frame rate) as a dataset.

Files: every ``*.bvh`` under ``root``, recursively, in sorted order; a clip's name is its
path relative to ``root`` without the suffix (``sub/walk_01``).

Skeleton: read from the first file; every other file must have the same hierarchy (joint
names and parents; channel layouts may differ). A file with another hierarchy is a bad
file: reported by name, and left out only with ``on_error="skip"``.

Labels, in order of preference:
1. a sidecar ``labels.csv`` (rows ``file,label[,style]``, optional header) or
   ``labels.json`` (``{"file": "label"}``, ``{"file": ["label", "style"]}`` or
   ``{"file": {"label": ..., "style": ...}}``) in ``root``; ``file`` is the path relative
   to root, with or without ``.bvh``, or the bare file name;
2. per-file JSON next to each BVH, like Bandai-Namco's (``{"content": 3, "style": 1}``,
   indices into ``cfg/content_label.txt`` / ``cfg/style_label.txt``, or names;
   ``label`` / ``action`` are accepted for ``content``); a prefix that every name of a
   label file shares (``dataset-1_``) is dropped;
3. ``label_pattern``: a regular expression searched (``re.search``) in the clip name (the
   path relative to root without ``.bvh``, e.g. ``day2/walk_01``), with named groups
   ``label`` and optionally ``style``;
4. none: the clips are unlabelled (label -1), for unconditional training.
Label and style names are sorted (label-file order for per-file JSON indices).

Preprocessing: BVH -> FK (``scale`` per length unit, default centimetres -> metres) ->
``up="z"`` files are turned Y-up (x, y, z) -> (x, z, -y) -> resampling to ``fps`` in joint
space (``fps=None`` keeps the files' rate, which must then be the same in every file) ->
float32. Parsed clips are cached under ``cache_dir()/bvh-folder`` keyed by the files'
names, sizes and mtimes and the parse options (labels are read afresh every time).

Split: deterministic, stratified by label (:func:`flowkit_motion.data.split.split_report`,
``test_fraction`` 0.2, seed 0): every label with >= 2 clips on both sides.
"""

from __future__ import annotations

import csv
import hashlib
import json
import os
import re
import warnings
import zipfile
from pathlib import Path
from typing import Dict, List, Optional, Tuple

import numpy as np

from flowkit_motion.data.bvh.parse import read_bvh
from flowkit_motion.data.cache import atomic_save_npz, cache_dir, fingerprint_files
from flowkit_motion.data.clips import MotionClips
from flowkit_motion.data.kinematics import resample_motion
from flowkit_motion.data.parallel import map_jobs
from flowkit_motion.data.skeletons import get_skeleton, skeleton_from_hierarchy
from flowkit_motion.data.split import split_report

__all__ = ["load_bvh_folder", "find_bvh_files", "label_source", "PARSE_VERSION"]

NAME = "bvh-folder"
PARSE_VERSION = 1
SIDECARS = ("labels.csv", "labels.json")


def find_bvh_files(root: Path) -> List[Path]:
    """Every ``.bvh`` (any case) under ``root``, recursively, sorted by relative path.

    Example:
        >>> find_bvh_files(Path("/nonexistent"))
        []
    """
    return sorted(
        (p for p in Path(root).rglob("*") if p.suffix.lower() == ".bvh" and p.is_file()),
        key=lambda p: p.relative_to(root).as_posix(),
    )


def _clip_name(root: Path, p: Path) -> str:
    return p.relative_to(root).with_suffix("").as_posix()


# ------------------------------------------------------------------------------ parsing


def _z_up_to_y_up(x: np.ndarray) -> np.ndarray:
    out = np.empty_like(x)
    out[..., 0], out[..., 1], out[..., 2] = x[..., 0], x[..., 2], -x[..., 1]
    return out


def _parse_one(job: Tuple[str, float, str, Optional[float], bool]) -> Dict:
    """Worker: one file -> positions and hierarchy, or the error."""
    path, scale, up, fps, strict = job
    try:
        m = read_bvh(path, scale=scale, strict=strict)
        src_fps, src_frames = m.fps, m.num_frames
        if fps:
            m = resample_motion(m, fps)
        x = m.positions
        off = m.offsets
        if up == "z":
            x, off = _z_up_to_y_up(x), _z_up_to_y_up(off)
        return dict(
            positions=x.astype(np.float32),
            joint_names=list(m.joint_names),
            parents=[int(p) for p in m.parents],
            offsets=off.tolist(),
            fps=float(m.fps),
            source_fps=float(src_fps),
            source_frames=int(src_frames),
            error="",
        )
    except (ValueError, OSError) as exc:
        return dict(error=str(exc))


def _parse_all(
    root: Path,
    files: List[Path],
    scale: float,
    up: str,
    fps: Optional[float],
    strict: bool,
    workers: int,
    use_cache: bool,
) -> Tuple[Dict[str, Dict], List[str], str]:
    """{clip name: parse result}, warnings, cache file (parse results are cached)."""
    key = fingerprint_files(files, root)
    h = hashlib.sha256(f"{key}\0v{PARSE_VERSION}\0{scale!r}\0{up}\0{fps!r}\0{strict}".encode()).hexdigest()[:20]
    cpath = cache_dir() / NAME / f"parsed-v{PARSE_VERSION}-{h}.npz"
    names = [_clip_name(root, f) for f in files]
    if use_cache and cpath.is_file():
        try:
            with np.load(cpath, allow_pickle=False) as z:
                flat, lens = z["positions"], z["lengths"]
                meta = json.loads(str(z["meta"]))
            parts = np.split(flat, np.cumsum(lens)[:-1]) if len(lens) else []
            out, k = {}, 0
            for n, r in zip(meta["names"], meta["results"]):
                if not r["error"]:
                    r["positions"] = parts[k].reshape(r.pop("shape"))
                    k += 1
                out[n] = r
            if list(out) == names:
                return out, meta["warnings"], str(cpath)
        except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile) as exc:  # truncated too
            warnings.warn(f"{cpath}: unreadable cache ({exc}); re-parsing", stacklevel=2)
    results, notes = map_jobs(_parse_one, [(str(f), scale, up, fps, strict) for f in files], workers)
    out = dict(zip(names, results))
    if use_cache:
        # clips flattened: files of another hierarchy (other J) are cached too, to be reported
        ok = [r for r in results if not r["error"]]
        flat = np.concatenate([r["positions"].ravel() for r in ok]) if ok else np.zeros(0, np.float32)
        lens = np.array([r["positions"].size for r in ok], np.int64)
        meta = dict(
            names=names,
            warnings=notes,
            results=[
                dict(
                    {k: v for k, v in r.items() if k != "positions"},
                    **({"shape": list(r["positions"].shape)} if not r["error"] else {}),
                )
                for r in results
            ],
        )
        atomic_save_npz(cpath, positions=flat, lengths=lens, meta=np.asarray(json.dumps(meta)))
    return out, notes, str(cpath) if use_cache else ""


def _hierarchy_difference(ref: Dict, r: Dict) -> str:
    a, b = ref["joint_names"], r["joint_names"]
    if len(a) != len(b):
        return f"{len(b)} joints, the first file has {len(a)}"
    for j, (na, nb) in enumerate(zip(a, b)):
        if na != nb:
            return f"joint {j} is {nb[:40]!r}, the first file's is {na[:40]!r}"
    j = next(j for j, (pa, pb) in enumerate(zip(ref["parents"], r["parents"])) if pa != pb)
    return f"joint {a[j][:40]!r} has parent {r['parents'][j]}, in the first file {ref['parents'][j]}"


# ------------------------------------------------------------------------------ labels


def _strip_common_prefix(names: List[str]) -> List[str]:
    """Drop a prefix ending in '_' that every name shares (``dataset-1_walk`` -> ``walk``)."""
    if len(names) < 2:
        return names
    pre = os.path.commonprefix(names)
    cut = pre.rfind("_") + 1
    return [n[cut:] for n in names] if cut and all(len(n) > cut for n in names) else names


def _label_file(root: Path, bvh: Path, fname: str) -> Optional[List[str]]:
    for d in (bvh.parent, bvh.parent.parent, root):
        f = d / "cfg" / fname
        if f.is_file():
            names = [s.strip() for s in f.read_text(encoding="utf-8").splitlines() if s.strip()]
            return _strip_common_prefix(names)
    return None


def _lookup_keys(root: Path, p: Path) -> List[str]:
    rel = p.relative_to(root).as_posix()
    return [rel, rel[: -len(p.suffix)], p.name, p.stem]


def _read_sidecar(path: Path) -> Dict[str, Tuple[str, Optional[str]]]:
    out: Dict[str, Tuple[str, Optional[str]]] = {}
    if path.suffix == ".csv":
        with open(path, newline="", encoding="utf-8") as fh:
            for i, row in enumerate(csv.reader(fh), start=1):
                cells = [c.strip() for c in row]
                if not any(cells) or cells[0].startswith("#"):
                    continue
                if i == 1 and cells[0].lower() in ("file", "filename", "path", "name"):
                    continue  # header
                if len(cells) not in (2, 3) or not cells[0] or not cells[1]:
                    raise ValueError(f"{path}: line {i}: expected 'file,label[,style]', got {','.join(cells)[:80]!r}")
                out[cells[0]] = (cells[1], cells[2] if len(cells) == 3 and cells[2] else None)
        return out
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except ValueError as exc:
        raise ValueError(f"{path}: not JSON ({exc})") from None
    if not isinstance(data, dict):
        raise ValueError(f"{path}: expected an object mapping file -> label")
    for k, v in data.items():
        if isinstance(v, str):
            out[k] = (v, None)
        elif isinstance(v, list) and 1 <= len(v) <= 2 and all(isinstance(e, str) for e in v):
            out[k] = (v[0], v[1] if len(v) == 2 else None)
        elif isinstance(v, dict) and isinstance(v.get("label"), str):
            st = v.get("style")
            out[k] = (v["label"], st if isinstance(st, str) else None)
        else:
            raise ValueError(
                f'{path}: entry {k[:60]!r}: expected a label, [label, style] or {{"label": ..., "style": ...}}'
            )
    return out


def _per_file_json(root: Path, p: Path) -> Tuple[str, Optional[str]]:
    js = p.with_suffix(".json")
    try:
        ann = json.loads(js.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise ValueError(f"{js}: unreadable annotation ({exc})") from None
    if not isinstance(ann, dict):
        raise ValueError(f"{js}: expected an object with 'content' (or 'label') and 'style'")
    out: List[Optional[str]] = []
    for keys, fname in ((("content", "label", "action"), "content_label.txt"), (("style",), "style_label.txt")):
        v = next((ann[k] for k in keys if k in ann), None)
        if isinstance(v, bool):
            v = None
        if isinstance(v, int):
            names = _label_file(root, p, fname)
            if names is None:
                v = str(v)
            elif not 0 <= v < len(names):
                raise ValueError(f"{js}: {keys[0]} {v} out of range (cfg/{fname} has {len(names)} names)")
            else:
                v = names[v]
        elif v is not None and not isinstance(v, str):
            raise ValueError(f"{js}: {keys[0]} must be a name or an index, got {v!r}")
        out.append(v)
    if out[0] is None:
        raise ValueError(f"{js}: no 'content' / 'label'")
    return out[0], out[1]


def _labels(
    root: Path, files: List[Path], label_pattern: Optional[str]
) -> Tuple[str, Dict[str, Tuple[str, Optional[str]]], Dict[str, str]]:
    """(label source, {clip name: (label, style)}, {clip name: why it has no label})."""
    names = [_clip_name(root, f) for f in files]
    found: Dict[str, Tuple[str, Optional[str]]] = {}
    bad: Dict[str, str] = {}
    source = label_source(root, label_pattern, files)
    if source in SIDECARS:
        sidecar = root / source
        table = _read_sidecar(sidecar)
        for n, f in zip(names, files):
            key = next((k for k in _lookup_keys(root, f) if k in table), None)
            if key is None:
                bad[n] = f"no entry in {sidecar.name}"
            else:
                found[n] = table[key]
    elif source == "per-file JSON":
        for n, f in zip(names, files):
            try:
                found[n] = _per_file_json(root, f)
            except ValueError as exc:
                bad[n] = str(exc)
    elif source == "label_pattern":
        rx = _compile_pattern(label_pattern)
        for n in names:
            m = rx.search(n)
            if m is None or not m.group("label"):
                bad[n] = f"name does not match label_pattern {label_pattern!r}"
            else:
                found[n] = (m.group("label"), m.groupdict().get("style") or None)
    else:
        return "none", {}, {}
    if label_pattern and source != "label_pattern":
        warnings.warn(f"{root}: labels come from {source}; label_pattern {label_pattern!r} is not used", stacklevel=3)
    return source, found, bad


def _compile_pattern(pattern: str) -> "re.Pattern[str]":
    try:
        rx = re.compile(pattern)
    except re.error as exc:
        raise ValueError(f"label_pattern: invalid regular expression {pattern!r} ({exc})") from None
    if "label" not in rx.groupindex:
        raise ValueError(f"label_pattern: {pattern!r} needs a named group (?P<label>...)")
    return rx


# ------------------------------------------------------------------------------ loader


def load_bvh_folder(
    split: str = "all",
    root=None,
    label_pattern: Optional[str] = None,
    scale: float = 0.01,
    up: str = "y",
    on_error: str = "raise",
    strict: bool = False,
    fps: Optional[float] = 20.0,
    workers: int = 2,
    use_cache: bool = True,
    test_fraction: float = 0.2,
    seed: int = 0,
) -> MotionClips:
    """Clips of a folder of BVH files (see the module docstring for files, labels, split).

    Args:
        split: "train", "test" or "all".
        root: the folder (searched recursively).
        label_pattern: regex with named groups ``label`` [and ``style``], used when there is
            neither a sidecar label file nor per-file JSON.
        scale: length factor (0.01: centimetres -> metres; 1.0 for files in metres).
        up: the files' up axis, "y" or "z" (Z-up files are turned Y-up).
        on_error: "raise" on any bad file (unreadable, another hierarchy, no label), or
            "skip" them (listed in ``clips.skipped`` and a warning).
        strict: refuse files whose ``Frames:`` header disagrees with the data lines.
        fps: rate to resample to (joint space); None keeps the files' common rate.
        workers: processes for the first parse. use_cache: read/write the parsed cache.
        test_fraction, seed: the split.
    Returns:
        :class:`MotionClips` whose ``skeleton`` is the first file's hierarchy.

    Example:
        >>> clips = load_bvh_folder(root="my_capture", label_pattern=r"^(?P<label>[a-z]+)_")  # doctest: +SKIP
        >>> clips.skeleton.num_joints, clips.label_names  # doctest: +SKIP
        (31, ['jump', 'run', 'walk'])
    """
    if split not in ("train", "test", "all"):
        raise ValueError(f"split: expected 'train', 'test' or 'all', got {split!r}")
    if on_error not in ("raise", "skip"):
        raise ValueError(f"on_error: expected 'raise' or 'skip', got {on_error!r}")
    if up not in ("y", "z"):
        raise ValueError(f"up: expected 'y' or 'z', got {up!r}")
    if not (isinstance(scale, (int, float)) and np.isfinite(scale) and scale > 0):
        raise ValueError(f"scale: expected a positive finite number, got {scale!r}")
    if fps is not None and not (np.isfinite(fps) and fps > 0):
        raise ValueError(f"fps: expected a positive number or None, got {fps!r}")
    if label_pattern:
        _compile_pattern(label_pattern)
    if root is None:
        raise ValueError("root: a bvh-folder dataset needs the folder (data.root / --data-root)")
    r = Path(root)
    if not r.is_dir():
        raise FileNotFoundError(f"root: {r} is not a folder")
    files = find_bvh_files(r)
    if not files:
        raise ValueError(f"root: {r} holds no .bvh files (searched recursively)")
    source, labels, unlabelled = _labels(r, files, label_pattern)
    parsed, notes, cpath = _parse_all(r, files, float(scale), up, fps, strict, workers, use_cache)
    for msg in notes:
        warnings.warn(msg, stacklevel=2)

    skipped: List[Tuple[str, str]] = []
    ok: List[str] = []
    ref = None
    for f in files:
        n = _clip_name(r, f)
        res = parsed[n]
        rel = f.relative_to(r).as_posix()
        if res["error"]:
            skipped.append((rel, res["error"]))
            continue
        if ref is None:
            ref = (rel, res)
        elif (res["joint_names"], res["parents"]) != (ref[1]["joint_names"], ref[1]["parents"]):
            skipped.append((rel, f"another hierarchy than {ref[0]}: {_hierarchy_difference(ref[1], res)}"))
            continue
        if n in unlabelled:
            skipped.append((rel, unlabelled[n]))
            continue
        ok.append(n)
    if fps is None and ok:
        rates = sorted({parsed[n]["fps"] for n in ok})
        if len(rates) > 1:
            by = {q: [n for n in ok if parsed[n]["fps"] == q] for q in rates}
            raise ValueError(
                f"fps: the files have different frame rates ({', '.join(f'{q:g} fps: {by[q][0]}' for q in rates)}"
                "...); pass fps= (--fps) to resample them to one"
            )
    if skipped and on_error == "raise":
        lines = "\n".join(f"  {f}: {why}" for f, why in skipped[:20])
        more = f"\n  ... and {len(skipped) - 20:,} more" if len(skipped) > 20 else ""
        raise ValueError(
            f"{r}: {len(skipped)} bad file(s) of {len(files)} (on_error='skip' to leave them out):\n{lines}{more}"
        )
    if skipped:
        warnings.warn(
            f"{NAME}: skipped {len(skipped)} file(s): "
            + "; ".join(f"{f}: {why}" for f, why in skipped[:10])
            + (f" ... and {len(skipped) - 10:,} more" if len(skipped) > 10 else ""),
            stacklevel=2,
        )
    if not ok:
        raise ValueError(f"{r}: no usable .bvh file ({len(skipped)} bad)")
    first = ref[1]
    skeleton = skeleton_from_hierarchy(first["joint_names"], first["parents"], first["offsets"])
    if source == "none":
        label_names: List[str] = []
        lab = np.full(len(ok), -1, np.int64)
        style_names: List[str] = []
        sty = np.full(len(ok), -1, np.int64)
    else:
        label_names = sorted({labels[n][0] for n in ok})
        style_names = sorted({labels[n][1] for n in ok if labels[n][1] is not None})
        lab = np.array([label_names.index(labels[n][0]) for n in ok], np.int64)
        sty = np.array([style_names.index(labels[n][1]) if labels[n][1] is not None else -1 for n in ok], np.int64)
    rates = {parsed[n]["source_fps"] for n in ok}
    clips = MotionClips(
        positions=[parsed[n]["positions"] for n in ok],
        labels=lab,
        label_names=label_names,
        names=ok,
        fps=float(fps) if fps else float(parsed[ok[0]]["fps"]),
        skeleton=get_skeleton(skeleton.to_dict()),
        styles=sty,
        style_names=style_names,
        dataset=NAME,
        split="all",
        skipped=skipped,
        source=str(r),
        cache_file=cpath,
        source_frames=np.array([parsed[n]["source_frames"] for n in ok], np.int64),
        source_fps=rates.pop() if len(rates) == 1 else None,
    )
    if split == "all":
        return clips
    rep = split_report(
        clips.names, np.maximum(clips.labels, 0), label_names or ["(none)"], test_fraction=test_fraction, seed=seed
    )
    wanted = set(rep[split])
    return clips.subset([i for i, n in enumerate(clips.names) if n in wanted], split=split)


def label_source(root, label_pattern: Optional[str] = None, files: Optional[List[Path]] = None) -> str:
    """Which label source :func:`load_bvh_folder` uses for ``root``: "labels.csv",
    "labels.json", "per-file JSON", "label_pattern" or "none".

    Args:
        root: the folder; label_pattern: as for the loader; files: its BVH files (found when None).
    Returns:
        the source's name.

    Example:
        >>> label_source("/nonexistent")
        'none'
    """
    r = Path(root)
    if files is None:
        files = find_bvh_files(r) if r.is_dir() else []
    if any((r / s).is_file() for s in SIDECARS):
        return next(s for s in SIDECARS if (r / s).is_file())
    if any(f.with_suffix(".json").is_file() for f in files):
        return "per-file JSON"
    return "label_pattern" if label_pattern else "none"
