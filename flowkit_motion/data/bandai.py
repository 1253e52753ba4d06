"""Bandai-Namco-Research-Motiondataset-2 and -1: parse, resample to 20 fps, cache, split.

The two releases share vendor, skeleton, channel layout and folder layout; a
:class:`Release` holds what differs (name, archive folder, label prefix, split file).

Sources accepted as ``root``: the original layout (a folder holding ``data/*.bvh``,
``data/*.json`` and ``cfg/*.txt``), a folder containing that folder, the packed
``.tar.xz`` archive, or a folder holding the archive (../shared/data/bandai-namco-2/).
An archive is unpacked once into ``cache_dir()/bandai-namco-2/`` (into a temporary
folder first, then renamed, so a killed unpack leaves nothing half-done).

Preprocessing (PREPROCESS_VERSION): BVH -> FK world positions -> centimetres to metres ->
drop ``joint_Root`` (21 joints, Hips is the root; FK has already composed joint_Root's motion
into every joint, so a clip whose whole-body translation sits on joint_Root, as in some
dataset-1 clips, keeps it) -> resampling at t = k / 20 s
(30 -> 20 fps) by slerp of the local joint rotations and linear interpolation of the root
translation, then FK (bones stay rigid; interpolating positions would shorten fast bones
by up to 13 mm) -> float32. The parsed arrays are cached in one ``.npz`` keyed
by a fingerprint of the source (file names, sizes and mtimes) and PREPROCESS_VERSION.
"""

from __future__ import annotations

import hashlib
import json
import lzma
import os
import shutil
import tarfile
import tempfile
import time
import warnings
import zipfile
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import Dict, List, Optional, Tuple, Union

import numpy as np

from flowkit_motion.data.bvh.parse import brief_list, read_bvh
from flowkit_motion.data.cache import atomic_save_npz, cache_dir, fingerprint_files
from flowkit_motion.data.clips import MotionClips
from flowkit_motion.data.kinematics import resample_motion
from flowkit_motion.data.parallel import map_jobs
from flowkit_motion.data.skeletons import get_skeleton
from flowkit_motion.data.split import read_split

__all__ = [
    "PREPROCESS_VERSION",
    "NAME",
    "load_bandai",
    "load_bandai1",
    "resolve_source",
    "parse_folder",
    "SPLIT_FILE",
    "default_root",
    "Release",
    "BANDAI_1",
    "BANDAI_2",
]

PREPROCESS_VERSION = 3
TARGET_FPS = 20.0
_SPLITS = Path(__file__).resolve().parent / "splits"


@dataclass(frozen=True)
class Release:
    """What differs between the Bandai-Namco releases.

    Attributes:
        name: dataset name (also the cache sub-folder and the default data folder name).
        archive_dirname: top folder inside the packed archive.
        prefix: prefix of every file and label name (stripped from label names).
        split_file: the committed split. split_by_style: stratify the split by
            (action, style) cells (dataset-2) or by action only (dataset-1: 1-2 clips per cell).
        fallback_dirs: folders under ``shared/data`` tried when the first is absent.
    """

    name: str
    archive_dirname: str
    prefix: str
    split_file: Path
    split_by_style: bool
    fallback_dirs: Tuple[str, ...] = ()


BANDAI_2 = Release(
    "bandai-namco-2",
    "Bandai-Namco-Research-Motiondataset-2",
    "dataset-2_",
    _SPLITS / "bandai_namco_2.json",
    split_by_style=True,
)
BANDAI_1 = Release(
    "bandai-namco-1",
    "Bandai-Namco-Research-Motiondataset-1",
    "dataset-1_",
    _SPLITS / "bandai_namco_1.json",
    split_by_style=False,
    fallback_dirs=("bandai-namco-1-sample",),
)
RELEASES = {r.name: r for r in (BANDAI_1, BANDAI_2)}
NAME = BANDAI_2.name
ARCHIVE_DIRNAME = BANDAI_2.archive_dirname
SPLIT_FILE = BANDAI_2.split_file


def default_root(release: Release = BANDAI_2) -> Path:
    """Where the data is looked for when ``root`` is None.

    ``$FLOWKIT_DATA/<name>``, else ``$FLOWKIT_SHARED/data/<name>``, else
    ``<project>/../shared/data/<name>`` (for dataset-1, ``bandai-namco-1-sample`` there
    when the full release is absent).

    Args:
        release: :data:`BANDAI_2` or :data:`BANDAI_1`.
    Returns:
        the folder (it may not exist).
    """
    if os.environ.get("FLOWKIT_DATA"):
        return Path(os.environ["FLOWKIT_DATA"]) / release.name
    if os.environ.get("FLOWKIT_SHARED"):
        base = Path(os.environ["FLOWKIT_SHARED"]) / "data"
    else:
        base = Path(__file__).resolve().parents[2].parent / "shared" / "data"
    for d in (release.name,) + release.fallback_dirs:
        if (base / d).exists():
            return base / d
    return base / release.name


