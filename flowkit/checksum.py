"""SHA-256 of weight files, recorded when written and verified before loading.

A run records ``{"relative/path": "<hex>"}`` beside its files (e.g. in meta.json);
:func:`verify_file` refuses a truncated or altered file with a one-line
:class:`ChecksumError` naming it, before any byte reaches ``torch.load``.

Example:
    >>> import tempfile, pathlib
    >>> p = pathlib.Path(tempfile.mkdtemp()) / "w.bin"
    >>> _ = p.write_bytes(b"weights")
    >>> digest = sha256_file(p)
    >>> verify_file(p, digest) == p
    True
    >>> _ = p.write_bytes(b"weightz")
    >>> try:
    ...     verify_file(p, digest, "weights")
    ... except ChecksumError as exc:
    ...     print("is corrupt or was altered" in str(exc))
    True
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path
from typing import Union


class ChecksumError(RuntimeError):
    """A file's SHA-256 differs from the recorded one (or the file is missing)."""


def sha256_file(path: Union[str, os.PathLike], chunk: int = 1 << 20) -> str:
    """Hex SHA-256 of a file's content.

    Args:
        path: the file.
        chunk: bytes read at a time.

    Returns:
        64 lowercase hex digits.
    """
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(chunk), b""):
            h.update(block)
    return h.hexdigest()


def verify_file(path: Union[str, os.PathLike], expected: str, what: str = "file") -> Path:
    """Check ``path`` against its recorded digest.

    Args:
        path: the file.
        expected: the recorded hex SHA-256.
        what: the kind of file, for the message (e.g. "stage-2 weights").

    Returns:
        ``path`` as a Path.

    Raises:
        ChecksumError: missing file or different digest (message names the file).
    """
    path = Path(path)
    if not path.is_file():
        raise ChecksumError(f"{what} {path} is missing")
    actual = sha256_file(path)
    if actual != expected:
        raise ChecksumError(
            f"{what} {path} is corrupt or was altered: its SHA-256 {actual[:12]}... differs from "
            f"the recorded {str(expected)[:12]}... (size {path.stat().st_size} bytes)"
        )
    return path


__all__ = ["ChecksumError", "sha256_file", "verify_file"]
