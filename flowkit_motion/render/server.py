"""A local web app around one trained pipeline: the viewer page plus a small JSON API.

``GET /`` is the viewer page in live mode; ``GET /api/info`` describes the run (labels,
styles, samplers and their options, skeleton, fps); ``POST /api/sample`` takes a JSON body
such as ``{"n": 4, "label": "walk", "sampler": "euler", "steps": 10, "seed": 0}`` and
returns the motions (with ``"seconds": 30`` or ``"sequence": "walk:4,run:3"`` long takes,
and ``"start"`` / ``"end"``: a clip's BVH text to continue or lead into, docs/long-takes.md);
``POST /api/sample.npz`` and ``POST /api/sample.bvh.zip`` take the same body and return
the batch as a sample file or a zip of BVH files (the same seed gives the same motions). See docs/viewer.md.

Built on the standard library's ``ThreadingHTTPServer``: four routes and JSON need no
framework, and nothing has to be installed next to torch. Sampling is serialised by one
lock (the pipeline's modules are not re-entrant); every request is validated before it
takes the lock, and a bad one gets HTTP 400 with a one-line message.

Hostile or careless clients (:mod:`flowkit_motion.render.guard`): a foreign ``Host`` or
``Origin`` is 403 and a POST that is not ``application/json`` 415, before anything is
read; adaptive tolerances have a floor, model evaluations a cap (``--max-steps`` times
:data:`EVALUATIONS_PER_STEP`) and a request a time limit; the work stops when the client
leaves or the server stops; requests beyond ``max_pending`` get 503 at once; sockets time
out and connections are capped.

Example:
    >>> app = ViewerApp(load("runs/dsdfm"))                      # doctest: +SKIP
    >>> from flowkit_motion.render.http_api import make_server
    >>> server = make_server(app, "127.0.0.1", 8000)             # doctest: +SKIP
    >>> server.serve_forever()                                   # doctest: +SKIP
"""

from __future__ import annotations

import inspect
import io
import json
import math
import secrets
import tempfile
import threading
import time
import zipfile
from pathlib import Path
from typing import Any, Callable, Dict, List, Optional, Tuple

import numpy as np

import flowkit.samplers
from flowkit_motion.data import save_samples, write_bvh
from flowkit_motion.method.given import parse_clip
from flowkit_motion.method.long import generate
from flowkit_motion.method.long_segments import MAX_SECONDS, parse_sequence
from flowkit_motion.render.guard import Abandoned, FairTurn, WorkBudget, current_budget, watch_model
from flowkit_motion.render.motion_stats import group_stats
from flowkit_motion.render.viewer import page_html, skeleton_info

__all__ = [
    "BadRequest",
    "EVALUATIONS_PER_STEP",
    "MAX_BODY_BYTES",
    "MAX_CLIP_BODY_BYTES",
    "OPTION_BOUNDS",
    "ViewerApp",
    "pipeline_guidance",
    "pipeline_styles",
]

