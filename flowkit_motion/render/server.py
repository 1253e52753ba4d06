"""A local web app around one trained pipeline: the viewer page plus a small JSON API.

``GET /`` is the viewer page in live mode; ``GET /api/info`` describes the run (labels,
styles, samplers and their options, skeleton, fps); ``POST /api/sample`` takes a JSON body
such as ``{"n": 4, "label": "walk", "sampler": "euler", "steps": 10, "seed": 0}`` and
returns the motions; ``POST /api/sample.npz`` and ``POST /api/sample.bvh.zip`` take the
same body and return the batch as a sample file or a zip of BVH files (the same seed gives
the same motions). See docs/viewer.md.

Built on the standard library's ``ThreadingHTTPServer``: four routes and JSON need no
framework, and nothing has to be installed next to torch. Sampling is serialised by one
lock (the pipeline's modules are not re-entrant); every request is validated before it
takes the lock, and a bad one gets HTTP 400 with a one-line message.

Example:
    >>> app = ViewerApp(load("runs/dsdfm"))                      # doctest: +SKIP
    >>> server = make_server(app, "127.0.0.1", 8000)             # doctest: +SKIP
    >>> server.serve_forever()                                   # doctest: +SKIP
"""

from __future__ import annotations

import inspect
import io
import json
import math
import secrets
import sys
import tempfile
import threading
import time
import zipfile
from http import HTTPStatus
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from typing import Any, Dict, List, Optional, Tuple

import numpy as np

from flowkit_motion.render.motion_stats import group_stats
from flowkit_motion.render.viewer import page_html, skeleton_info

__all__ = ["BadRequest", "ViewerApp", "make_server", "pipeline_guidance", "pipeline_styles", "MAX_BODY_BYTES"]

MAX_BODY_BYTES = 16 * 1024
_REQUEST_KEYS = ("n", "label", "style", "sampler", "steps", "eta", "guidance", "seed", "options")
_SCALARS = (bool, int, float, str)


class BadRequest(ValueError):
    """A request the API refuses (HTTP 400); the message is one line."""


def _int(body: Dict[str, Any], key: str, lo: int, hi: int) -> int:
    v = body[key]
    if isinstance(v, bool) or not isinstance(v, int):
        raise BadRequest(f"{key}: expected an integer, got {json.dumps(v)}")
    if not lo <= v <= hi:
        raise BadRequest(f"{key}: expected {lo} <= {key} <= {hi}, got {v}")
    return v


def _float(body: Dict[str, Any], key: str, lo: float, hi: float) -> float:
    v = body[key]
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise BadRequest(f"{key}: expected a number, got {json.dumps(v)}")
    if not lo <= v <= hi:
        raise BadRequest(f"{key}: expected {lo:g} <= {key} <= {hi:g}, got {v:g}")
    return float(v)


