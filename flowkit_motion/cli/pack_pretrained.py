"""``flowkit-motion pack-pretrained``: turn a trained run into a pretrained-model folder.

Example::

    flowkit-motion evaluate --run runs/dsdfm --out runs/dsdfm/eval/metrics
    flowkit-motion pack-pretrained --run runs/dsdfm --name dsdfm-bandai --metrics runs/dsdfm/eval/metrics.json
"""

from __future__ import annotations

import argparse

from flowkit_motion.pretrained import pack_pretrained


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "pack-pretrained",
        help="write flowkit_motion/pretrained/NAME from a trained run (float16 weights, evaluators, "
        "licence, model card, checksums; at most 10 MB)",
        description="Pack a trained run as a pretrained model: float16 weights of both stages, the action (and "
        "style) evaluators, a LICENCE note, model_card.json and a sha256 manifest. Refuses a folder "
        "over 10 MB; writes nothing on any error.",
    )
    p.add_argument("--run", required=True, help="trained run folder")
    p.add_argument("--name", required=True, help="model name (folder name)")
    p.add_argument(
        "--out", default=None, metavar="DIR", help="parent folder (default: the package's flowkit_motion/pretrained)"
    )
    p.add_argument("--evaluator", default=None, help="action evaluator file (default: the cached one)")
    p.add_argument(
        "--style-evaluator",
        default=None,
        help="style evaluator file (default: the cached one for style-conditioned runs)",
    )
    p.add_argument(
        "--metrics", default=None, metavar="JSON", help="an evaluate JSON of this run, copied into the model card"
    )
    p.add_argument(
        "--guidance",
        type=float,
        default=None,
        metavar="W",
        help="recommended guidance scale for the model card (default 1)",
    )
    p.add_argument(
        "--snap",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="recommended snap-to-codebook setting (default: the run's)",
    )
    p.add_argument("--overwrite", action="store_true", help="replace an existing folder of that name")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    pack_pretrained(
        args.run,
        args.name,
        args.out,
        evaluator=args.evaluator,
        style_evaluator=args.style_evaluator,
        metrics=args.metrics,
        guidance=args.guidance,
        snap=args.snap,
        overwrite=args.overwrite,
        log=print,
    )
    return 0
