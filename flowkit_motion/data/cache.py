"""Cache folder for derived data and atomic-write helpers."""

from __future__ import annotations

import hashlib
import os
import warnings
import zipfile
from pathlib import Path
from typing import Iterable, Optional, Sequence, Union

import numpy as np

from flowkit.fileio import atomic_path

__all__ = ["cache_dir", "atomic_save_npz", "fingerprint_files", "load_cached_npz"]


def cache_dir() -> Path:
    """Folder for derived data (unpacked archives, parsed arrays, trained evaluators).

    ``$FLOWKIT_CACHE`` if set, else ``$XDG_CACHE_HOME/flowkit`` (the XDG base-directory
    convention), else ``~/.cache/flowkit``; created on first use. Never inside ../shared or
    the repository.

    Returns:
        the folder (created).

    Example:
        >>> cache_dir()  # doctest: +SKIP
        PosixPath('.../.cache/flowkit')
    """
    env = os.environ.get("FLOWKIT_CACHE")
    xdg = os.environ.get("XDG_CACHE_HOME")
    if env:
        path = Path(env).expanduser()
    elif xdg and Path(xdg).is_absolute():  # the spec says to ignore a relative value
        path = Path(xdg) / "flowkit"
    else:
        path = Path.home() / ".cache" / "flowkit"
    path.mkdir(parents=True, exist_ok=True)
    return path


def atomic_save_npz(path: Union[str, os.PathLike], **arrays) -> Path:
    """``np.savez`` to a temporary file in the same folder, then ``os.replace``."""
    with atomic_path(path) as tmp, open(tmp, "wb") as fh:
        np.savez(fh, **arrays)  # a file object: np.savez would append ".npz" to a name
    return Path(path)


def fingerprint_files(paths: Iterable[Path], base: Path) -> str:
    """SHA-256 over (relative name, size, mtime_ns) of each file: cheap change detection."""
    h = hashlib.sha256()
    for p in sorted(paths):
        st = p.stat()
        h.update(f"{p.relative_to(base)}\0{st.st_size}\0{st.st_mtime_ns}\n".encode())
    return h.hexdigest()


def load_cached_npz(path: Union[str, os.PathLike], keys: Sequence[str]) -> Optional[dict]:
    """The arrays ``keys`` of the cache file ``path``, or None when it must be rebuilt.

    A missing file is None silently; an unreadable one (truncated, not a zip, an object
    array, a key missing) is None with one warning naming the file, so the caller
    recomputes and rewrites it: a cache heals itself instead of breaking its command.

    Example:
        >>> import tempfile, pathlib, warnings
        >>> p = pathlib.Path(tempfile.mkdtemp()) / "bad.npz"
        >>> _ = p.write_bytes(b"PK\x03\x04 truncated")
        >>> with warnings.catch_warnings(record=True) as w:
        ...     warnings.simplefilter("always")
        ...     print(load_cached_npz(p, ["features"]), "unreadable cache" in str(w[0].message))
        None True
    """
    path = Path(path)
    if not path.is_file():
        return None
    try:
        # our own file object: np.load leaves its own open when the zip is unreadable
        with open(path, "rb") as fh:
            if not zipfile.is_zipfile(fh):
                raise ValueError("not a zip file")
            fh.seek(0)
            with np.load(fh, allow_pickle=False) as z:
                return {k: z[k] for k in keys}
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile) as exc:
        reason = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        warnings.warn(f"{path}: unreadable cache ({reason}); recomputing it", stacklevel=2)
        return None