def _is_layout(d: Path) -> bool:
    return (d / "data").is_dir() and (d / "cfg").is_dir()


def _unpack(archive: Path, release: Release = BANDAI_2) -> Path:
    """Unpack an archive once into the cache; returns the folder with data/ and cfg/."""
    st = archive.stat()
    key = hashlib.sha256(f"{archive.name}\0{st.st_size}\0{st.st_mtime_ns}".encode()).hexdigest()[:16]
    base = cache_dir() / release.name
    dest = base / f"src-{key}"
    if not dest.is_dir():
        base.mkdir(parents=True, exist_ok=True)

        for old in base.glob(".unpack-*"):  # left by a killed unpack (never renamed into place)
            if time.time() - old.stat().st_mtime > 6 * 3600:
                shutil.rmtree(old, ignore_errors=True)
        tmp = Path(tempfile.mkdtemp(dir=base, prefix=".unpack-"))
        try:
            try:
                with tarfile.open(archive, "r:*") as tf:
                    tf.extractall(tmp, filter="data")
            except (tarfile.TarError, EOFError, lzma.LZMAError, zlib.error) as exc:
                raise ValueError(f"{archive}: cannot unpack ({type(exc).__name__}: {exc})") from None
            try:
                os.rename(tmp, dest)
            except OSError:
                if not dest.is_dir():  # another process won the race only if dest exists
                    raise
                shutil.rmtree(tmp, ignore_errors=True)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
    for cand in (dest, dest / release.archive_dirname, *sorted(p for p in dest.iterdir() if p.is_dir())):
        if _is_layout(cand):
            return cand
    raise ValueError(f"{archive}: archive has no folder with data/ and cfg/")


def _locate(root, release: Release = BANDAI_2) -> Tuple[Optional[Path], Optional[Path]]:
    """(folder with data/ + cfg/, or None; archive, or None) without unpacking anything."""
    r = Path(root) if root is not None else default_root(release)
    if not r.exists():
        raise FileNotFoundError(f"root: {r} does not exist ({release.name} folder or .tar.xz)")
    if r.is_file():
        if not r.name.endswith((".tar.xz", ".tar.gz", ".tar", ".tgz", ".txz")):
            raise ValueError(f"root: {r} is a file but not a tar archive")
        return None, r
    for cand in (r, r / release.archive_dirname):
        if _is_layout(cand):
            return cand, None
    archives = sorted(r.glob("*.tar.xz")) + sorted(r.glob("*.tar.gz"))
    if archives:
        return None, archives[0]
    hint = " (a plain folder of .bvh files loads as dataset 'bvh-folder')" if any(r.rglob("*.bvh")) else ""
    raise ValueError(f"root: {r} has neither data/ + cfg/ nor a .tar.xz archive{hint}")


def _folder_key(folder: Path) -> str:
    files = list((folder / "data").iterdir()) + list((folder / "cfg").iterdir())
    return fingerprint_files([f for f in files if f.is_file()], folder)


def resolve_source(root: Union[str, os.PathLike, None], release: Release = BANDAI_2) -> Tuple[Path, str]:
    """(folder with data/ and cfg/, cache key of the source); unpacks an archive once."""
    folder, archive = _locate(root, release)
    if archive is not None:
        return _unpack(archive, release), _archive_key(archive)
    return folder, _folder_key(folder)


def _archive_key(a: Path) -> str:
    st = a.stat()
    return hashlib.sha256(f"archive\0{a.name}\0{st.st_size}\0{st.st_mtime_ns}".encode()).hexdigest()


def _read_labels(path: Path, prefix: str) -> List[str]:
    if not path.is_file():
        raise ValueError(f"{path}: label file missing")
    out = []
    for line in path.read_text(encoding="utf-8").splitlines():
        s = line.strip()
        if s:
            out.append(s[len(prefix) :] if s.startswith(prefix) else s)
    if not out:
        raise ValueError(f"{path}: no labels")
    return out


