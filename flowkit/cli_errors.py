"""Expected failures of the command lines as one line on stderr and an exit code.

Exit codes (shared by ``flowkit``, ``flowkit-motion`` and ``benchmarks/run_ablation.py``):

====  =================================================================================
0     success
1     runtime failure: a corrupt or locked file, disk full, an unavailable device, a
      broken plug-in, a diverged training
2     usage: a bad argument or config value, a missing input file (the message names it)
130   interrupted by SIGINT after checkpointing (resume with the printed command)
143   interrupted by SIGTERM after checkpointing (resume with the printed command)
====  =================================================================================

``--debug`` or ``FLOWKIT_DEBUG=1`` prints the traceback as well.

Example:
    >>> import sys
    >>> def bad(): raise ValueError("--n must be positive, got 0")
    >>> sys.stderr = sys.stdout
    >>> guarded("prog", bad, debug=False)
    prog: error: --n must be positive, got 0
    2
    >>> sys.stderr = sys.__stderr__
"""

from __future__ import annotations

import contextlib
import errno
import os
import signal
import sys
import threading
import traceback
import warnings
from typing import Any, Callable, Iterator, Optional

from flowkit.devices import resolve_device

MAX_MESSAGE = 1200  # two full command lines (a resume hint) fit; a dumped tensor does not


class UsageError(ValueError):
    """A bad command-line argument or config value (exit 2)."""


class CorruptFileError(RuntimeError, ValueError):
    """A file that exists but cannot be what it should be: truncated, foreign, edited, or
    holding Python objects where only weights belong (exit 1, a runtime failure like a
    checksum mismatch; also a ``ValueError``, what the loaders raised before)."""


class DeviceUnavailableError(RuntimeError):
    """A valid device name whose hardware this machine lacks (exit 1, not a usage error)."""


def command_device(name: Optional[str]) -> Any:
    """:func:`flowkit.devices.resolve_device` for a command line: an unknown name stays a
    ``ValueError`` (exit 2), a device this machine lacks becomes :class:`DeviceUnavailableError`.

    Example:
        >>> command_device("cpu")
        device(type='cpu')
    """
    try:
        return resolve_device(name)
    except ValueError as exc:
        if "is not available" in str(exc):
            raise DeviceUnavailableError(str(exc)) from None
        raise


class Interrupted(RuntimeError):
    """Stopped by a signal after saving what resumption needs.

    Attributes:
        signum: the signal (SIGINT -> exit 130, SIGTERM -> exit 143).
    """

    def __init__(self, message: str, signum: int = signal.SIGINT) -> None:
        super().__init__(message)
        self.signum = int(signum)


