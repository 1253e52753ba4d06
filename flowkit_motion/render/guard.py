"""What keeps the local server (``flowkit-motion serve``) usable when a client is hostile or careless.

- :class:`OriginGuard`: the ``Host`` of every request must name this server (loopback
  names and the bound address; a wildcard bind adds this machine's name and IP
  literals), an ``Origin`` must be this server's own, and a POST must say
  ``Content-Type: application/json``. A page of another site (DNS rebinding, a
  cross-site form or ``fetch``) is refused before anything is read or sampled.
- :class:`FairTurn`: one request samples at a time, in arrival order, and a request
  passes its turn after every model evaluation when others wait, so a small request
  is not stuck behind a large one.
- :class:`WorkBudget`: per request, a cap on model evaluations, a time limit, and
  abandoning the work when the client has gone or the server stops; checked at every
  model evaluation (a forward pre-hook on the stage-2 network).

Example:
    >>> guard = OriginGuard("127.0.0.1", 8000)
    >>> guard.refusal("POST", {"Host": "127.0.0.1:8000", "Content-Type": "application/json"}) is None
    True
    >>> guard.refusal("GET", {"Host": "evil.example:8000"})[0]
    403
"""

from __future__ import annotations

import ipaddress
import select
import socket
import threading
import time
import urllib.parse
from typing import Any, Callable, Mapping, Optional, Tuple

__all__ = [
    "Abandoned",
    "FairTurn",
    "LOOPBACK_NAMES",
    "OriginGuard",
    "WorkBudget",
    "client_gone",
    "current_budget",
    "host_name",
    "watch_model",
]

LOOPBACK_NAMES = ("localhost", "127.0.0.1", "::1")
WILDCARDS = ("", "0.0.0.0", "::")


def host_name(value: str) -> str:
    """The name part of a ``Host`` header or URL authority, lower case, without port or brackets.

    Example:
        >>> host_name("[::1]:8000"), host_name("LocalHost.:80"), host_name("127.0.0.1")
        ('::1', 'localhost', '127.0.0.1')
    """
    value = value.strip().lower()
    if value.startswith("["):
        return value[1:].split("]", 1)[0]
    if value.count(":") == 1:
        value = value.split(":", 1)[0]
    return value.rstrip(".")


def _is_ip(name: str) -> bool:
    try:
        ipaddress.ip_address(name)
    except ValueError:
        return False
    return True


class OriginGuard:
    """Refuses requests that do not come from this server's own pages or a local client.

    Args:
        host: the bound address (``--host``); a wildcard (``0.0.0.0``, ``::``) accepts
            any IP literal and this machine's name besides the loopback names.
        port: the bound port (an ``Origin`` must carry it).
    """

    def __init__(self, host: str, port: int) -> None:
        self.port = int(port)
        self.wildcard = host in WILDCARDS
        names = set(LOOPBACK_NAMES) | {host_name(host)}
        if self.wildcard:
            names.add(socket.gethostname().lower())
        names.discard("")
        self.names = frozenset(names)

    def host_ok(self, name: str) -> bool:
        """True for a host name this server answers to."""
        return name in self.names or (self.wildcard and _is_ip(name))

    def refusal(self, method: str, headers: Mapping[str, str]) -> Optional[Tuple[int, str]]:
        """(HTTP status, one-line message) for a request to refuse, or None to serve it."""
        host = headers.get("Host")
        if not host or not self.host_ok(host_name(host)):
            return 403, (
                f"Host: {host!r} is not a name of this server ({', '.join(sorted(self.names))}); "
                "a page of another site cannot use it (start with --host to serve another address)"
            )
        origin = headers.get("Origin")
        if origin is not None:
            parts = urllib.parse.urlsplit(origin)
            try:
                port = parts.port or {"http": 80, "https": 443}.get(parts.scheme)
            except ValueError:
                port = None
            if parts.scheme != "http" or not self.host_ok(host_name(parts.hostname or "")) or port != self.port:
                return 403, f"Origin: {origin!r} is another site; only this server's own page may call the API"
        if method == "POST":
            ctype = (headers.get("Content-Type") or "").split(";", 1)[0].strip().lower()
            if ctype != "application/json":
                return 415, f"Content-Type: expected application/json, got {ctype or 'none'!r}"
        return None


