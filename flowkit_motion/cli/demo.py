"""``flowkit-motion demo``: DSDFM end to end on Bandai-Namco-2 in minutes on a laptop CPU.

Parses the arguments of :func:`flowkit_motion.demo.run_demo`: trains the ``demo`` profile of
the ``dsdfm-quality`` config (both stages), samples every action, evaluates the samples,
renders a GIF grid, writes BVH files and prints the shipped pretrained model's numbers
beside the demo's. ``--quick`` trains the config's ``tiny`` profile instead (seconds; its
motions are not meant to look good).

Example::

    flowkit-motion demo --out flowkit-demo
"""

from __future__ import annotations

import argparse
from pathlib import Path

from flowkit_motion.cli.train import add_progress_arguments
from flowkit_motion.demo import DEFAULT_CONFIG, run_demo


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "demo",
        help="train DSDFM (demo profile) on Bandai-Namco-2, sample, evaluate, render (about 10 min on 2 cores)",
        description="Train the demo profile of DSDFM on Bandai-Namco-2, sample every action, evaluate, render a "
        "GIF grid and write BVH files; prints the shipped pretrained model's numbers beside the demo's.",
    )
    p.add_argument("--out", default="flowkit-demo", help="output folder (default: ./flowkit-demo)")
    p.add_argument(
        "--quick", action="store_true", help="the config's tiny profile: a seconds-scale smoke run (for tests)"
    )
    p.add_argument(
        "--config",
        default=DEFAULT_CONFIG,
        help=f"method config (default: {DEFAULT_CONFIG}; its demo profile, else cpu-quick)",
    )
    p.add_argument(
        "--cond",
        choices=["action", "action+style", "style", "none"],
        default=None,
        help="condition factors of the drift (default: the config's data.cond)",
    )
    p.add_argument("--data-root", default=None, help="folder holding the dataset (default: the loader's)")
    p.add_argument("--n-per-action", type=int, default=None, help="samples per action (default 60; 2 with --quick)")
    p.add_argument("--no-eval", action="store_true", help="skip the metrics")
    p.add_argument("--repeats", type=int, default=10, help="metric repeats for the 95%% intervals (default 10)")
    p.add_argument(
        "--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE", help="config override (repeatable)"
    )
    again = p.add_mutually_exclusive_group()
    again.add_argument("--overwrite", action="store_true", help="replace an existing demo run in --out")
    again.add_argument("--resume", action="store_true", help="continue an interrupted demo run in --out")
    add_progress_arguments(p)
    # the README's first command: use the idle cores (2 threads make stage 1 1.56x faster on
    # 2 idle cores; docs/performance.md); --threads N or $FLOWKIT_THREADS pins it
    p.set_defaults(func=run, default_threads="auto")


def run(args: argparse.Namespace) -> int:
    print(
        f"[demo] {args.threads} torch thread{'s' if args.threads > 1 else ''} "
        f"({getattr(args, 'threads_why', 'asked for')})",
        flush=True,
    )
    summary = run_demo(
        Path(args.out),
        quick=args.quick,
        config=args.config,
        cond=args.cond,
        data_root=args.data_root,
        n_per_action=args.n_per_action,
        evaluate=not args.no_eval,
        overrides=args.overrides,
        overwrite=args.overwrite,
        progress=args.progress,
        repeats=args.repeats,
        resume=args.resume,
        command=getattr(args, "invocation", None),
    )
    return 0 if summary.get("ok") else 1
