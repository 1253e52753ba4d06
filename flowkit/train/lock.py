"""One writer per run folder: a lock file naming the host and process that holds it.

``RunLock(folder)`` creates ``folder/.lock`` with ``O_CREAT | O_EXCL`` (atomic on POSIX
file systems), holding JSON ``{"host", "pid", "started", "command", "proc_start",
"boot_id"}``. A second process asking for the same folder is refused with
:class:`RunLockedError`, whose message names the holder. A lock left by a dead process
on this host (SIGKILL, power loss of a container that kept the disk) is detected and
taken over with a message; a lock from another host is never taken over, because its
pid cannot be checked from here.

A pid alone does not identify a process: after the holder died the system may give its
pid to an unrelated process, and ``kill(pid, 0)`` would then report the lock live
forever. So the lock also records the holder's start time (on Linux field 22 of
``/proc/PID/stat``, clock ticks since boot) and the boot id
(``/proc/sys/kernel/random/boot_id``); a recorded pid whose process started at another
time, or a lock written before the last boot, counts as dead. Where ``/proc`` is
missing (macOS) both are recorded as null and the pid check alone decides.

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


def process_start(pid: int) -> Optional[int]:
    """When process ``pid`` started, in clock ticks since boot (Linux); None when unknown.

    Example:
        >>> process_start(os.getpid()) == process_start(os.getpid())
        True
    """
    try:
        text = Path(f"/proc/{pid}/stat").read_text(encoding="utf-8", errors="replace")
    except OSError:
        return None
    # field 2 (the command name) may hold spaces and ")": count the fields after its last ")"
    fields = text[text.rfind(")") + 1 :].split()
    try:
        return int(fields[19])  # fields[0] is field 3, so field 22 is fields[19]
    except (IndexError, ValueError):
        return None


def boot_id() -> Optional[str]:
    """This boot's id (Linux ``/proc/sys/kernel/random/boot_id``); None when unknown."""
    try:
        return Path("/proc/sys/kernel/random/boot_id").read_text(encoding="utf-8").strip() or None
    except OSError:
        return None


def _why_dead(info: dict[str, Any]) -> Optional[str]:
    """Why the holder recorded in ``info`` (on this host) is no longer running; None when it is."""
    pid = info.get("pid")
    if not isinstance(pid, int):
        return "which died while writing the lock"
    recorded_boot, now_boot = info.get("boot_id"), boot_id()
    if recorded_boot and now_boot and recorded_boot != now_boot:
        return "which ran before this machine rebooted"
    if not _alive(pid):
        return "which is no longer running"
    recorded_start = info.get("proc_start")
    if isinstance(recorded_start, int):
        now_start = process_start(pid)
        if now_start is not None and now_start != recorded_start:
            return f"which is no longer running; pid {pid} now belongs to another process"
    return None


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
    if isinstance(pid, int) and pid != os.getpid() and (info.get("host") != platform.node() or _why_dead(info) is None):
        raise RunLockedError(
            f"run folder {folder} is being written by {describe(info)}; wait for it to finish or stop it first"
        )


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
        return {
            "host": platform.node(),
            "pid": os.getpid(),
            "started": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
            "command": list(sys.argv),
            "proc_start": process_start(os.getpid()),
            "boot_id": boot_id(),
        }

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
            why = _why_dead(info) if same_host or not isinstance(pid, int) else None
            if why is None:
                raise RunLockedError(
                    f"run folder {self.folder} is being written by {describe(info)}; "
                    "wait for it to finish or stop it first"
                )
            self.log(f"flowkit: taking over the stale lock of {self.folder} (held by {describe(info)}, {why})")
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


__all__ = [
    "LOCK_NAME",
    "RunLock",
    "RunLockedError",
    "boot_id",
    "check_unlocked",
    "describe",
    "process_start",
    "read_lock",
]