MAX_BODY_BYTES = 16 * 1024
# a body with a start or end clip (BVH text) may be this large: two of the dataset's clips
# (95 % are under 320 kB, the largest 615 kB)
MAX_CLIP_BODY_BYTES = 2 * 1024 * 1024
_REQUEST_KEYS = (
    "n",
    "label",
    "style",
    "sampler",
    "steps",
    "eta",
    "guidance",
    "seed",
    "options",
    "seconds",
    "sequence",
    "start",
    "end",
)
_SCALARS = (bool, int, float, str)
# the most stage-2 evaluations one sampler step takes (dopri5's 6 stages, twice with guidance)
EVALUATIONS_PER_STEP = 12
# numeric sampler options a request may set, and their range: a tolerance below the
# adaptive sampler's default (1e-5) costs minutes per request (1e-7: 73 s for 100 motions)
OPTION_BOUNDS = {"rtol": (1e-5, 1.0), "atol": (1e-5, 1.0), "shift": (1e-2, 1e2)}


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
        time_limit_s: most seconds of sampling per request (then 503).
        max_pending: most requests sampling or waiting to; more get 503 at once.
    """

    def __init__(
        self,
        pipe: Any,
        name: str = "",
        max_n: int = 100,
        max_steps: int = 1000,
        max_guidance: float = 20.0,
        plots: Optional[List[Dict[str, str]]] = None,
        time_limit_s: float = 60.0,
        max_pending: int = 32,
    ) -> None:
        self.pipe = pipe
        self.name = name
        self.max_n = int(max_n)
        self.max_steps = int(max_steps)
        self.max_guidance = float(max_guidance)
        self.plots = list(plots or [])
        self.lock = FairTurn()
        self.time_limit_s = float(time_limit_s)
        self.max_pending = int(max_pending)
        self.max_evaluations = EVALUATIONS_PER_STEP * self.max_steps
        self.stopping = threading.Event()  # set at shutdown: work in progress is abandoned
        self._pending = 0
        self._pending_lock = threading.Lock()
        model = getattr(pipe, "model", None)
        if model is not None and not getattr(model, "_flowkit_budget_watched", False):
            if watch_model(model):
                model._flowkit_budget_watched = True
        self.labels: List[str] = list(getattr(pipe, "label_names", []) or [])
        factors = getattr(pipe, "factors", None)  # ("action", "style") where a pipeline names its condition
        conditional = bool(getattr(pipe, "conditional", bool(self.labels)))
        self.conditional = conditional and (factors is None or "action" in factors)
        self.styles = pipeline_styles(pipe)
        self.supports_guidance, self.default_guidance = pipeline_guidance(pipe)
        self.samplers = self._samplers()
        self._page: Optional[str] = None

    def pending(self) -> int:
        """How many requests are sampling or waiting to."""
        return self._pending

    # -- description ------------------------------------------------------------------
    def default_sampler(self) -> Dict[str, Any]:
        config = getattr(self.pipe, "config", None)
        if config is None:
            return {"name": self.samplers[0]["name"]} if self.samplers else {}
        return dict(config["stage2"]["sampler"])

    def _samplers(self) -> List[Dict[str, Any]]:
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
            BadRequest: malformed JSON, unknown keys, wrong types or values out of range,
                a body over :data:`MAX_BODY_BYTES` without a clip (over
                :data:`MAX_CLIP_BODY_BYTES` with one), a clip that is not BVH of the run's skeleton.
        """
        if len(raw) > MAX_CLIP_BODY_BYTES:
            raise BadRequest(f"body: {len(raw)} bytes is over the limit of {MAX_CLIP_BODY_BYTES}")
        try:
            body = json.loads(raw.decode("utf-8"))
        except ValueError as exc:  # also an integer past Python's digit limit
            # one line, without Python's advice on its digit limit
            reason = str(exc).splitlines()[0].split("; use sys.")[0]
            raise BadRequest(f"body: not valid JSON ({reason})") from None
        if not isinstance(body, dict):
            raise BadRequest(f"body: expected a JSON object, got {type(body).__name__}")
        if len(raw) > MAX_BODY_BYTES and body.get("start") is None and body.get("end") is None:
            raise BadRequest(
                f"body: {len(raw)} bytes is over the limit of {MAX_BODY_BYTES}"
                f" ({MAX_CLIP_BODY_BYTES} with a start or end clip)"
            )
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
        self._long_take(body, req)
        return req

    def _long_take(self, body: Dict[str, Any], req: Dict[str, Any]) -> None:
        """``seconds`` (a take of that length) or ``sequence`` ("walk:4,run:3[:style]"): docs/long-takes.md."""
        req["seconds"] = None if body.get("seconds") is None else _float(body, "seconds", 0.1, MAX_SECONDS)
        sequence = body.get("sequence")
        if sequence is not None:
            if not isinstance(sequence, str):
                raise BadRequest(f"sequence: expected text like 'walk:4,run:3', got {json.dumps(sequence)}")
            if req["seconds"] is not None or req["label"] is not None:
                raise BadRequest("sequence: names its own actions and lengths; leave seconds and label out")
            try:
                segments = parse_sequence(sequence, "sequence")
            except ValueError as exc:
                raise BadRequest(str(exc)) from None
            if sum(seg.seconds for seg in segments) > MAX_SECONDS:
                raise BadRequest(f"sequence: longer than the maximum of {MAX_SECONDS:g} s")
        req["sequence"] = sequence
        for key in ("start", "end"):
            text = body.get(key)
            if text is not None:
                if not isinstance(text, str):
                    raise BadRequest(f"{key}: expected a clip's BVH text, got {type(text).__name__}")
                if req["seconds"] is None and sequence is None:
                    raise BadRequest(f"{key}: give seconds or sequence for the take around the clip")
                try:
                    text = parse_clip(text, self.pipe.skeleton, float(self.pipe.fps), key)
                except ValueError as exc:
                    raise BadRequest(str(exc).splitlines()[0]) from None
            req[key] = text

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
                lo, hi = OPTION_BOUNDS.get(key, (None, None))
                if lo is not None and not lo <= value <= hi:
                    raise BadRequest(f"options.{key}: expected {lo:g} <= {key} <= {hi:g}, got {value:g}")
                out[key] = value
        return out

    def sample(self, req: Dict[str, Any], alive: Callable[[], bool] = lambda: True) -> Tuple[Any, Dict[str, Any]]:
        """Sample a validated request in its turn; returns (samples, response metadata).

        Args:
            req: from :meth:`parse`.
            alive: False once the client has gone (the work is then abandoned).

        Raises:
            BadRequest: the pipeline refused the request.
            Abandoned: busy (503), a limit passed, the client left or the server stops.
        """
        kwargs: Dict[str, Any] = {"label": req["label"], "sampler": req["sampler"], "seed": req["seed"]}
        if req["style"] is not None:
            kwargs["style"] = req["style"]
        if req["guidance"] is not None:
            kwargs["guidance"] = req["guidance"]
        with self._pending_lock:
            if self.stopping.is_set() or self._pending >= self.max_pending:
                raise Abandoned(503, f"busy: {self._pending} requests are sampling or waiting; retry shortly")
            self._pending += 1
        try:
            with self.lock:
                budget = WorkBudget(self.max_evaluations, self.time_limit_s, alive, self.stopping, self.lock)
                current_budget(budget, set_=True)
                t0 = time.perf_counter()
                try:
                    if req.get("seconds") is not None or req.get("sequence") is not None:
                        take = generate(
                            self.pipe,
                            req["seconds"],
                            req["sequence"],
                            n=req["n"],
                            start=req.get("start"),
                            end=req.get("end"),
                            **{k: v for k, v in kwargs.items() if k != "sampler"},
                            sampler=req["sampler"],
                        )
                        samples, self.pipe.last_nfe = take.samples, take.nfe
                    else:
                        samples = self.pipe.sample(req["n"], **kwargs)
                except (ValueError, TypeError, KeyError, ArithmeticError, AssertionError) as exc:
                    msg = exc.args[0] if isinstance(exc, KeyError) and exc.args else exc
                    raise BadRequest(str(msg).splitlines()[0] if str(msg) else type(exc).__name__) from None
                finally:
                    current_budget(None, set_=True)
                elapsed = time.perf_counter() - t0
                nfe = getattr(self.pipe, "last_nfe", None)
        finally:
            with self._pending_lock:
                self._pending -= 1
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

    def sample_json(self, raw: bytes, alive: Callable[[], bool] = lambda: True) -> Dict[str, Any]:
        """The body of ``POST /api/sample``: positions (n, frames, joints, 3) in metres, metadata,
        and each motion's and the set's plausibility figures (``stats``, ``group_stats``:
        :func:`flowkit_motion.render.motion_stats.group_stats`)."""
        samples, meta = self.sample(self.parse(raw), alive)
        pos = np.round(np.asarray(samples.positions, dtype=np.float64), 5)
        per, summary = group_stats(list(np.asarray(samples.positions)), samples.skeleton, samples.fps)
        return {"positions": pos.tolist(), **meta, "stats": per, "group_stats": summary}

    def sample_npz(self, raw: bytes, alive: Callable[[], bool] = lambda: True) -> bytes:
        """A sample file (``flowkit_motion.data.save_samples`` format) of the request's motions."""
        samples, _ = self.sample(self.parse(raw), alive)
        with tempfile.TemporaryDirectory() as tmp:
            save = getattr(self.pipe, "save", None)  # the pipeline's own writer keeps what it adds (styles)
            if callable(save):
                path = Path(save(samples, Path(tmp) / "motions.npz"))
            else:
                path = save_samples(
                    Path(tmp) / "motions.npz",
                    samples.positions,
                    samples.labels,
                    samples.label_names,
                    samples.skeleton,
                    samples.fps,
                )
            return path.read_bytes()

    def sample_bvh_zip(self, raw: bytes, alive: Callable[[], bool] = lambda: True) -> bytes:
        """A zip with one BVH file per motion of the request."""
        samples, meta = self.sample(self.parse(raw), alive)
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
