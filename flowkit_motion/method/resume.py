"""Stopping and continuing a run: the commands an unfinished run allows, signals turned
into :class:`~flowkit_motion.errors.RunInterrupted`, and the settings a resume must share
with the run it continues.

Example:
    >>> RunHints(["flowkit-motion", "train", "--out", "R", "--overwrite"], Path("R")).resume
    'flowkit-motion train --out R --resume'
"""

from __future__ import annotations

import contextlib
import shlex
import signal
from pathlib import Path
from typing import Any, Iterator, Mapping, Optional, Sequence

from flowkit.cli_errors import signals_raise
from flowkit_motion.errors import RunInterrupted
from flowkit_motion.method.schema import ConfigError


class RunHints:
    """The two commands an unfinished run allows (resume / overwrite), as text."""

    def __init__(self, command: Optional[Sequence[str]], out: Path) -> None:
        self.command = list(command) if command else None
        self.out = out
        self.resume = self._with("--resume")
        self.overwrite = self._with("--overwrite")

    def _with(self, flag: str) -> str:
        if self.command is None:
            return f"train_run(cfg, {str(self.out)!r}, {flag[2:]}=True)"
        kept = [a for a in self.command if a not in ("--resume", "--overwrite")]
        return shlex.join(kept + [flag])


def _flatten(d: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    flat: dict[str, Any] = {}
    for k, v in d.items():
        if isinstance(v, Mapping):
            flat.update(_flatten(v, f"{prefix}{k}."))
        else:
            flat[f"{prefix}{k}"] = v
    return flat


def check_same_config(
    cfg: Mapping[str, Any], saved: Mapping[str, Any], out: Path, lowered: Mapping[str, Mapping[str, int]]
) -> None:
    """Refuse to resume with settings other than the run's (every differing key named).

    ``"auto"`` values were resolved in the run, and a batch size the run lowered to fit its
    data (``lowered``: meta's ``batch_size_lowered``) is the configured one.
    """
    now, then = _flatten(cfg), _flatten(saved)
    for stage, note in lowered.items():
        key = f"{stage}.train.batch_size"
        if then.get(key) == note.get("used"):
            then[key] = note.get("configured") if key in now else None
    diff = [
        f"{k} (run {then.get(k)!r}, now {now.get(k)!r})"
        for k in sorted(set(now) | set(then))
        if now.get(k) != then.get(k) and now.get(k) != "auto"
    ]
    if diff:
        raise ConfigError(
            f"--resume: {out} was trained with other settings: {', '.join(diff)}; resume with the "
            "run's settings or start over with --overwrite"
        )


@contextlib.contextmanager
def interrupts_raise(out: Path, hints: RunHints) -> Iterator[dict[str, str]]:
    """Outside the Trainer (which checkpoints on a signal itself), SIGINT/SIGTERM stop the
    run with :class:`RunInterrupted` naming the phase, instead of a traceback or a silent exit."""
    phase = {"name": "preparing"}

    def message(signum: int) -> str:
        return (
            f"{signal.Signals(signum).name} during {phase['name']}; {out} is incomplete (finished stages are "
            f"kept); resume with: {hints.resume}"
        )

    with signals_raise(message, RunInterrupted):
        yield phase


def stop_if_interrupted(result: Any, stage: str, out: Path, resume_command: Optional[str] = None) -> None:
    """A signal-stopped stage must not be recorded as a finished run."""
    if getattr(result, "interrupted", False):
        signum = getattr(result, "stop_signal", None) or signal.SIGINT
        hint = resume_command or f"train_run(cfg, {str(out)!r}, resume=True)"
        raise RunInterrupted(
            f"{stage} was interrupted at step {getattr(result, 'steps', '?')} (checkpoint saved); {out} is "
            f"incomplete; resume with: {hint}",
            signum,
        )


__all__ = ["RunHints", "check_same_config", "interrupts_raise", "stop_if_interrupted"]