class FairTurn:
    """A first-come-first-served lock whose holder can pass its turn to those waiting.

    Example:
        >>> turn = FairTurn()
        >>> with turn:
        ...     turn.waiting()
        0
    """

    def __init__(self) -> None:
        self._cond = threading.Condition()
        self._next = 0
        self._serving = 0

    def acquire(self) -> None:
        with self._cond:
            ticket = self._next
            self._next += 1
            while ticket != self._serving:
                self._cond.wait()

    def release(self) -> None:
        with self._cond:
            self._serving += 1
            self._cond.notify_all()

    def waiting(self) -> int:
        """How many are waiting for the turn (the holder not counted)."""
        with self._cond:
            return max(0, self._next - self._serving - 1)

    def pass_turn(self) -> None:
        """Let every request waiting now go first (the holder queues again behind them)."""
        if self.waiting():
            self.release()
            self.acquire()

    def __enter__(self) -> "FairTurn":
        self.acquire()
        return self

    def __exit__(self, *exc: Any) -> None:
        self.release()


class Abandoned(Exception):
    """The request's work was stopped: ``status`` and a one-line ``message`` for the client."""

    def __init__(self, status: int, message: str) -> None:
        super().__init__(message)
        self.status = status
        self.message = message


def client_gone(sock: Any) -> bool:
    """True when the peer of ``sock`` closed its side (readable with nothing to read)."""
    try:
        readable, _, _ = select.select([sock], [], [], 0)
        if not readable:
            return False
        return sock.recv(1, socket.MSG_PEEK) == b""
    except (BlockingIOError, InterruptedError):
        return False
    except (OSError, ValueError):
        return True


class WorkBudget:
    """The limits of one request's work, checked at each model evaluation.

    Args:
        max_evaluations: most forward calls of the stage-2 network.
        time_limit_s: most seconds from the start of the request's work.
        alive: False once the client has gone (checked every 50 ms at most).
        stopping: set when the server shuts down.
        turn: the sampling turn, passed after each evaluation when others wait.
    """

    def __init__(
        self,
        max_evaluations: int,
        time_limit_s: float,
        alive: Callable[[], bool],
        stopping: threading.Event,
        turn: Optional[FairTurn] = None,
    ) -> None:
        self.max_evaluations = int(max_evaluations)
        self.time_limit_s = float(time_limit_s)
        self.alive = alive
        self.stopping = stopping
        self.turn = turn
        self.evaluations = 0
        self.start = time.monotonic()
        self._checked = self.start

    def on_evaluation(self) -> None:
        """Count one model evaluation; raise :class:`Abandoned` when a limit is passed."""
        self.evaluations += 1
        if self.stopping.is_set():
            raise Abandoned(503, "the server is stopping; the request was abandoned")
        if self.evaluations > self.max_evaluations:
            raise Abandoned(
                400,
                f"the request needs more than {self.max_evaluations} model evaluations (the server's limit, "
                "from --max-steps); ask for fewer steps or a looser tolerance",
            )
        now = time.monotonic()
        if now - self.start > self.time_limit_s:
            raise Abandoned(
                503,
                f"the request ran past the server's time limit of {self.time_limit_s:g} s (--time-limit); "
                "ask for fewer motions or steps",
            )
        if now - self._checked > 0.05:
            self._checked = now
            if not self.alive():
                raise Abandoned(499, "the client closed the connection; the request was abandoned")
        if self.turn is not None:
            self.turn.pass_turn()


_LOCAL = threading.local()


def current_budget(budget: Optional[WorkBudget] = None, set_: bool = False) -> Optional[WorkBudget]:
    """The budget of the request this thread works on (``set_``: make ``budget`` it)."""
    if set_:
        _LOCAL.budget = budget
    return getattr(_LOCAL, "budget", None)


def _hook(module: Any, args: Any) -> None:
    budget = current_budget()
    if budget is not None:
        budget.on_evaluation()


def watch_model(model: Any) -> bool:
    """Check the current thread's :class:`WorkBudget` at every forward call of ``model``.

    Returns:
        False when ``model`` is not a torch module (the budget is then checked per request only).
    """
    register = getattr(model, "register_forward_pre_hook", None)
    if not callable(register):
        return False
    register(_hook)
    return True
