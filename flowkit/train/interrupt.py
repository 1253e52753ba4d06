"""Stopping a training run on SIGINT/SIGTERM: finish the step, checkpoint, say how to resume."""

from __future__ import annotations

import shlex
import signal
import sys
import threading
from typing import Any, Optional


def install_stop_handlers(trainer: Any) -> Optional[dict[int, Any]]:
    """SIGINT/SIGTERM set ``trainer._stop_signal`` (the step finishes, then a checkpoint); a second stops at once.

    Returns:
        The handlers replaced (for :func:`restore_handlers`), or None off the main thread.
    """
    if threading.current_thread() is not threading.main_thread():
        return None  # signals can only be handled in the main thread
    trainer._stop_signal = None

    def handler(signum: int, frame: Any) -> None:
        if trainer._stop_signal is not None:  # second signal: stop now
            signal.signal(signum, signal.SIG_DFL)
            raise KeyboardInterrupt
        trainer._stop_signal = signum
        if trainer.is_main:
            print(
                f"flowkit: {signal.Signals(signum).name} received; finishing step {trainer.step + 1}, "
                "then checkpointing (send it again to stop at once)",
                file=sys.stderr,
                flush=True,
            )

    old = {}
    for sig in (signal.SIGINT, signal.SIGTERM):
        old[sig] = signal.signal(sig, handler)
    return old


def restore_handlers(old: Optional[dict[int, Any]]) -> None:
    """Put back the handlers :func:`install_stop_handlers` replaced."""
    if old:
        for sig, h in old.items():
            signal.signal(sig, h)


def print_resume_hint(trainer: Any) -> None:
    """Print where an interrupted run stopped and the command that resumes it (rank 0)."""
    if not trainer.is_main:
        return
    if trainer.resume_command is not None:
        cmd = trainer.resume_command
    else:
        argv = list(sys.argv)
        if argv and argv[0] not in ("", "-c"):
            cmd = shlex.join([sys.executable, *argv] + ([] if "--resume" in argv else ["--resume"]))
        else:
            cmd = f"Trainer(..., run_dir={str(trainer.run_dir)!r}).fit(resume=True)"
    where = trainer._last_ckpt if trainer._last_ckpt is not None else "(no run_dir: nothing saved)"
    print(
        f"flowkit: stopped at step {trainer.step} of {trainer.total_steps}; checkpoint {where}\n"
        f"flowkit: resume with: {cmd}",
        flush=True,
    )