class ViewerApp:
    """The pipeline behind the API: request validation, sampling under a lock, downloads.

    Args:
        pipe: a loaded pipeline (``flowkit_motion.load(run)``): ``sample``, ``label_names``,
            ``skeleton``, ``fps``; optional ``styles``, ``supports_guidance``, ``config``.
        name: shown in the page header (e.g. the run folder).
        max_n: most motions per request; max_steps: most sampler steps.
        plots: training-curve images for the page (``[{"title", "src"}]``).
    """

    def __init__(
        self,
        pipe: Any,
        name: str = "",
        max_n: int = 100,
        max_steps: int = 1000,
        max_guidance: float = 20.0,
        plots: Optional[List[Dict[str, str]]] = None,
    ) -> None:
        self.pipe = pipe
        self.name = name
        self.max_n = int(max_n)
        self.max_steps = int(max_steps)
        self.max_guidance = float(max_guidance)
        self.plots = list(plots or [])
        self.lock = threading.Lock()
        self.labels: List[str] = list(getattr(pipe, "label_names", []) or [])
        factors = getattr(pipe, "factors", None)  # ("action", "style") where a pipeline names its condition
        conditional = bool(getattr(pipe, "conditional", bool(self.labels)))
        self.conditional = conditional and (factors is None or "action" in factors)
        self.styles = pipeline_styles(pipe)
        self.supports_guidance, self.default_guidance = pipeline_guidance(pipe)
        self.samplers = self._samplers()
        self._page: Optional[str] = None

    # -- description ------------------------------------------------------------------
    def default_sampler(self) -> Dict[str, Any]:
        config = getattr(self.pipe, "config", None)
        if config is None:
            return {"name": self.samplers[0]["name"]} if self.samplers else {}
        return dict(config["stage2"]["sampler"])

    def _samplers(self) -> List[Dict[str, Any]]:
        import flowkit.samplers

        config = getattr(self.pipe, "config", None)
        describe = getattr(self.pipe, "describe_sampler", None)
        out = []
        for name in flowkit.samplers.names():
            if callable(describe):
                try:
                    describe({"name": name})  # builds it for this run's objective
                except (ValueError, TypeError):
                    continue  # e.g. a score sampler for a velocity model
            options = {}
            for p in inspect.signature(flowkit.samplers.get(name)).parameters.values():
                if p.name == "self" or p.default is inspect.Parameter.empty or not isinstance(p.default, _SCALARS):
                    continue
                kind = {bool: "bool", int: "int", float: "float", str: "str"}[type(p.default)]
                opt: Dict[str, Any] = {"type": kind, "default": p.default}
                if p.name == "steps":
                    opt.update(min=1, max=self.max_steps)
                elif kind in ("int", "float") and p.name == "eta":
                    opt.update(min=0, max=10)
                options[p.name] = opt
            out.append({"name": name, "options": options})
        if config is None:
            return out
        default = config["stage2"]["sampler"]["name"]
        return sorted(out, key=lambda s: s["name"] != default)

    def info(self) -> Dict[str, Any]:
        """The body of ``GET /api/info``."""
        window = getattr(self.pipe, "window", None)
        return {
            "name": self.name,
            "labels": self.labels,
            "conditional": self.conditional,
            "styles": self.styles,
            "supports_guidance": self.supports_guidance,
            "default_guidance": self.default_guidance,
            "max_guidance": self.max_guidance,
            "samplers": self.samplers,
            "default_sampler": self.default_sampler(),
            "skeleton": skeleton_info(self.pipe.skeleton),
            "fps": float(self.pipe.fps),
            "frames": int(window) if window else None,
            "max_n": self.max_n,
            "max_steps": self.max_steps,
        }

    def page(self) -> str:
        """The viewer page in live mode (built once)."""
        if self._page is None:
            title = "flowkit motion viewer" + (f": {self.name}" if self.name else "")
            self._page = page_html(
                [], self.pipe.skeleton, float(self.pipe.fps), title=title, plots=self.plots, live={"api": "api"}
            )
        return self._page

    # -- requests ---------------------------------------------------------------------
    def parse(self, raw: bytes) -> Dict[str, Any]:
        """Validate a request body; returns the sampling arguments.

        Raises:
            BadRequest: malformed JSON, unknown keys, wrong types or values out of range.
        """
        try:
            body = json.loads(raw.decode("utf-8"))
        except (UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise BadRequest(f"body: not valid JSON ({exc})".splitlines()[0]) from None
        if not isinstance(body, dict):
            raise BadRequest(f"body: expected a JSON object, got {type(body).__name__}")
        unknown = sorted(set(body) - set(_REQUEST_KEYS))
        if unknown:
            raise BadRequest(f"unknown key(s) {', '.join(unknown)}; known: {', '.join(_REQUEST_KEYS)}")
        if "n" not in body:
            raise BadRequest("n: missing (number of motions)")
        req: Dict[str, Any] = {"n": _int(body, "n", 1, self.max_n)}
        label = body.get("label")
        if label is not None:
            if not self.conditional:
                raise BadRequest("label: this run is unconditional; leave label out")
            if isinstance(label, bool) or not isinstance(label, (str, int)):
                raise BadRequest(f"label: expected an action name, got {json.dumps(label)}")
            if isinstance(label, int):
                label = self.labels[_int(body, "label", 0, len(self.labels) - 1)]
            elif label not in self.labels:
                raise BadRequest(f"label: unknown action {label!r}; valid: {', '.join(self.labels)}")
        req["label"] = label
        style = body.get("style")
        if style is not None:
            if self.styles is None:
                raise BadRequest("style: this run has no styles; leave style out")
            if not isinstance(style, str) or style not in self.styles:
                raise BadRequest(f"style: unknown style {json.dumps(style)}; valid: {', '.join(self.styles)}")
        req["style"] = style
        guidance = body.get("guidance")
        if guidance is not None:
            if not self.supports_guidance:
                raise BadRequest("guidance: this run does not support guidance; leave guidance out")
            guidance = _float(body, "guidance", 0.0, self.max_guidance)
        req["guidance"] = guidance
        seed = body.get("seed")
        req["seed"] = secrets.randbelow(2**31) if seed is None else _int(body, "seed", 0, 2**63 - 1)
        req["sampler"] = self._sampler_overrides(body)
        return req

    def _sampler_overrides(self, body: Dict[str, Any]) -> Dict[str, Any]:
        names = [s["name"] for s in self.samplers]
        name = body.get("sampler")
        if name is None:
            name = self.default_sampler().get("name")
        elif not isinstance(name, str) or name not in names:
            raise BadRequest(f"sampler: unknown or incompatible sampler {json.dumps(name)}; valid: {', '.join(names)}")
        options = next(s["options"] for s in self.samplers if s["name"] == name)
        out: Dict[str, Any] = {"name": name}
        for key in ("steps", "eta"):
            if body.get(key) is None:
                continue
            if key not in options:
                raise BadRequest(f"{key}: sampler {name!r} has no option {key!r}")
            out[key] = _int(body, "steps", 1, self.max_steps) if key == "steps" else _float(body, "eta", 0.0, 10.0)
        extra = body.get("options")
        if extra is not None:
            if not isinstance(extra, dict):
                raise BadRequest(f"options: expected an object of sampler options, got {json.dumps(extra)}")
            for key, value in extra.items():
                if key not in options or key in ("steps", "eta"):
                    raise BadRequest(
                        f"options: sampler {name!r} has no option {key!r} (steps and eta are top-level keys)"
                    )
                want = options[key]["type"]
                ok = {
                    "bool": isinstance(value, bool),
                    "str": isinstance(value, str),
                    "int": isinstance(value, int) and not isinstance(value, bool),
                    "float": isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value),
                }[want]
                if not ok:
                    raise BadRequest(f"options.{key}: expected {want}, got {json.dumps(value)}")
                out[key] = value
        return out

    def sample(self, req: Dict[str, Any]) -> Tuple[Any, Dict[str, Any]]:
        """Sample a validated request under the lock; returns (samples, response metadata)."""
        kwargs: Dict[str, Any] = {"label": req["label"], "sampler": req["sampler"], "seed": req["seed"]}
        if req["style"] is not None:
            kwargs["style"] = req["style"]
        if req["guidance"] is not None:
            kwargs["guidance"] = req["guidance"]
        with self.lock:
            t0 = time.perf_counter()
            try:
                samples = self.pipe.sample(req["n"], **kwargs)
            except (ValueError, TypeError, KeyError) as exc:
                msg = exc.args[0] if isinstance(exc, KeyError) and exc.args else exc
                raise BadRequest(str(msg).splitlines()[0] if str(msg) else type(exc).__name__) from None
            elapsed = time.perf_counter() - t0
            nfe = getattr(self.pipe, "last_nfe", None)
        describe = getattr(self.pipe, "describe_sampler", None)
        n = len(samples.positions)
        labels = [samples.label_name(i) if hasattr(samples, "label_name") else "" for i in range(n)]
        style_name = getattr(samples, "style_name", None)
        if self.styles is None:  # a run without styles: no style column, not a column of blanks
            styles = None
        elif callable(style_name):
            styles = [style_name(i) for i in range(n)]
        else:
            styles = [req["style"]] * n if req["style"] is not None else None
        meta = {
            "labels": labels,
            "styles": styles,
            "seed": req["seed"],
            "nfe": nfe,
            "elapsed_s": elapsed,
            "sampler": describe(req["sampler"]) if callable(describe) else req["sampler"]["name"],
            "fps": float(samples.fps),
            "guidance": req["guidance"],
        }
        return samples, meta

    def sample_json(self, raw: bytes) -> Dict[str, Any]:
        """The body of ``POST /api/sample``: positions (n, frames, joints, 3) in metres, metadata,
        and each motion's and the set's plausibility figures (``stats``, ``group_stats``:
        :func:`flowkit_motion.render.motion_stats.group_stats`)."""
        samples, meta = self.sample(self.parse(raw))
        pos = np.round(np.asarray(samples.positions, dtype=np.float64), 5)
        per, summary = group_stats(list(np.asarray(samples.positions)), samples.skeleton, samples.fps)
        return {"positions": pos.tolist(), **meta, "stats": per, "group_stats": summary}

    def sample_npz(self, raw: bytes) -> bytes:
        """A sample file (``flowkit_motion.data.save_samples`` format) of the request's motions."""
        samples, _ = self.sample(self.parse(raw))
        with tempfile.TemporaryDirectory() as tmp:
            save = getattr(self.pipe, "save", None)  # the pipeline's own writer keeps what it adds (styles)
            if callable(save):
                path = Path(save(samples, Path(tmp) / "motions.npz"))
            else:
                from flowkit_motion.data import save_samples

                path = save_samples(
                    Path(tmp) / "motions.npz",
                    samples.positions,
                    samples.labels,
                    samples.label_names,
                    samples.skeleton,
                    samples.fps,
                )
            return path.read_bytes()

    def sample_bvh_zip(self, raw: bytes) -> bytes:
        """A zip with one BVH file per motion of the request."""
        from flowkit_motion.data import write_bvh

        samples, meta = self.sample(self.parse(raw))
        buf = io.BytesIO()
        with tempfile.TemporaryDirectory() as tmp, zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as zf:
            rotations = getattr(samples, "rotations", None)  # a body decoder's own: written as they are
            for i in range(len(samples.positions)):
                name = f"{i:04d}_{meta['labels'][i] or 'motion'}.bvh"
                own = {} if rotations is None else {"offsets": samples.rest_offsets, "rotations": rotations[i]}
                path = write_bvh(Path(tmp) / name, samples.positions[i], samples.skeleton, samples.fps, **own)
                zf.write(path, name)
        return buf.getvalue()


