"""``flowkit-motion train-evaluator``: train the action-recognition evaluator and cache it.

Example::

    flowkit-motion train-evaluator --data bandai-namco-2
    flowkit-motion train-evaluator --data bvh-folder --data-root my_capture --label-pattern '^(?P<label>[a-z]+)_'
"""

from __future__ import annotations

import argparse

from flowkit.outputs import add_overwrite_argument
from flowkit_motion.cli.data import add_loader_arguments, loader_options
from flowkit_motion.eval.registry import train_and_save_evaluator


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "train-evaluator",
        help="train the GRU action-recognition evaluator on a dataset's train split (about 1-2 min on 2 cores)",
        description="Train Action2Motion's recogniser on the train split, save it (versioned, with checksum) "
        "into the cache and report accuracy on the real test clips.",
    )
    p.add_argument(
        "--data",
        default="bandai-namco-2",
        help="dataset: bandai-namco-2 (default), bandai-namco-1, or bvh-folder (any folder of labelled "
        "BVH files: --data-root DIR, labels from a sidecar, per-file JSON or --label-pattern)",
    )
    p.add_argument(
        "--data-root",
        "--root",
        dest="root",
        default=None,
        help="folder holding the dataset (default: the shared data folder; required for bvh-folder)",
    )
    add_loader_arguments(p)
    p.add_argument("--out", default=None, help="evaluator file (default: the cache path load_evaluator looks in)")
    p.add_argument(
        "--target",
        choices=["action", "style"],
        default="action",
        help="what the recogniser learns: the clips' actions (the evaluator of FID/accuracy) or their "
        "styles (style accuracy of style-conditioned samples)",
    )
    p.add_argument("--epochs", type=int, default=None, help="training epochs (default: the recipe's)")
    p.add_argument("--seed", type=int, default=0)
    add_overwrite_argument(p, "an existing --out or --report, and retrain over a cached evaluator", "--force")
    p.add_argument("--report", default=None, help="also write the training report as JSON here")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    ev, report, path = train_and_save_evaluator(
        args.data,
        args.out,
        epochs=args.epochs,
        seed=args.seed,
        target=args.target,
        overwrite=args.overwrite,
        root=args.root,
        report_path=args.report,
        log=print,
        data_options=loader_options(args.data, args),
    )
    if report is None:
        acc = ev.meta.get("test_accuracy")
        print(f"cached evaluator {path} (test accuracy {acc:.3f}); pass --overwrite to retrain")
        return 0
    print(f"saved {path} (weights sha256 {ev.checksum[:16]})")
    print(
        f"{args.target} test-split accuracy: {report['test_accuracy']:.3f}"
        f" on {report['test_clips']} real held-out clips "
        f"(trained on {report['train_clips']}, {report['seconds']:.0f} s)"
    )
    for name, acc in report["per_class_test_accuracy"].items():
        print(f"  {name:<22} {acc:.3f}")
    return 0
