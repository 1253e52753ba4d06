"""``flowkit-motion plot RUN``: losses and learning rate of both training stages as PNG."""

from __future__ import annotations

import argparse
from pathlib import Path

from flowkit.outputs import add_overwrite_argument, check_output_file
from flowkit_motion.render.plots import plot_run


def register(subparsers) -> None:
    p = subparsers.add_parser("plot", help="plot a run's training curves (both stages) to PNG")
    p.add_argument("run", metavar="RUN", help="run folder")
    p.add_argument("--out", default=None, help="output .png (default RUN/curves.png)")
    add_overwrite_argument(p, "an existing --out (or RUN/curves.png)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    folder = Path(args.run)
    if not folder.is_dir():
        raise FileNotFoundError(f"RUN {folder}: no such folder")
    out = args.out or folder / "curves.png"
    check_output_file(out, args.overwrite)
    out = plot_run(folder, out)
    print(f"wrote {out}")
    return 0
