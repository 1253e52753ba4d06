"""One writer per run folder: a lock file naming the host and process that holds it.

``RunLock(folder)`` creates ``folder/.lock`` with ``O_CREAT | O_EXCL`` (atomic on POSIX
file systems), holding JSON ``{"host", "pid", "started", "command"}``. A second process
asking for the same folder is refused with :class:`RunLockedError`, whose message names
the holder. A lock left by a dead process on this host (SIGKILL, power loss of a
container that kept the disk) is detected by ``kill(pid, 0)`` and taken over with a
message; a lock from another host is never taken over, because its pid cannot be checked
from here.

Example:
    >>> import tempfile, pathlib
    >>> d = pathlib.Path(tempfile.mkdtemp())
    >>> with RunLock(d) as lock:
    ...     (d / ".lock").is_file()
    True
    >>> (d / ".lock").exists()
    False
"""
from __future__ import annotations

import errno
import json
import os
import platform
import sys
import time
from pathlib import Path
from typing import Any, Callable, Optional, Union

LOCK_NAME = ".lock"


class RunLockedError(RuntimeError):
    """The run folder is held by another live process (the message names host and pid)."""


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True  # exists, owned by someone else
    return True


def read_lock(folder: Union[str, os.PathLike]) -> Optional[dict[str, Any]]:
    """The holder recorded in ``folder/.lock`` (None when there is no lock file).

    An unreadable or torn lock file reads as ``{"pid": None}``: a holder that died while
    writing it.
    """
    path = Path(folder) / LOCK_NAME
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        return None
    try:
        info = json.loads(text)
    except json.JSONDecodeError:
        return {"pid": None}
    return info if isinstance(info, dict) else {"pid": None}


def describe(info: dict[str, Any]) -> str:
    """``pid 123 on host h (since ..., command ...)`` for messages."""
    cmd = info.get("command")
    cmd = " ".join(cmd) if isinstance(cmd, list) else cmd
    text = f"pid {info.get('pid')} on host {info.get('host')}"
    if info.get("started"):
        text += f" since {info['started']}"
    if cmd:
        text += f" ({cmd[:120]}{'...' if len(cmd) > 120 else ''})"
    return text


def check_unlocked(folder: Union[str, os.PathLike]) -> None:
    """Raise :class:`RunLockedError` when a live process holds ``folder``'s lock (writes nothing).

    Lets a command refuse before it loads data; :class:`RunLock` checks again atomically.
    """
    info = read_lock(folder)
    if info is None:
        return
    pid = info.get("pid")
    if isinstance(pid, int) and (info.get("host") != platform.node() or _alive(pid)) and pid != os.getpid():
        raise RunLockedError(f"run folder {folder} is being written by {describe(info)}; "
                             "wait for it to finish or stop it first")


class RunLock:
    """Exclusive lock on a run folder for the lifetime of a ``with`` block.

    Args:
        folder: the run folder (created when missing).
        log: where the stale-lock takeover message goes (default: stderr).

    Raises:
        RunLockedError: on enter, when a live process (or one on another host) holds it.
    """

    def __init__(self, folder: Union[str, os.PathLike], log: Optional[Callable[[str], None]] = None) -> None:
        self.folder = Path(folder)
        self.path = self.folder / LOCK_NAME
        self.log = log or (lambda m: print(m, file=sys.stderr, flush=True))
        self.held = False

    def _info(self) -> dict[str, Any]:
        return {"host": platform.node(), "pid": os.getpid(),
                "started": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()), "command": list(sys.argv)}

    def _create(self) -> bool:
        try:
            fd = os.open(self.path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
        except FileExistsError:
            return False
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            fh.write(json.dumps(self._info()) + "\n")
            fh.flush()
            os.fsync(fh.fileno())
        return True

    def acquire(self) -> "RunLock":
        self.folder.mkdir(parents=True, exist_ok=True)
        for _ in range(3):  # a takeover race with another process retries
            if self._create():
                self.held = True
                return self
            info = read_lock(self.folder)
            if info is None:
                continue  # released meanwhile
            pid = info.get("pid")
            same_host = info.get("host") == platform.node()
            if pid == os.getpid() and same_host:
                raise RunLockedError(f"run folder {self.folder} is already locked by this process")
            if isinstance(pid, int) and (not same_host or _alive(pid)):
                raise RunLockedError(f"run folder {self.folder} is being written by {describe(info)}; "
                                     "wait for it to finish or stop it first")
            self.log(f"flowkit: taking over the stale lock of {self.folder} (held by {describe(info)}, "
                     "which is no longer running)")
            try:
                self.path.unlink()
            except FileNotFoundError:
                pass
        raise RunLockedError(f"run folder {self.folder}: could not take its lock (another process keeps taking it)")

    def release(self) -> None:
        if not self.held:
            return
        info = read_lock(self.folder)
        if info is not None and info.get("pid") == os.getpid() and info.get("host") == platform.node():
            try:
                self.path.unlink()
            except OSError as exc:
                if exc.errno != errno.ENOENT:
                    raise
        self.held = False

    def __enter__(self) -> "RunLock":
        return self.acquire()

    def __exit__(self, *exc: Any) -> None:
        self.release()


__all__ = ["LOCK_NAME", "RunLock", "RunLockedError", "check_unlocked", "describe", "read_lock"]
