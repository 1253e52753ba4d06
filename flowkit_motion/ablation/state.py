"""Resume state of an ablation run: one JSON file per finished row, written atomically.

A row's file is ``<out>/rows/<row id>-<hash>.json`` where the hash covers everything the
measurement depends on (profile sizes, the resolved method config of its training, the
sampler options, snap, seed). A killed run leaves no half-written file (temp + rename),
and a rerun skips every row whose file exists with the same hash; a changed setting
changes the hash, so the stale row is recomputed instead of reused.

Example:
    >>> h = config_hash({"a": 1})
    >>> len(h)
    12
"""

from __future__ import annotations

import hashlib
import json
import os
import platform
import subprocess
import time
from pathlib import Path
from typing import Any, Mapping, Optional

import torch

from flowkit.fileio import atomic_write_json, atomic_write_text  # noqa: F401  (re-exported)


def config_hash(obj: Any) -> str:
    """12 hex digits of the SHA-256 of ``obj`` as canonical JSON."""
    text = json.dumps(obj, sort_keys=True, default=str, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:12]


class RowStore:
    """Finished rows under ``<out>/rows``.

    Args:
        out: the ablation output folder.
    """

    def __init__(self, out: Path) -> None:
        self.folder = Path(out) / "rows"

    def path(self, row_id: str, digest: str) -> Path:
        return self.folder / f"{row_id}-{digest}.json"

    def get(self, row_id: str, digest: str) -> Optional[dict[str, Any]]:
        """The stored row, or None when it was not finished with this hash.

        Raises:
            ValueError: the file exists but is not valid JSON (names the file).
        """
        path = self.path(row_id, digest)
        if not path.is_file():
            return None
        try:
            return json.loads(path.read_text())
        except json.JSONDecodeError as exc:
            raise ValueError(f"{path}: corrupt row state ({exc}); delete it to recompute the row") from exc

    def find_same_measurement(self, digest: str) -> Optional[dict[str, Any]]:
        """A finished row of ANOTHER id with the same measurement hash (e.g. cond-dsdfm = coupler-exact_ot)."""
        if not self.folder.is_dir():
            return None
        for path in sorted(self.folder.glob(f"*-{digest}.json")):
            return json.loads(path.read_text())
        return None

    def put(self, row: Mapping[str, Any]) -> Path:
        return atomic_write_json(self.path(row["id"], row["hash"]), dict(row))

    def all(self) -> list[dict[str, Any]]:
        """Every finished row on disk (any hash), oldest first."""
        if not self.folder.is_dir():
            return []
        rows = []
        for path in sorted(self.folder.glob("*.json"), key=lambda p: p.stat().st_mtime):
            rows.append(json.loads(path.read_text()))
        return rows


def git_commit(root: Optional[Path] = None) -> str:
    """``git rev-parse HEAD`` (+ "-dirty" when the tree has changes), or "unknown"."""
    root = Path(root or Path(__file__).resolve().parents[2])
    try:
        head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True, timeout=10)
        if head.returncode != 0:
            return "unknown"
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no"],
            cwd=root,
            capture_output=True,
            text=True,
            timeout=20,
        )
        return head.stdout.strip() + ("-dirty" if dirty.stdout.strip() else "")
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def device_description(device: torch.device) -> str:
    """The accelerator's name, or the CPU with its core / torch thread counts."""
    if device.type == "cuda":
        return f"cuda: {torch.cuda.get_device_name(device)}"
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return f"cpu: {cpu}, {os.cpu_count()} cores, {torch.get_num_threads()} torch threads"


def provenance(device: torch.device, seed: int, profile: str, commit: str) -> dict[str, Any]:
    """What every row records about where it was measured."""
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else None
    return {
        "device": device_description(device),
        "commit": commit,
        "seed": seed,
        "profile": profile,
        "torch": torch.__version__,
        "python": platform.python_version(),
        "host": platform.node(),
        "load_average_1min": None if load is None else round(load, 2),
        "date": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }


__all__ = [
    "RowStore",
    "atomic_write_json",
    "atomic_write_text",
    "config_hash",
    "device_description",
    "git_commit",
    "provenance",
]