def _parse_one(args: Tuple[str, int, int, bool]) -> Tuple[str, Optional[np.ndarray], int, int, int, str]:
    """Worker: (bvh path, n_contents, n_styles, strict) -> (stem, positions20 | None, content, style, frames30,
    error)."""
    path, n_content, n_style, strict = args
    p = Path(path)
    try:
        js = p.with_suffix(".json")
        if not js.is_file():
            raise ValueError(f"{js}: annotation file missing")
        try:
            ann = json.loads(js.read_text(encoding="utf-8"))
            content, style = int(ann["content"]), int(ann["style"])
        except (ValueError, KeyError, TypeError) as exc:
            raise ValueError(f"{js}: bad annotation ({exc})") from None
        if not (0 <= content < n_content and 0 <= style < n_style):
            raise ValueError(f"{js}: content {content} / style {style} out of range")
        m = read_bvh(p, scale=0.01, strict=strict)
        names = get_skeleton(NAME).joint_names
        drop = m.joint_names[0] == "joint_Root"
        got = tuple(m.joint_names[1:] if drop else m.joint_names)
        if got != names:
            raise ValueError(
                f"{p}: joints [{brief_list(got, 'joints')}] differ from the Bandai-Namco skeleton "
                f"[{brief_list(names, 'joints')}]"
            )
        # joint-space resampling keeps bones rigid (see resample_motion)
        x = resample_motion(m, TARGET_FPS).positions
        x = (x[:, 1:] if drop else x).astype(np.float32)
        return p.stem, x, content, style, m.num_frames, ""
    except (ValueError, OSError) as exc:
        return p.stem, None, -1, -1, 0, str(exc)


def parse_folder(
    folder: Path, on_error: str = "raise", workers: int = 2, release: Release = BANDAI_2, strict: bool = False
):
    """Parse every clip of a Bandai-Namco folder (see module docstring).

    Args:
        folder: holds data/ and cfg/. on_error: "raise" or "skip". workers: processes.
        release: which release's label prefix applies. strict: refuse frame-count mismatches.
    Returns:
        dict with names, positions (list), contents, styles, content_names, style_names,
        skipped [(file, reason)].
    """
    contents = _read_labels(folder / "cfg" / "content_label.txt", release.prefix)
    styles = _read_labels(folder / "cfg" / "style_label.txt", release.prefix)
    bvhs = sorted((folder / "data").glob("*.bvh"))
    skipped: List[Tuple[str, str]] = []
    stems = {b.stem for b in bvhs}
    for js in sorted((folder / "data").glob("*.json")):
        if js.stem not in stems:
            skipped.append((js.name, "annotation without a .bvh file"))
    if not bvhs:
        raise ValueError(f"{folder / 'data'}: no .bvh files")
    jobs = [(str(b), len(contents), len(styles), strict) for b in bvhs]
    results, notes = map_jobs(_parse_one, jobs, workers)
    names, pos, cs, ss, n30 = [], [], [], [], []
    for (stem, x, c, s, f30, err), b in zip(results, bvhs):
        if err:
            skipped.append((b.name, err))
            continue
        names.append(stem)
        pos.append(x)
        cs.append(c)
        ss.append(s)
        n30.append(f30)
    if skipped and on_error == "raise":
        lines = "\n".join(f"  {f}: {r}" for f, r in skipped)
        raise ValueError(f"{folder}: {len(skipped)} bad file(s) (on_error='skip' to leave them out):\n{lines}")
    return dict(
        names=names,
        positions=pos,
        contents=np.array(cs, np.int64),
        styles=np.array(ss, np.int64),
        content_names=contents,
        style_names=styles,
        skipped=skipped,
        frames30=np.array(n30, np.int64),
        warnings=notes,
    )


def _cache_path(key: str, on_error: str, release: Release = BANDAI_2, strict: bool = False) -> Path:
    extra = "\0strict" if strict else ""  # absent by default, so existing caches keep their names
    h = hashlib.sha256(f"{key}\0v{PREPROCESS_VERSION}\0{on_error}{extra}".encode()).hexdigest()[:20]
    return cache_dir() / release.name / f"parsed-v{PREPROCESS_VERSION}-{h}.npz"


def _load_all(
    root, on_error: str, workers: int, use_cache: bool, release: Release = BANDAI_2, strict: bool = False
) -> Dict:
    folder, archive = _locate(root, release)
    key = _archive_key(archive) if archive is not None else _folder_key(folder)
    cpath = _cache_path(key, on_error, release, strict)
    if folder is None and not (use_cache and cpath.is_file()):
        folder = _unpack(archive, release)  # only unpack when the parsed cache cannot serve
    if use_cache and cpath.is_file():
        try:
            with np.load(cpath, allow_pickle=False) as z:
                flat, lens = z["positions"], z["lengths"]
                meta = json.loads(str(z["meta"]))
            bounds = np.cumsum(lens)[:-1]
            return dict(
                names=meta["names"],
                positions=np.split(flat, bounds),
                contents=np.asarray(meta["contents"]),
                styles=np.asarray(meta["styles"]),
                content_names=meta["content_names"],
                style_names=meta["style_names"],
                skipped=[tuple(s) for s in meta["skipped"]],
                frames30=np.asarray(meta["frames30"], np.int64),
                warnings=meta.get("warnings", []),
                source=str(folder or archive),
                cache=str(cpath),
            )
        except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile) as exc:  # truncated too
            warnings.warn(f"{cpath}: unreadable cache ({exc}); re-parsing", stacklevel=2)
            if folder is None:
                folder = _unpack(archive, release)
    d = parse_folder(folder, on_error=on_error, workers=workers, release=release, strict=strict)
    lens = np.array([p.shape[0] for p in d["positions"]], np.int64)
    meta = dict(
        names=d["names"],
        contents=d["contents"].tolist(),
        styles=d["styles"].tolist(),
        content_names=d["content_names"],
        style_names=d["style_names"],
        skipped=d["skipped"],
        frames30=d["frames30"].tolist(),
        preprocess_version=PREPROCESS_VERSION,
        source_key=key,
        warnings=d["warnings"],
    )
    if use_cache and d["positions"]:
        atomic_save_npz(
            cpath, positions=np.concatenate(d["positions"]), lengths=lens, meta=np.asarray(json.dumps(meta))
        )
    d.update(source=str(folder), cache=str(cpath) if use_cache else "")
    return d


