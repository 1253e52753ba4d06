"""The HTTP side of ``flowkit-motion serve``: routes, guards and limits around a :class:`ViewerApp`.

``GET /``, ``GET /api/info``, ``POST /api/sample`` (``.npz``, ``.bvh.zip``); see
:mod:`flowkit_motion.render.server` for the app, :mod:`flowkit_motion.render.requests` for
what a body may hold and docs/viewer.md for the API. Every request's ``Host`` / ``Origin``
/ ``Content-Type`` pass :class:`OriginGuard` first; a silent socket is closed after
``timeout`` seconds; connections beyond ``max_connections`` get 503 without a thread.

Example:
    >>> app = ViewerApp(load("runs/dsdfm"))                      # doctest: +SKIP
    >>> make_server(app, "127.0.0.1", 0).serve_forever()         # doctest: +SKIP
"""

from __future__ import annotations

import json
import sys
import threading
from http import HTTPStatus
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from typing import Any, Optional

from flowkit_motion.render.guard import Abandoned, OriginGuard, client_gone
from flowkit_motion.render.requests import MAX_CLIP_BODY_BYTES, BadRequest
from flowkit_motion.render.server import ViewerApp

__all__ = ["make_server"]


class _Handler(BaseHTTPRequestHandler):
    server_version = "flowkit-motion"
    app: ViewerApp  # set by make_server
    guard: OriginGuard  # set by make_server, once the port is bound
    quiet = False
    timeout = 10.0  # seconds a socket may stay silent (a stalled header or body) before it is closed

    def _refused(self) -> bool:
        refusal = self.guard.refusal(self.command, self.headers)
        if refusal is not None:
            self.close_connection = True  # an unread body must not be parsed as a next request
            self._error(*refusal)
        return refusal is not None

    def log_message(self, format: str, *args: Any) -> None:  # noqa: A002 (the base class's name)
        if not self.quiet:
            sys.stderr.write(f"{self.address_string()} {format % args}\n")

    def _send(self, status: int, body: bytes, ctype: str, filename: Optional[str] = None) -> None:
        self.send_response(status)
        self.send_header("Content-Type", ctype)
        self.send_header("Content-Length", str(len(body)))
        self.send_header("Cache-Control", "no-store")
        if filename:
            self.send_header("Content-Disposition", f'attachment; filename="{filename}"')
        self.end_headers()
        if self.command != "HEAD":
            self.wfile.write(body)

    def _json(self, status: int, data: Any) -> None:
        self._send(status, json.dumps(data, separators=(",", ":")).encode("utf-8"), "application/json")

    def _error(self, status: int, message: str) -> None:
        self._json(status, {"error": message})

    def do_GET(self) -> None:  # noqa: N802 (http.server's naming)
        if self._refused():
            return
        path = self.path.split("?", 1)[0]
        if path in ("/", "/index.html"):
            self._send(200, self.app.page().encode("utf-8"), "text/html; charset=utf-8")
        elif path == "/api/info":
            self._json(200, self.app.info())
        elif path in _POST_ROUTES:
            self._error(HTTPStatus.METHOD_NOT_ALLOWED, f"{path}: use POST with a JSON body")
        else:
            self._error(HTTPStatus.NOT_FOUND, f"{path}: no such page (see /api/info)")

    def do_POST(self) -> None:  # noqa: N802
        if self._refused():
            return
        path = self.path.split("?", 1)[0]
        if path not in _POST_ROUTES:
            self._error(
                HTTPStatus.NOT_FOUND if path not in ("/", "/api/info") else HTTPStatus.METHOD_NOT_ALLOWED,
                f"{path}: no POST route here (POST /api/sample)",
            )
            return
        try:
            raw = self._body()
            method, ctype, filename = _POST_ROUTES[path]
            result = getattr(self.app, method)(raw, alive=lambda: not client_gone(self.connection))
        except BadRequest as exc:
            self._error(HTTPStatus.BAD_REQUEST, str(exc))
            return
        except Abandoned as exc:
            self.close_connection = True
            if exc.status != 499:  # 499: the client has gone, nobody to answer
                self._error(exc.status, exc.message)
            return
        except OSError:  # a body that stalled past the socket timeout, or a client gone mid-body
            self.close_connection = True
            return
        except Exception as exc:  # the server keeps serving; the client gets one line
            sys.stderr.write(f"flowkit-motion serve: {path}: {type(exc).__name__}: {exc}\n".replace("\n\n", "\n"))
            self._error(
                HTTPStatus.INTERNAL_SERVER_ERROR,
                f"internal error: {type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}",
            )
            return
        if ctype == "application/json":
            self._json(200, result)
        else:
            self._send(200, result, ctype, filename)

    def _body(self) -> bytes:
        length = self.headers.get("Content-Length")
        if length is None:
            raise BadRequest("Content-Length: missing (send a JSON body)")
        try:
            size = int(length)
        except ValueError:
            raise BadRequest(f"Content-Length: not an integer: {length!r}") from None
        if size < 0:
            raise BadRequest(f"Content-Length: negative: {size}")
        # the larger limit of a body with clips; parse_request holds one without to MAX_BODY_BYTES
        if size > MAX_CLIP_BODY_BYTES:
            if size <= 2 * MAX_CLIP_BODY_BYTES:
                self.rfile.read(size)  # drained, so the client reads the 400 instead of a reset connection
            else:
                self.close_connection = True  # the unread body must not be parsed as a next request
            raise BadRequest(f"body: {size} bytes is over the limit of {MAX_CLIP_BODY_BYTES}")
        return self.rfile.read(size)


