"""``flowkit-motion serve --run RUN``: a local web app to generate and view motions.

Example::

    flowkit-motion serve --run runs/dsdfm            # then open http://127.0.0.1:8000
"""

from __future__ import annotations

import argparse
import math
import os
import signal
import sys
import threading
import time

from flowkit.cli_errors import command_device
from flowkit.devices import add_device_argument


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "serve",
        help="web app: generate motions from a run and view them in the browser",
        description="Serve the viewer page and its JSON API (see docs/viewer.md) for one trained run.",
    )
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--run", help="run folder written by 'flowkit-motion train'")
    src.add_argument("--pretrained", metavar="NAME", help="a pretrained pipeline by name")
    p.add_argument("--host", default="127.0.0.1", help="address to bind (default 127.0.0.1: this machine only)")
    p.add_argument("--port", type=int, default=8000, help="port (default 8000; 0 = any free port)")
    p.add_argument("--max-n", type=int, default=100, help="most motions per request (default 100)")
    p.add_argument("--max-steps", type=int, default=1000, help="most sampler steps per request (default 1000)")
    p.add_argument(
        "--time-limit", type=float, default=60.0, help="most seconds of sampling per request, then 503 (default 60)"
    )
    p.add_argument(
        "--max-pending", type=int, default=32, help="most requests sampling or waiting; more get 503 (default 32)"
    )
    p.add_argument("--max-connections", type=int, default=256, help="most open connections; more get 503 (default 256)")
    p.add_argument(
        "--timeout", type=float, default=10.0, help="seconds a connection may stay silent, then closed (default 10)"
    )
    add_device_argument(p, default="cpu", what="the served model")
    p.add_argument("--quiet", action="store_true", help="no line per request on stderr")
    p.set_defaults(func=run)


def load_pipeline(args: argparse.Namespace):
    """The pipeline named by --run or --pretrained, and a name for the page."""
    import flowkit_motion

    device = command_device(args.device)  # an unknown or absent device: one error line

    if args.pretrained is not None:
        load_pretrained = getattr(flowkit_motion, "load_pretrained", None)
        if load_pretrained is None:
            raise ValueError(
                f"--pretrained {args.pretrained}: this flowkit_motion has no pretrained pipelines; use --run RUN"
            )
        import inspect

        try:
            takes_device = "device" in inspect.signature(load_pretrained).parameters
        except (TypeError, ValueError):
            takes_device = False
        pipe = load_pretrained(args.pretrained, device=device) if takes_device else load_pretrained(args.pretrained)
        return pipe, args.pretrained
    return flowkit_motion.load(args.run, device=device), str(args.run)


def _interrupt(signum, frame) -> None:
    raise KeyboardInterrupt


def run(args: argparse.Namespace) -> int:
    from flowkit_motion.render.http_api import make_server
    from flowkit_motion.render.plots import plot_images
    from flowkit_motion.render.server import ViewerApp

    if not 0 <= args.port <= 65535:
        raise ValueError(f"--port: expected 0..65535, got {args.port}")
    if args.max_n < 1 or args.max_steps < 1:
        raise ValueError(f"--max-n and --max-steps must be >= 1, got {args.max_n} and {args.max_steps}")
    if not (math.isfinite(args.time_limit) and 0 < args.time_limit <= 86400):
        raise ValueError(f"--time-limit: expected seconds in (0, 86400], got {args.time_limit}")
    if not (math.isfinite(args.timeout) and 0 < args.timeout <= 3600):
        raise ValueError(f"--timeout: expected seconds in (0, 3600], got {args.timeout}")
    if args.max_pending < 1 or args.max_connections < 1:
        raise ValueError(
            f"--max-pending and --max-connections must be >= 1, got {args.max_pending} and {args.max_connections}"
        )
    # Ctrl-C and SIGTERM stop cleanly at any moment (loading, serving, sampling), also when
    # started in the background (where a shell ignores SIGINT)
    previous = {s: signal.signal(s, _interrupt) for s in (signal.SIGINT, signal.SIGTERM)}
    app = server = None
    try:
        pipe, name = load_pipeline(args)
        plots = plot_images(args.run) if args.run else []
        app = ViewerApp(
            pipe,
            name=name,
            max_n=args.max_n,
            max_steps=args.max_steps,
            plots=plots,
            time_limit_s=args.time_limit,
            max_pending=args.max_pending,
        )
        try:
            server = make_server(
                app, args.host, args.port, quiet=args.quiet, max_connections=args.max_connections, timeout=args.timeout
            )
        except OSError as exc:
            raise ValueError(
                f"--host/--port: cannot listen on {args.host}:{args.port} ({exc.strerror or exc})"
            ) from None
        host, port = server.server_address[:2]
        shown = f"[{host}]" if ":" in host else host
        print(f"serving {name} on http://{shown}:{port}/ (Ctrl-C stops)", flush=True)
        server.serve_forever(poll_interval=0.2)
    except KeyboardInterrupt:
        pass
    finally:
        if app is not None:
            app.stopping.set()  # sampling in progress stops at its next model evaluation
        for s, handler in previous.items():
            signal.signal(s, handler)
        if server is not None:
            server.server_close()
    print("stopped", file=sys.stderr)
    if app is not None:
        _leave_when_workers_are_out(app)
    return 0


def _leave_when_workers_are_out(app, wait_s: float = 5.0) -> None:
    """Wait until no request is sampling, then (if connection threads remain) exit at once.

    Interpreter shutdown with a thread inside torch aborts the process (exit 134,
    "terminate called without an active exception"); idle connection threads hold no
    state, so leaving with ``os._exit(0)`` after flushing loses nothing.
    """
    end = time.monotonic() + wait_s
    while app.pending() and time.monotonic() < end:
        time.sleep(0.02)
    if threading.active_count() > 1:
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(0)