def pipeline_styles(pipe: Any) -> Optional[List[str]]:
    """Style names a pipeline samples, or None when it has none.

    ``pipe.styles`` where the pipeline says so; else its ``style_names`` when ``"style"`` is
    one of its condition ``factors``.
    """
    styles = getattr(pipe, "styles", None)
    if styles is None and "style" in tuple(getattr(pipe, "factors", None) or ()):
        styles = getattr(pipe, "style_names", None)
    return [str(v) for v in styles] if styles else None


def pipeline_guidance(pipe: Any) -> Tuple[bool, Optional[float]]:
    """(whether ``pipe.sample(..., guidance=w)`` is meaningful, the run's default scale).

    ``pipe.supports_guidance`` where the pipeline says so; else: its ``sample`` takes
    ``guidance`` and it is a conditional run trained with condition dropout (its null
    class is what guidance extrapolates from).
    """
    config = getattr(pipe, "config", None) or {}
    stage2 = config.get("stage2", {}) if isinstance(config, dict) else {}
    flag = getattr(pipe, "supports_guidance", None)
    if callable(flag):
        flag = flag()
    if flag is None:
        try:
            accepts = "guidance" in inspect.signature(pipe.sample).parameters
        except (TypeError, ValueError):
            accepts = False
        flag = accepts and bool(getattr(pipe, "conditional", False)) and float(stage2.get("cond_dropout", 0) or 0) > 0
    default = stage2.get("guidance")
    return bool(flag), (float(default) if isinstance(default, (int, float)) and flag else (1.0 if flag else None))


