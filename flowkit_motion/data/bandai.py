"""Bandai-Namco-Research-Motiondataset-2: parse, resample to 20 fps, cache, split.

Sources accepted as ``root``: the original layout (a folder holding ``data/*.bvh``,
``data/*.json`` and ``cfg/*.txt``), a folder containing that folder, the packed
``.tar.xz`` archive, or a folder holding the archive (../shared/data/bandai-namco-2/).
An archive is unpacked once into ``cache_dir()/bandai-namco-2/`` (into a temporary
folder first, then renamed, so a killed unpack leaves nothing half-done).

Preprocessing (PREPROCESS_VERSION): BVH -> FK world positions -> centimetres to metres ->
drop the constant ``joint_Root`` (21 joints, Hips is the root) -> resampling at t = k / 20 s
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
import warnings
import zlib
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Dict, List, Optional, Sequence, Tuple, Union

import numpy as np

from flowkit_motion.data.bvh import read_bvh, resample_motion
from flowkit_motion.data.cache import atomic_save_npz, cache_dir, fingerprint_files
from flowkit_motion.data.clips import MotionClips
from flowkit_motion.data.skeletons import get_skeleton

__all__ = ["PREPROCESS_VERSION", "NAME", "load_bandai", "resolve_source", "parse_folder",
           "make_split", "SPLIT_FILE", "default_root"]

NAME = "bandai-namco-2"
PREPROCESS_VERSION = 3
TARGET_FPS = 20.0
ARCHIVE_DIRNAME = "Bandai-Namco-Research-Motiondataset-2"
SPLIT_FILE = Path(__file__).resolve().parent / "splits" / "bandai_namco_2.json"
_PREFIX = "dataset-2_"


def default_root() -> Path:
    """Where the data is looked for when ``root`` is None.

    ``$FLOWKIT_DATA/bandai-namco-2``, else ``$FLOWKIT_SHARED/data/bandai-namco-2``, else
    ``<project>/../shared/data/bandai-namco-2``.
    """
    if os.environ.get("FLOWKIT_DATA"):
        return Path(os.environ["FLOWKIT_DATA"]) / NAME
    if os.environ.get("FLOWKIT_SHARED"):
        return Path(os.environ["FLOWKIT_SHARED"]) / "data" / NAME
    return Path(__file__).resolve().parents[2].parent / "shared" / "data" / NAME


def _is_layout(d: Path) -> bool:
    return (d / "data").is_dir() and (d / "cfg").is_dir()


def _unpack(archive: Path) -> Path:
    """Unpack an archive once into the cache; returns the folder with data/ and cfg/."""
    st = archive.stat()
    key = hashlib.sha256(f"{archive.name}\0{st.st_size}\0{st.st_mtime_ns}".encode()).hexdigest()[:16]
    base = cache_dir() / NAME
    dest = base / f"src-{key}"
    if not dest.is_dir():
        base.mkdir(parents=True, exist_ok=True)
        import time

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
    for cand in (dest, dest / ARCHIVE_DIRNAME, *sorted(p for p in dest.iterdir() if p.is_dir())):
        if _is_layout(cand):
            return cand
    raise ValueError(f"{archive}: archive has no folder with data/ and cfg/")


def _locate(root) -> Tuple[Optional[Path], Optional[Path]]:
    """(folder with data/ + cfg/, or None; archive, or None) without unpacking anything."""
    r = Path(root) if root is not None else default_root()
    if not r.exists():
        raise FileNotFoundError(f"root: {r} does not exist (Bandai-Namco-2 folder or .tar.xz)")
    if r.is_file():
        if not r.name.endswith((".tar.xz", ".tar.gz", ".tar", ".tgz", ".txz")):
            raise ValueError(f"root: {r} is a file but not a tar archive")
        return None, r
    for cand in (r, r / ARCHIVE_DIRNAME):
        if _is_layout(cand):
            return cand, None
    archives = sorted(r.glob("*.tar.xz")) + sorted(r.glob("*.tar.gz"))
    if archives:
        return None, archives[0]
    raise ValueError(f"root: {r} has neither data/ + cfg/ nor a .tar.xz archive")


def _folder_key(folder: Path) -> str:
    files = list((folder / "data").iterdir()) + list((folder / "cfg").iterdir())
    return fingerprint_files([f for f in files if f.is_file()], folder)


def resolve_source(root: Union[str, os.PathLike, None]) -> Tuple[Path, str]:
    """(folder with data/ and cfg/, cache key of the source); unpacks an archive once."""
    folder, archive = _locate(root)
    if archive is not None:
        return _unpack(archive), _archive_key(archive)
    return folder, _folder_key(folder)


def _archive_key(a: Path) -> str:
    st = a.stat()
    return hashlib.sha256(f"archive\0{a.name}\0{st.st_size}\0{st.st_mtime_ns}".encode()).hexdigest()


def _read_labels(path: Path) -> List[str]:
    if not path.is_file():
        raise ValueError(f"{path}: label file missing")
    out = []
    for line in path.read_text(encoding="utf-8").splitlines():
        s = line.strip()
        if s:
            out.append(s[len(_PREFIX):] if s.startswith(_PREFIX) else s)
    if not out:
        raise ValueError(f"{path}: no labels")
    return out


def _parse_one(args: Tuple[str, int, int]) -> Tuple[str, Optional[np.ndarray], int, int, int, str]:
    """Worker: (bvh path, n_contents, n_styles) -> (stem, positions20 | None, content, style, frames30, error)."""
    path, n_content, n_style = args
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
        m = read_bvh(p, scale=0.01)
        names = get_skeleton(NAME).joint_names
        drop = m.joint_names[0] == "joint_Root"
        if drop and np.abs(m.positions[:, 0]).max() > 1e-9:
            raise ValueError(f"{p}: joint_Root moves; expected it constant at the origin")
        got = tuple(m.joint_names[1:] if drop else m.joint_names)
        if got != names:
            raise ValueError(f"{p}: joints {got} differ from the bandai-namco-2 skeleton")
        # joint-space resampling keeps bones rigid (see resample_motion)
        x = resample_motion(m, TARGET_FPS).positions
        x = (x[:, 1:] if drop else x).astype(np.float32)
        return p.stem, x, content, style, m.num_frames, ""
    except (ValueError, OSError) as exc:
        return p.stem, None, -1, -1, 0, str(exc)


def parse_folder(folder: Path, on_error: str = "raise", workers: int = 2):
    """Parse every clip of a Bandai-Namco-2 folder (see module docstring).

    Returns:
        dict with names, positions (list), contents, styles, content_names, style_names,
        skipped [(file, reason)].
    """
    contents = _read_labels(folder / "cfg" / "content_label.txt")
    styles = _read_labels(folder / "cfg" / "style_label.txt")
    bvhs = sorted((folder / "data").glob("*.bvh"))
    skipped: List[Tuple[str, str]] = []
    stems = {b.stem for b in bvhs}
    for js in sorted((folder / "data").glob("*.json")):
        if js.stem not in stems:
            skipped.append((js.name, "annotation without a .bvh file"))
    if not bvhs:
        raise ValueError(f"{folder / 'data'}: no .bvh files")
    jobs = [(str(b), len(contents), len(styles)) for b in bvhs]
    import multiprocessing as mp

    if workers > 1 and len(jobs) > 16 and "fork" in mp.get_all_start_methods():
        # fork: workers run only numpy code, and unlike spawn it needs no `if __name__ ==
        # "__main__"` guard in the caller's script
        with ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("fork")) as ex:
            results = list(ex.map(_parse_one, jobs, chunksize=max(1, len(jobs) // (workers * 8))))
    else:
        results = [_parse_one(j) for j in jobs]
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
    return dict(names=names, positions=pos, contents=np.array(cs, np.int64), styles=np.array(ss, np.int64),
                content_names=contents, style_names=styles, skipped=skipped,
                frames30=np.array(n30, np.int64))


def _cache_path(key: str, on_error: str) -> Path:
    h = hashlib.sha256(f"{key}\0v{PREPROCESS_VERSION}\0{on_error}".encode()).hexdigest()[:20]
    return cache_dir() / NAME / f"parsed-v{PREPROCESS_VERSION}-{h}.npz"


def _load_all(root, on_error: str, workers: int, use_cache: bool) -> Dict:
    folder, archive = _locate(root)
    key = _archive_key(archive) if archive is not None else _folder_key(folder)
    cpath = _cache_path(key, on_error)
    if folder is None and not (use_cache and cpath.is_file()):
        folder = _unpack(archive)  # only unpack when the parsed cache cannot serve
    if use_cache and cpath.is_file():
        try:
            with np.load(cpath, allow_pickle=False) as z:
                flat, lens = z["positions"], z["lengths"]
                meta = json.loads(str(z["meta"]))
            bounds = np.cumsum(lens)[:-1]
            return dict(names=meta["names"], positions=np.split(flat, bounds), contents=np.asarray(meta["contents"]),
                        styles=np.asarray(meta["styles"]), content_names=meta["content_names"],
                        style_names=meta["style_names"], skipped=[tuple(s) for s in meta["skipped"]],
                        frames30=np.asarray(meta["frames30"], np.int64),
                        source=str(folder or archive), cache=str(cpath))
        except (OSError, ValueError, KeyError) as exc:
            warnings.warn(f"{cpath}: unreadable cache ({exc}); re-parsing")
            if folder is None:
                folder = _unpack(archive)
    d = parse_folder(folder, on_error=on_error, workers=workers)
    lens = np.array([p.shape[0] for p in d["positions"]], np.int64)
    meta = dict(names=d["names"], contents=d["contents"].tolist(), styles=d["styles"].tolist(),
                content_names=d["content_names"], style_names=d["style_names"], skipped=d["skipped"],
                frames30=d["frames30"].tolist(), preprocess_version=PREPROCESS_VERSION, source_key=key)
    if use_cache and d["positions"]:
        atomic_save_npz(cpath, positions=np.concatenate(d["positions"]), lengths=lens,
                        meta=np.asarray(json.dumps(meta)))
    d.update(source=str(folder), cache=str(cpath) if use_cache else "")
    return d


def make_split(names: Sequence[str], contents: Sequence[int], styles: Sequence[int],
               test_fraction: float = 0.2, seed: int = 0) -> Dict[str, List[str]]:
    """Deterministic split stratified by (action, style).

    Each (content, style) cell's names are sorted, shuffled with one numpy Generator
    seeded by ``seed`` (cells visited in sorted order), and the first
    round(test_fraction * n) (at least 1 when n >= 2) go to "test".
    """
    cells: Dict[Tuple[int, int], List[str]] = {}
    for n, c, s in zip(names, contents, styles):
        cells.setdefault((int(c), int(s)), []).append(n)
    gen = np.random.default_rng(seed)
    train, test = [], []
    for cell in sorted(cells):
        members = sorted(cells[cell])
        perm = gen.permutation(len(members))
        k = int(round(test_fraction * len(members)))
        if len(members) >= 2:
            k = max(k, 1)
        test += [members[i] for i in perm[:k]]
        train += [members[i] for i in perm[k:]]
    return {"train": sorted(train), "test": sorted(test)}


def _read_split() -> Dict[str, List[str]]:
    if not SPLIT_FILE.is_file():
        raise FileNotFoundError(f"{SPLIT_FILE}: split file missing (regenerate with make_split)")
    d = json.loads(SPLIT_FILE.read_text())
    return {"train": d["train"], "test": d["test"]}


def load_bandai(split: str = "all", root=None, on_error: str = "raise", workers: int = 2,
                use_cache: bool = True) -> MotionClips:
    """Bandai-Namco-2 clips of one split (20 fps, metres, 21 joints).

    Args:
        split: "train", "test" or "all" (the committed split file, see docs).
        root: source (see module docstring); None = the shared data folder.
        on_error: "raise" on any bad file, or "skip" them (each is listed in
            ``clips.skipped`` and in a warning).
        workers: processes for the first parse. use_cache: read/write the parsed cache.
    Returns:
        :class:`MotionClips`.
    """
    if split not in ("train", "test", "all"):
        raise ValueError(f"split: expected 'train', 'test' or 'all', got {split!r}")
    if on_error not in ("raise", "skip"):
        raise ValueError(f"on_error: expected 'raise' or 'skip', got {on_error!r}")
    d = _load_all(root, on_error, workers, use_cache)
    if d["skipped"]:
        warnings.warn(f"{NAME}: skipped {len(d['skipped'])} file(s): " +
                      "; ".join(f"{f}: {r}" for f, r in d["skipped"]), stacklevel=2)
    clips = MotionClips(positions=list(d["positions"]), labels=d["contents"], label_names=list(d["content_names"]),
                        names=list(d["names"]), fps=TARGET_FPS, skeleton=get_skeleton(NAME), styles=d["styles"],
                        style_names=list(d["style_names"]), dataset=NAME, split="all", skipped=d["skipped"],
                        source=d["source"], cache_file=d["cache"], source_frames=d["frames30"], source_fps=30.0)
    if split == "all":
        return clips
    sp = _read_split()
    wanted = set(sp[split])
    index = [i for i, n in enumerate(clips.names) if n in wanted]
    known = set(sp["train"]) | set(sp["test"])
    unknown = [n for n in clips.names if n not in known]
    if unknown:
        warnings.warn(f"{NAME}: {len(unknown)} clip(s) are in no split of {SPLIT_FILE.name} "
                      f"(e.g. {unknown[:3]}); they appear only in split='all'", stacklevel=2)
    return clips.subset(index, split=split)
