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
lock (the pipeline's modules are not re-entrant); every request is validated
(:mod:`flowkit_motion.render.requests`) before it takes the lock, and a bad one gets HTTP
400 with a one-line message.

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
import tempfile
import threading
import time
import zipfile
from pathlib import Path
from typing import Any, Callable, Dict, List, Optional, Tuple

import numpy as np

import flowkit.samplers
from flowkit_motion.data import save_samples, write_bvh
from flowkit_motion.method.long import generate
from flowkit_motion.render.guard import Abandoned, FairTurn, WorkBudget, current_budget, watch_model
from flowkit_motion.render.motion_stats import group_stats
from flowkit_motion.render.requests import BadRequest, parse_request
from flowkit_motion.render.viewer import page_html, skeleton_info

__all__ = [
    "EVALUATIONS_PER_STEP",
    "ViewerApp",
    "pipeline_guidance",
    "pipeline_styles",
]

_SCALARS = (bool, int, float, str)
# the most stage-2 evaluations one sampler step takes (dopri5's 6 stages, twice with guidance)
EVALUATIONS_PER_STEP = 12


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
        """Validate a request body against this run and these limits; returns the sampling arguments.

        Raises:
            BadRequest: see :func:`flowkit_motion.render.requests.parse_request`.
        """
        return parse_request(
            raw,
            max_n=self.max_n,
            labels=self.labels,
            conditional=self.conditional,
            styles=self.styles,
            supports_guidance=self.supports_guidance,
            max_guidance=self.max_guidance,
            samplers=self.samplers,
            default_sampler=self.default_sampler().get("name"),
            max_steps=self.max_steps,
            skeleton=self.pipe.skeleton,
            fps=self.pipe.fps,
        )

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