class _Handler(BaseHTTPRequestHandler):
    server_version = "flowkit-motion"
    app: ViewerApp  # set by make_server
    quiet = False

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
            result = getattr(self.app, method)(raw)
        except BadRequest as exc:
            self._error(HTTPStatus.BAD_REQUEST, str(exc))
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
        if size > MAX_BODY_BYTES:
            if size <= 64 * MAX_BODY_BYTES:
                self.rfile.read(size)  # drained, so the client reads the 400 instead of a reset connection
            else:
                self.close_connection = True  # the unread body must not be parsed as a next request
            raise BadRequest(f"body: {size} bytes is over the limit of {MAX_BODY_BYTES}")
        return self.rfile.read(size)


_POST_ROUTES = {
    "/api/sample": ("sample_json", "application/json", None),
    "/api/sample.npz": ("sample_npz", "application/octet-stream", "motions.npz"),
    "/api/sample.bvh.zip": ("sample_bvh_zip", "application/zip", "motions-bvh.zip"),
}


def make_server(app: ViewerApp, host: str = "127.0.0.1", port: int = 8000, quiet: bool = False) -> ThreadingHTTPServer:
    """A threading HTTP server for ``app`` bound to ``host:port`` (port 0 = any free port)."""
    handler = type("ViewerHandler", (_Handler,), {"app": app, "quiet": quiet})
    server = _Server((host, port), handler)
    return server


class _Server(ThreadingHTTPServer):
    # the default listen backlog of 5 resets connections when a page or a script sends
    # a burst of requests while one is sampling (seen with 20 at once)
    request_queue_size = 128
    daemon_threads = True  # a stuck client must not keep the process alive after Ctrl-C
