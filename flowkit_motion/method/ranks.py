"""torchrun: which launch and rank this process is, stage 1 trained in one process, and
the ranks above 0 waiting for rank 0's stage 1.

Under torchrun rank 0 owns the run folder and trains the VQ-VAE alone (DDP would not
average its EMA codebook); the other ranks wait for it, then every rank trains stage 2.

Example:
    >>> launch_token()  # not under torchrun
    (None, 0)
"""

from __future__ import annotations

import contextlib
import os
import time
from pathlib import Path
from typing import Any, Iterator, Optional

from flowkit_motion.method import rundir


def launch_token() -> tuple[Optional[str], int]:
    """(an id shared by the ranks of this torchrun launch, this rank); (None, 0) alone."""
    if int(os.environ.get("WORLD_SIZE", "1") or 1) <= 1:
        return None, 0
    parts = [
        os.environ.get(k, "")
        for k in ("TORCHELASTIC_RUN_ID", "MASTER_ADDR", "MASTER_PORT", "TORCHELASTIC_RESTART_COUNT")
    ]
    return "-".join(parts), int(os.environ.get("RANK", "0"))


@contextlib.contextmanager
def one_process() -> Iterator[None]:
    """Hide torchrun's WORLD_SIZE so that the Trainer inside trains in this process alone."""
    saved = os.environ.get("WORLD_SIZE")
    if saved is not None:
        os.environ["WORLD_SIZE"] = "1"
    try:
        yield
    finally:
        if saved is not None:
            os.environ["WORLD_SIZE"] = saved


def wait_for_stage1(out: Path, token: Optional[str], poll_s: float = 0.5) -> dict[str, Any]:
    """The run's meta once rank 0 of this launch recorded a finished stage 1 (torchrun
    stops this rank when rank 0 fails, so waiting needs no timeout)."""
    while True:
        try:
            meta = rundir.read_meta_or_none(out)
        except ValueError:
            meta = None  # being replaced right now
        if meta and meta.get("launch") == token and "stage1" in (meta.get("stages") or {}):
            return meta
        time.sleep(poll_s)


__all__ = ["launch_token", "one_process", "wait_for_stage1"]
