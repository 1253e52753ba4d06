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
import sys
from typing import Optional, Sequence

import torch

from flowkit.cli_errors import guarded
from flowkit.cpus import resolve_threads


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="flowkit-motion", description="Human-motion synthesis with flowkit (DSDFM).")
    parser.add_argument(
        "--threads",
        default=os.environ.get("FLOWKIT_THREADS"),
        metavar="N|auto",
        help="torch intra-op threads, or 'auto' (the cores idle when the command starts). Default "
        "$FLOWKIT_THREADS, else 'auto' for demo and 1 for the other commands: extra threads speed up "
        "stage-1 training on idle cores but spin-wait, and slow down badly, when other processes share them",
    )
    parser.add_argument("--debug", action="store_true", help="print the traceback of a failure (also FLOWKIT_DEBUG=1)")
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


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Entry point of ``flowkit-motion``; returns the exit code (see flowkit.cli_errors)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    args.invocation = invocation(argv)

    def command() -> int:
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
