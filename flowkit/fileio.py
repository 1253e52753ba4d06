"""Atomic file writes: a killed process leaves the old file or the new one, never half of one.

Every writer in flowkit and flowkit_motion goes through :func:`atomic_path`: write to a
temporary file in the destination folder, flush and fsync it, rename it over the final
name, fsync the folder. On any exception the temporary file is removed and the
destination is untouched.

Example:
    >>> import tempfile, pathlib
    >>> out = pathlib.Path(tempfile.mkdtemp()) / "table.md"
    >>> with atomic_path(out) as tmp:
    ...     _ = tmp.write_text("| a |\\n")
    >>> out.read_text()
    '| a |\\n'
"""

from __future__ import annotations

import contextlib
import json
import os
import tempfile
from pathlib import Path
from typing import Any, Iterator, Union

PathLike = Union[str, "os.PathLike[str]"]


def fsync_dir(folder: PathLike) -> None:
    """fsync a directory so a rename inside it survives a power loss (POSIX only)."""
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return  # e.g. Windows: directories cannot be opened
    try:
        os.fsync(fd)
    except OSError:
        pass  # some file systems refuse fsync on directories; the rename still happened
    finally:
        os.close(fd)


@contextlib.contextmanager
def atomic_path(path: PathLike, mode: int = 0o644) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; on success it replaces ``path`` atomically.

    Args:
        path: the destination; its folder is created if missing.
        mode: permission bits of the result (mkstemp's default 0600 would hide shared
            caches and exported files from other users).

    Yields:
        The temporary file's path (same folder and suffix as ``path``), to be written by
        any library (``np.savez``, ``torch.save``, matplotlib, ...).
    """
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, name = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp" + path.suffix)
    except OSError as exc:  # e.g. a read-only folder: name the target, not the temporary file
        raise type(exc)(exc.errno, exc.strerror or str(exc), str(path)) from exc
    os.close(fd)
    tmp = Path(name)
    try:
        yield tmp
        with open(tmp, "rb+") as fh:
            os.fsync(fh.fileno())
        os.chmod(tmp, mode)
        os.replace(tmp, path)
    except OSError as exc:
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()
        if exc.errno is not None and (exc.filename is None or str(exc.filename) == str(tmp)):
            # a write through a file object (or into the temp file) names no file; name the real one
            raise type(exc)(exc.errno, exc.strerror or str(exc), str(path)) from exc
        raise
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()
        raise
    fsync_dir(path.parent)


def atomic_write_bytes(path: PathLike, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically; returns the path."""
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)
    return Path(path)


def atomic_write_text(path: PathLike, text: str) -> Path:
    """Write ``text`` (UTF-8, LF line ends) to ``path`` atomically; returns the path."""
    return atomic_write_bytes(path, text.encode("utf-8"))


def atomic_write_json(path: PathLike, data: Any) -> Path:
    """Write ``data`` as indented JSON to ``path`` atomically; returns the path."""
    return atomic_write_text(path, json.dumps(data, indent=2, default=str) + "\n")
