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


__all__ = ["ChecksumError", "load_failure", "sha256_file", "verify_file"]


def load_failure(exc: BaseException) -> str:
    """One line saying why ``torch.load(..., weights_only=True)`` refused a file.

    A file holding Python objects is named as such, without torch's advice to retry with
    ``weights_only=False`` (which would run the code a poisoned file carries).

    Example:
        >>> import pickle
        >>> advice = "Weights only load failed. Re-running `torch.load` with `weights_only` set to `False` ..."
        >>> load_failure(pickle.UnpicklingError(advice + chr(10) + "Trying to load unsupported GLOBAL posix.system"))
        'it holds Python objects, not only weights (unsupported GLOBAL posix.system); refused'
    """
    msg = str(exc)
    if "Weights only load failed" in msg:
        detail = next((line.strip() for line in msg.splitlines()[1:] if "GLOBAL" in line or "Unsupported" in line), "")
        detail = detail.replace("Trying to load u", "u").split(" whose module")[0]
        return f"it holds Python objects, not only weights{f' ({detail})' if detail else ''}; refused"
    first = msg.splitlines()[0] if msg else ""
    return f"{type(exc).__name__}: {first}" if first else type(exc).__name__
