"""The ``flowkit-motion`` command.

Each sub-command lives in its own module of this package and exposes
``register(subparsers)``, which adds a parser whose ``func`` default runs the command
with the parsed namespace and returns an exit code. Modules are found by name, so a new
command is one new file.
"""

from __future__ import annotations

import argparse
import importlib
import os
import pkgutil
import shutil
import signal
import sys
from typing import Optional, Sequence

# commands a signal should stop quietly (exit 0) from the first line of ``main``: a server
# has no result a signal could cut short, and its start-up imports take seconds
STOPPED_BY_SIGNAL = ("serve",)


def _add_global_options(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--threads",
        default=os.environ.get("FLOWKIT_THREADS"),
        metavar="N|auto",
        help="torch intra-op threads, or 'auto' (the cores idle when the command starts). Default "
        "$FLOWKIT_THREADS, else 'auto' for demo and 1 for the other commands: extra threads speed up "
        "stage-1 training on idle cores but spin-wait, and slow down badly, when other processes share them",
    )
    parser.add_argument("--debug", action="store_true", help="print the traceback of a failure (also FLOWKIT_DEBUG=1)")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="flowkit-motion", description="Human-motion synthesis with flowkit (DSDFM).")
    _add_global_options(parser)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for info in sorted(pkgutil.iter_modules(__path__), key=lambda m: m.name):
        if info.name.startswith("_"):
            continue
        module = importlib.import_module(f"{__name__}.{info.name}")
        module.register(sub)
    return parser


def invocation(argv: Sequence[str]) -> list[str]:
    """The command line that reruns ``argv`` (arguments after the program name) as typed:
    ``flowkit-motion ...`` for the console script, else ``python -m flowkit_motion ...``."""
    script = sys.argv[0] if sys.argv and sys.argv[0] else ""
    if os.path.basename(script) == "flowkit-motion":
        on_path = shutil.which("flowkit-motion")
        same = on_path is not None and os.path.realpath(on_path) == os.path.realpath(script)
        head = ["flowkit-motion" if same else os.path.abspath(script)]  # a venv not on PATH: its full path
    else:
        head = [sys.executable, "-m", "flowkit_motion"]
    return head + list(argv)


def command_named(argv: Sequence[str]) -> Optional[str]:
    """The sub-command ``argv`` names, found without importing any command module.

    Args:
        argv: the arguments after the program name.

    Returns:
        The first argument that is neither a global option nor its value, or None (no
        command, or global options the full parser will reject).

    Example:
        >>> command_named(["--threads", "2", "serve", "--run", "runs/x"])
        'serve'
    """
    parser = argparse.ArgumentParser(add_help=False, exit_on_error=False)
    _add_global_options(parser)
    try:
        _, rest = parser.parse_known_args(argv)
    except argparse.ArgumentError:
        return None
    return rest[0] if rest and not rest[0].startswith("-") else None


def _exit_quietly(signum, frame) -> None:
    # nothing is open or written yet; os.write because a print could re-enter a buffered write
    os.write(2, b"stopped\n")
    os._exit(0)


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Entry point of ``flowkit-motion``; returns the exit code (see flowkit.cli_errors)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    previous = {}
    if command_named(argv) in STOPPED_BY_SIGNAL:
        # before the command modules and torch are imported (seconds): the command installs
        # its own handlers once it has something to clean up
        previous = {s: signal.signal(s, _exit_quietly) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        return _run(argv)
    finally:
        for s, handler in previous.items():  # main called in-process leaves the caller's handlers
            signal.signal(s, handler)


def _run(argv: list[str]) -> int:
    from flowkit.cli_errors import guarded

    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    args.invocation = invocation(argv)

    def command() -> int:
        import torch

        from flowkit.cpus import resolve_threads

        typed = "--threads" in argv or any(a.startswith("--threads=") for a in argv)
        args.threads, args.threads_why = resolve_threads(
            args.threads if args.threads is not None else getattr(args, "default_threads", 1),
            name="--threads" if typed else "$FLOWKIT_THREADS",
        )
        torch.set_num_threads(args.threads)
        return int(args.func(args) or 0)

    return guarded(f"flowkit-motion {args.command}", command, debug=args.debug)


if __name__ == "__main__":
    sys.exit(main())
