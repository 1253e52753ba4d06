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
import sys
from typing import Optional, Sequence

from flowkit_motion.errors import RunInterrupted


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="flowkit-motion", description="Human-motion synthesis with flowkit (DSDFM).")
    parser.add_argument(
        "--threads", type=int, default=int(os.environ.get("FLOWKIT_THREADS", "1")), metavar="N",
        help="torch intra-op threads (default 1, or $FLOWKIT_THREADS): the models' matrix products are "
        "small, so extra threads mostly spin-wait, and slow down badly when other processes share the cores",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for info in sorted(pkgutil.iter_modules(__path__), key=lambda m: m.name):
        if info.name.startswith("_"):
            continue
        module = importlib.import_module(f"{__name__}.{info.name}")
        module.register(sub)
    return parser


def main(argv: Optional[Sequence[str]] = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    if args.threads < 1:
        parser.error(f"--threads must be >= 1, got {args.threads}")
    import torch

    torch.set_num_threads(args.threads)
    try:
        return int(args.func(args) or 0)
    except (ValueError, FileNotFoundError, KeyError, RunInterrupted) as exc:
        # user errors: one clear line, no traceback
        msg = exc.args[0] if isinstance(exc, KeyError) and exc.args else exc
        print(f"flowkit-motion {args.command}: error: {msg}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
