"""``flowkit-motion evaluate``: the paper's metrics for a sample file or a trained run."""

from __future__ import annotations

import argparse
from typing import Optional

from flowkit.outputs import add_overwrite_argument
from flowkit_motion.cli.data import add_loader_arguments, loader_options
from flowkit_motion.cli.sample import as_option_error, parse_label
from flowkit_motion.eval.protocol import to_markdown
from flowkit_motion.eval.source import evaluate_source


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "evaluate",
        help="FID, KID, precision, recall, diversity (+ accuracy, multimodality) with 95%% intervals",
        description="Evaluate generated motions against real ones (R repeats, mean ± 1.96·std/√R), with a "
        "'Real' row (test clips against train clips) and, for a run, a 'Reconstruction' row (the same "
        "test clips through the run's VQ-VAE). Writes JSON and Markdown and prints the table.",
    )
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--samples", help="sample file (.npz from save_samples / flowkit-motion sample)")
    src.add_argument("--run", help="trained run folder: sample --n motions from it first")
    src.add_argument(
        "--pretrained",
        metavar="NAME",
        help="pretrained model (shipped name or packed folder): sample --n motions with its recommended "
        "settings and evaluate them with the evaluators shipped with it",
    )
    p.add_argument(
        "--data",
        default=None,
        help="dataset / evaluator (default: a run's own dataset, else from the samples' skeleton)",
    )
    p.add_argument(
        "--data-root",
        "--root",
        dest="root",
        default=None,
        help="folder holding the dataset (default: a run's own data.root)",
    )
    add_loader_arguments(p)
    p.add_argument("--n", type=int, default=1000, help="motions per set and repeat (default 1000)")
    p.add_argument("--repeats", type=int, default=20, help="repeats R (default 20)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument(
        "--evaluator",
        default=None,
        help="evaluator file (default: the cached one of the dataset, its root and label options; trained if missing)",
    )
    p.add_argument(
        "--style-evaluator",
        default=None,
        help="style evaluator file for samples that carry styles (default: the cached one, trained if "
        "missing: flowkit-motion train-evaluator --target style)",
    )
    p.add_argument(
        "--label",
        default=None,
        help="with --run: action for all samples (default: every action equally often, or none for unconditional runs)",
    )
    p.add_argument("--style", default=None, help="with --run: style for all samples (runs trained with styles)")
    p.add_argument(
        "--guidance",
        type=float,
        default=None,
        metavar="W",
        help="with --run: classifier-free guidance scale (default: the run's stage2.guidance, 1 when unset)",
    )
    p.add_argument(
        "--snap",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="with --run: snap generated and reconstructed latents to the codebook (default: the run's)",
    )
    p.add_argument(
        "--reconstruct-from",
        default=None,
        metavar="RUN",
        help="with --samples: add the Reconstruction row with this run's VQ-VAE (with --run: always added)",
    )
    p.add_argument(
        "--feet",
        default=None,
        metavar="JOINT,JOINT",
        help="joints that touch the floor, for the plausibility table (default: the toe / foot / ankle joints "
        "by name, else the rest pose's lowest end joints)",
    )
    p.add_argument(
        "--plausibility",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="measure foot skating, jerk, bone lengths, ... of the Real, Reconstruction and generated motions "
        "(default: on)",
    )
    p.add_argument(
        "--foot-lock",
        action="store_true",
        help="add a plausibility row of the generated motions after the foot-lock clean-up (contact feet held, "
        "legs bent to follow); the model's own row stays",
    )
    p.add_argument("--name", default=None, help="row name (default: Generated, or the run folder's name)")
    p.add_argument(
        "--out",
        default=None,
        help="output prefix: writes PREFIX.json and PREFIX.md (default: next to the samples, or RUN/eval/metrics)",
    )
    add_overwrite_argument(p, "existing PREFIX.json / PREFIX.md")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    try:
        result, paths = evaluate_source(
            args.samples,
            args.run,
            pretrained=args.pretrained,
            data=args.data,
            root=args.root,
            n=args.n,
            repeats=args.repeats,
            seed=args.seed,
            evaluator=args.evaluator,
            style_evaluator=args.style_evaluator,
            label=parse_label(args.label),
            style=parse_label(args.style),
            guidance=args.guidance,
            snap=args.snap,
            reconstruct_from=args.reconstruct_from,
            name=args.name,
            out=args.out,
            overwrite=args.overwrite,
            data_options=loader_options(args.data, args),
            plausibility=args.plausibility,
            feet=parse_feet(args.feet),
            foot_lock=args.foot_lock,
        )
    except ValueError as exc:
        raise as_option_error(exc) from None
    print(to_markdown(result))
    print("wrote " + ", ".join(str(p) for p in paths))
    return 0


def parse_feet(text: Optional[str]) -> Optional[list[str]]:
    """``--feet Toes_L,Toes_R`` -> ["Toes_L", "Toes_R"] (None: by name).

    Example:
        >>> parse_feet("Toes_L, Toes_R"), parse_feet(None)
        (['Toes_L', 'Toes_R'], None)
    """
    if text is None:
        return None
    names = [f.strip() for f in text.split(",") if f.strip()]
    if not names:
        raise ValueError("feet: expected joint names separated by commas")
    return names
