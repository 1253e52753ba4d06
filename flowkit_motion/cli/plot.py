"""``flowkit-motion plot RUN``: losses and learning rate of both training stages as PNG."""

from __future__ import annotations

import argparse
from pathlib import Path


def register(subparsers) -> None:
    p = subparsers.add_parser("plot", help="plot a run's training curves (both stages) to PNG")
    p.add_argument("run", metavar="RUN", help="run folder")
    p.add_argument("--out", default=None, help="output .png (default RUN/curves.png)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from flowkit_motion.render.plots import plot_run

    folder = Path(args.run)
    if not folder.is_dir():
        raise FileNotFoundError(f"RUN {folder}: no such folder")
    out = plot_run(folder, args.out or folder / "curves.png")
    print(f"wrote {out}")
    return 0