def load_bandai(
    split: str = "all",
    root=None,
    on_error: str = "raise",
    workers: int = 2,
    use_cache: bool = True,
    strict: bool = False,
    split_file=None,
    release: Release = BANDAI_2,
) -> MotionClips:
    """Bandai-Namco clips of one split (20 fps, metres, 21 joints).

    Args:
        split: "train", "test" or "all" (the committed split file, see docs).
        root: source (see module docstring); None = the shared data folder.
        on_error: "raise" on any bad file, or "skip" them (each is listed in
            ``clips.skipped`` and in a warning).
        workers: processes for the first parse. use_cache: read/write the parsed cache.
        strict: refuse a BVH whose ``Frames:`` header disagrees with its data lines.
        split_file: a split JSON to use instead of the committed one.
        release: :data:`BANDAI_2` (default) or :data:`BANDAI_1`.
    Returns:
        :class:`MotionClips`.

    Example:
        >>> load_bandai("train").num_classes  # doctest: +SKIP
        10
    """
    if split not in ("train", "test", "all"):
        raise ValueError(f"split: expected 'train', 'test' or 'all', got {split!r}")
    if on_error not in ("raise", "skip"):
        raise ValueError(f"on_error: expected 'raise' or 'skip', got {on_error!r}")
    d = _load_all(root, on_error, workers, use_cache, release, strict)
    for msg in d["warnings"]:
        warnings.warn(msg, stacklevel=2)
    if d["skipped"]:
        warnings.warn(
            f"{release.name}: skipped {len(d['skipped'])} file(s): " + "; ".join(f"{f}: {r}" for f, r in d["skipped"]),
            stacklevel=2,
        )
    clips = MotionClips(
        positions=list(d["positions"]),
        labels=d["contents"],
        label_names=list(d["content_names"]),
        names=list(d["names"]),
        fps=TARGET_FPS,
        skeleton=get_skeleton(NAME),
        styles=d["styles"],
        style_names=list(d["style_names"]),
        dataset=release.name,
        split="all",
        skipped=d["skipped"],
        source=d["source"],
        cache_file=d["cache"],
        source_frames=d["frames30"],
        source_fps=30.0,
    )
    if split == "all":
        return clips
    path = Path(split_file) if split_file else release.split_file
    sp = read_split(path)
    wanted = set(sp[split])
    index = [i for i, n in enumerate(clips.names) if n in wanted]
    known = set(sp["train"]) | set(sp["test"])
    unknown = [n for n in clips.names if n not in known]
    if unknown:
        warnings.warn(
            f"{release.name}: {len(unknown)} clip(s) are in no split of {path.name} "
            f"(e.g. {unknown[:3]}); they appear only in split='all' (write a split for this "
            f"source with 'flowkit-motion data split {release.name} --root ...')",
            stacklevel=2,
        )
    return clips.subset(index, split=split)


def load_bandai1(
    split: str = "all",
    root=None,
    on_error: str = "raise",
    workers: int = 2,
    use_cache: bool = True,
    strict: bool = False,
    split_file=None,
) -> MotionClips:
    """Bandai-Namco-Research-Motiondataset-1 clips (see :func:`load_bandai`).

    Same skeleton, rate and preprocessing as dataset-2; label names lose their
    ``dataset-1_`` prefix; clips whose whole-body motion sits on ``joint_Root`` keep it
    (FK composes joint_Root and Hips). The committed split covers the 22-clip sample in
    ``../shared/data/bandai-namco-1-sample``; for the full release pass ``split_file``
    written by ``flowkit-motion data split bandai-namco-1 --root PATH --out FILE``.

    Example:
        >>> load_bandai1().label_names[:3]  # doctest: +SKIP
        ['walk', 'run', 'dash']
    """
    return load_bandai(
        split=split,
        root=root,
        on_error=on_error,
        workers=workers,
        use_cache=use_cache,
        strict=strict,
        split_file=split_file,
        release=BANDAI_1,
    )