_POST_ROUTES = {
    "/api/sample": ("sample_json", "application/json", None),
    "/api/sample.npz": ("sample_npz", "application/octet-stream", "motions.npz"),
    "/api/sample.bvh.zip": ("sample_bvh_zip", "application/zip", "motions-bvh.zip"),
}


def make_server(
    app: ViewerApp,
    host: str = "127.0.0.1",
    port: int = 8000,
    quiet: bool = False,
    max_connections: int = 256,
    timeout: float = 10.0,
) -> ThreadingHTTPServer:
    """A threading HTTP server for ``app`` bound to ``host:port`` (port 0 = any free port).

    Args:
        max_connections: most open connections (one thread each); more are answered 503 and closed.
        timeout: seconds a connection may stay silent before it is closed.
    """
    handler = type("ViewerHandler", (_Handler,), {"app": app, "quiet": quiet, "timeout": float(timeout)})
    server = _Server((host, port), handler)
    handler.guard = OriginGuard(host, server.server_address[1])
    server.max_connections = int(max_connections)
    return server


class _Server(ThreadingHTTPServer):
    # the default listen backlog of 5 resets connections when a page or a script sends
    # a burst of requests while one is sampling (seen with 20 at once)
    request_queue_size = 128
    daemon_threads = True  # a stuck client must not keep the process alive after Ctrl-C
    max_connections = 256
    _BUSY = b"HTTP/1.1 503 Service Unavailable\r\nContent-Length: 0\r\nConnection: close\r\nRetry-After: 1\r\n\r\n"

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._open = 0
        self._open_lock = threading.Lock()

    def open_connections(self) -> int:
        return self._open

    def process_request(self, request: Any, client_address: Any) -> None:
        with self._open_lock:
            full = self._open >= self.max_connections
            if not full:
                self._open += 1
        if full:  # answered here, without a thread: a flood of idle connections costs nothing more
            try:
                request.settimeout(0.5)
                request.sendall(self._BUSY)
            except OSError:
                pass
            self.shutdown_request(request)
            return
        super().process_request(request, client_address)

    def process_request_thread(self, request: Any, client_address: Any) -> None:
        try:
            super().process_request_thread(request, client_address)
        finally:
            with self._open_lock:
                self._open -= 1
