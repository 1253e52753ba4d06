"""``flowkit-motion serve --run RUN``: a local web app to generate and view motions.

Example::

    flowkit-motion serve --run runs/dsdfm            # then open http://127.0.0.1:8000
"""

from __future__ import annotations

import argparse
import signal
import sys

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
    from flowkit_motion.render.plots import plot_images
    from flowkit_motion.render.server import ViewerApp, make_server

    if not 0 <= args.port <= 65535:
        raise ValueError(f"--port: expected 0..65535, got {args.port}")
    if args.max_n < 1 or args.max_steps < 1:
        raise ValueError(f"--max-n and --max-steps must be >= 1, got {args.max_n} and {args.max_steps}")
    pipe, name = load_pipeline(args)
    plots = plot_images(args.run) if args.run else []
    app = ViewerApp(pipe, name=name, max_n=args.max_n, max_steps=args.max_steps, plots=plots)
    try:
        server = make_server(app, args.host, args.port, quiet=args.quiet)
    except OSError as exc:
        raise ValueError(f"--host/--port: cannot listen on {args.host}:{args.port} ({exc.strerror or exc})") from None
    host, port = server.server_address[:2]
    shown = f"[{host}]" if ":" in host else host
    print(f"serving {name} on http://{shown}:{port}/ (Ctrl-C stops)", flush=True)
    # Ctrl-C and SIGTERM stop cleanly, also when started in the background (where a shell ignores SIGINT)
    previous = {s: signal.signal(s, _interrupt) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        server.serve_forever(poll_interval=0.2)
    except KeyboardInterrupt:
        pass
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
        server.server_close()
    print("stopped", file=sys.stderr)
    return 0
