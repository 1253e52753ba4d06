"""Cache folder for derived data and atomic-write helpers."""

from __future__ import annotations

import hashlib
import os
from pathlib import Path
from typing import Iterable, Union

import numpy as np

from flowkit.fileio import atomic_path

__all__ = ["cache_dir", "atomic_save_npz", "fingerprint_files"]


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
