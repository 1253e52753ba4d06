"""The state of a run folder: which stages finished, and the SHA-256 of their weight files.

``meta.json`` is written when a run starts (``"complete": false``), updated when each
stage finishes (``stages.<name>``, ``checksums.<file>``) and marked ``"complete": true``
last, after every stage. Loading verifies each weight file against its recorded digest;
runs written before digests were recorded load with a note.

Example:
    >>> import tempfile, pathlib
    >>> run = pathlib.Path(tempfile.mkdtemp())
    >>> write_progress(run, {"complete": False, "stages": {}, "checksums": {}})["complete"]
    False
    >>> read_meta_file(run)["stages"]
    {}
"""
from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any, Optional

from flowkit.checksum import sha256_file, verify_file
from flowkit.fileio import atomic_write_json

META_NAME = "meta.json"


def read_meta_file(run_dir: Path) -> Optional[dict[str, Any]]:
    """``run_dir/meta.json`` as a dict, or None when missing.

    Raises:
        ValueError: the file is not JSON or not a JSON object (message names the file and line).
    """
    path = Path(run_dir) / META_NAME
    if not path.is_file():
        return None
    try:
        meta = json.loads(path.read_text(encoding="utf-8"))
    except UnicodeDecodeError as exc:
        raise ValueError(f"{path} is not a text file ({exc.reason})") from exc
    except json.JSONDecodeError as exc:
        raise ValueError(f"{path} is not valid JSON (line {exc.lineno}, column {exc.colno}: {exc.msg})") from exc
    if not isinstance(meta, dict):
        raise ValueError(f"{path} must hold a JSON object, got {type(meta).__name__}")
    return meta


def write_progress(run_dir: Path, meta: dict[str, Any]) -> dict[str, Any]:
    """Write ``meta`` atomically as ``run_dir/meta.json``; returns it."""
    atomic_write_json(Path(run_dir) / META_NAME, meta)
    return meta


def record_file(meta: dict[str, Any], run_dir: Path, rel: Path) -> str:
    """Store the SHA-256 of ``run_dir/rel`` in ``meta["checksums"]``; returns it."""
    digest = sha256_file(Path(run_dir) / rel)
    meta.setdefault("checksums", {})[Path(rel).as_posix()] = digest
    return digest


_NOTED: set[str] = set()


def verify_run_file(run_dir: Path, meta: Optional[dict[str, Any]], rel: Path, what: str) -> Path:
    """Check ``run_dir/rel`` against the digest recorded in ``meta`` (a note when none is).

    Raises:
        ChecksumError: the file differs from the recorded digest (message names it).
        FileNotFoundError: the file is missing.
    """
    path = Path(run_dir) / rel
    if not path.is_file():
        raise FileNotFoundError(f"{what} {path} is missing")
    digest = ((meta or {}).get("checksums") or {}).get(Path(rel).as_posix())
    if digest is None:
        key = str(Path(run_dir).resolve())
        if key not in _NOTED:
            _NOTED.add(key)
            print(f"flowkit_motion: note: run {run_dir} records no checksums (written by an older version); "
                  "its weight files are loaded unverified", file=sys.stderr)
        return path
    return verify_file(path, digest, what)


__all__ = ["META_NAME", "read_meta_file", "record_file", "verify_run_file", "write_progress"]