@contextlib.contextmanager
def signals_raise(message: Callable[[int], str], exc_type: type = Interrupted) -> Iterator[None]:
    """Within the block, SIGINT and SIGTERM raise ``exc_type(message(signum), signum)``.

    Code that checkpoints on a signal itself (the Trainer) installs its own handlers
    inside the block and restores these after; elsewhere a signal becomes an exception
    that unwinds through ``finally`` blocks and atomic writes (nothing half-written)
    and is reported as one line by :func:`guarded`, instead of a traceback or a silent
    exit. Outside the main thread (where handlers cannot be set) it does nothing.

    Args:
        message: text of the exception for a signal number.
        exc_type: an :class:`Interrupted` subclass.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum: int, frame: Any) -> None:
        raise exc_type(message(signum), signum)

    old = {sig: signal.signal(sig, handler) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for sig, h in old.items():
            signal.signal(sig, h)


def debug_enabled(flag: bool = False) -> bool:
    """True with ``--debug`` or ``FLOWKIT_DEBUG`` set to anything but "", "0", "no", "false"."""
    env = os.environ.get("FLOWKIT_DEBUG", "").strip().lower()
    return bool(flag) or env not in ("", "0", "no", "false")


def one_line(text: Any, limit: int = MAX_MESSAGE) -> str:
    """``text`` on one line, cut at ``limit`` characters with a count of what was left out.

    Example:
        >>> one_line("a\\nb")
        'a | b'
        >>> one_line("x" * 30, limit=10)
        'xxxxxxxxxx ... (20 more characters; --debug shows all)'
    """
    flat = " | ".join(part.strip() for part in str(text).strip().splitlines() if part.strip())
    if len(flat) <= limit:
        return flat
    return f"{flat[:limit]} ... ({len(flat) - limit} more characters; --debug shows all)"


def describe(exc: BaseException) -> tuple[str, int]:
    """(message, exit code) of an expected failure; raises nothing.

    Args:
        exc: the exception.

    Returns:
        The one-line message (without the program name) and the exit code.
    """
    if isinstance(exc, Interrupted):
        return one_line(exc), 128 + exc.signum
    if isinstance(exc, KeyboardInterrupt):
        return "interrupted (SIGINT)", 130
    if isinstance(exc, OSError) and not isinstance(exc, FileNotFoundError):
        name = exc.filename or ""
        if exc.errno == errno.ENOSPC:
            where = f" while writing {name}" if name else ""
            return one_line(f"disk full (no space left on device){where}; free space and run again"), 1
        reason = exc.strerror or str(exc)
        return one_line(f"{name}: {reason}" if name else reason), 1
    if isinstance(exc, CorruptFileError):  # before ValueError: it is one too
        return one_line(exc), 1
    if isinstance(exc, KeyError) and exc.args:
        return one_line(exc.args[0]), 2
    if isinstance(exc, FileNotFoundError):
        msg = (
            str(exc)
            if exc.filename is None or str(exc.filename) in str(exc.args[0] if exc.args else "")
            else f"{exc.filename}: {exc.strerror}"
        )
        return one_line(msg), 2
    if isinstance(exc, (ValueError, TypeError)):
        return one_line(exc), 2
    if isinstance(exc, (RuntimeError, ImportError)):
        return one_line(exc), 1
    # not a failure the code anticipates (e.g. inside a plug-in): name its type
    return one_line(f"{type(exc).__name__}: {exc} (unexpected; --debug shows the traceback)"), 1


# what the CLIs report as one line: every Exception (a plug-in can raise anything) and Ctrl-C
EXPECTED = (Exception, KeyboardInterrupt)


def guarded(
    prog: str,
    fn: Callable[[], Optional[int]],
    debug: bool = False,
    expected: tuple[type[BaseException], ...] = EXPECTED,
) -> int:
    """Run ``fn()`` and turn expected failures into one stderr line and an exit code.

    Args:
        prog: program (and sub-command) name for the message prefix.
        fn: the command; returns its exit code (None = 0).
        debug: print the traceback too (also with ``FLOWKIT_DEBUG=1``).
        expected: exception classes reported as one line.

    Returns:
        The exit code.
    """

    def show(message: Any, category: type, filename: str, lineno: int, file: Any = None, line: Any = None) -> None:
        print(f"{prog}: warning: {one_line(message)}", file=sys.stderr, flush=True)

    old_show = warnings.showwarning
    warnings.showwarning = show  # one line each, like the errors (the traceback-style form has two)
    try:
        return int(fn() or 0)
    except expected as exc:
        if debug_enabled(debug):
            traceback.print_exc()
        msg, code = describe(exc)
        kind = "interrupted" if code >= 128 else "error"
        print(f"{prog}: {kind}: {msg}", file=sys.stderr, flush=True)
        return code
    finally:
        warnings.showwarning = old_show


__all__ = [
    "CorruptFileError",
    "DeviceUnavailableError",
    "EXPECTED",
    "Interrupted",
    "MAX_MESSAGE",
    "UsageError",
    "command_device",
    "debug_enabled",
    "describe",
    "guarded",
    "one_line",
    "signals_raise",
]
