"""The run folder: resolved config, code version, metrics log and TensorBoard events.

Layout (rank 0 writes it)::

    run_dir/
      config.toml        resolved TrainConfig (re-runnable: TrainConfig.load(...))
      version.json       flowkit / torch / python versions, git commit, command line
      metrics.jsonl      one JSON object per logged step
      metrics.csv        the same records as CSV rows (flowkit.train.metrics_csv)
      tensorboard/       event files, when the tensorboard package is installed
      checkpoints/       ckpt-<step>.pt (last K), best.pt (hard link to the best one)
"""

from __future__ import annotations

import json
import math
import platform
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import torch

import flowkit
from flowkit.fileio import atomic_write_text
from flowkit.train.config import TrainConfig


def code_version() -> dict[str, Any]:
    """Versions and, when the package sits in a git checkout, its commit and dirtiness."""
    here = Path(flowkit.__file__).resolve().parent
    info: dict[str, Any] = {
        "flowkit": getattr(flowkit, "__version__", None),
        "torch": torch.__version__,
        "python": platform.python_version(),
        "git_commit": None,
        "git_dirty": None,
        "command": sys.argv,
        "host": platform.node(),
        "started": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }
    try:
        commit = subprocess.run(
            ["git", "-C", str(here), "rev-parse", "HEAD"], capture_output=True, text=True, timeout=10
        )
        if commit.returncode == 0:
            info["git_commit"] = commit.stdout.strip()
            status = subprocess.run(
                ["git", "-C", str(here), "status", "--porcelain"], capture_output=True, text=True, timeout=10
            )
            info["git_dirty"] = bool(status.stdout.strip()) if status.returncode == 0 else None
    except (OSError, subprocess.SubprocessError):
        pass  # no git: versions alone identify the code
    return info


class RunLog:
    """Metrics lines (JSON lines) and optional TensorBoard scalars for rank 0."""

    def __init__(self, run_dir: Path, tensorboard: bool) -> None:
        self.path = run_dir / "metrics.jsonl"
        self._file = open(self.path, "a", encoding="utf-8")
        self._tb = None
        if tensorboard:
            try:
                from torch.utils.tensorboard import SummaryWriter
            except Exception:  # tensorboard not installed: the JSON lines are the log
                SummaryWriter = None
            if SummaryWriter is not None:
                self._tb = SummaryWriter(log_dir=str(run_dir / "tensorboard"))

    def write(self, record: dict[str, Any]) -> None:
        clean = {k: (v if not isinstance(v, float) or math.isfinite(v) else str(v)) for k, v in record.items()}
        try:
            self._file.write(json.dumps(clean) + "\n")
            self._file.flush()
        except OSError as exc:  # e.g. a full disk: say which file
            raise type(exc)(exc.errno, exc.strerror or str(exc), str(self.path)) from exc
        if self._tb is not None:
            step = int(record["step"])
            for k, v in record.items():
                if k != "step" and isinstance(v, (int, float)) and not isinstance(v, bool):
                    self._tb.add_scalar(k, v, step)

    def close(self) -> None:
        self._file.close()
        if self._tb is not None:
            self._tb.close()


def truncate_metrics(path: Path, last_step: int) -> None:
    """Drop metric lines after ``last_step`` (logged by a run killed after its last
    checkpoint; the resumed run logs those steps again) and any torn last line."""
    if not path.exists():
        return
    kept = []
    for line in path.read_text(encoding="utf-8").splitlines():
        try:
            rec = json.loads(line)
        except json.JSONDecodeError:
            continue
        if isinstance(rec, dict) and int(rec.get("step", 0)) <= last_step:
            kept.append(line)
    atomic_write_text(path, "".join(k + "\n" for k in kept))


def prepare(run_dir: Path, config: TrainConfig, resume: bool) -> None:
    """Create the folder and write config + version (a resumed run keeps the first
    run's version.json and adds version-resumed-<n>.json)."""
    run_dir.mkdir(parents=True, exist_ok=True)
    (run_dir / "checkpoints").mkdir(exist_ok=True)
    config.save(run_dir / "config.toml")
    info = json.dumps(code_version(), indent=2) + "\n"
    if resume and (run_dir / "version.json").exists():
        n = 1
        while (run_dir / f"version-resumed-{n}.json").exists():
            n += 1
        atomic_write_text(run_dir / f"version-resumed-{n}.json", info)
    else:
        atomic_write_text(run_dir / "version.json", info)
