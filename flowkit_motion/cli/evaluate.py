"""``flowkit-motion evaluate``: the paper's metrics for a sample file or a trained run."""
from __future__ import annotations

import argparse
from pathlib import Path


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "evaluate",
        help="FID, KID, precision, recall, diversity (+ accuracy, multimodality) with 95%% intervals",
        description="Evaluate generated motions against real ones (R repeats, mean ± 1.96·std/√R), with a "
                    "'Real' row (test clips against train clips). Writes JSON and Markdown and prints the table.",
    )
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--samples", help="sample file (.npz from save_samples / flowkit-motion sample)")
    src.add_argument("--run", help="trained run folder: sample --n motions from it first")
    p.add_argument("--data", default=None, help="dataset / evaluator (default: from the samples' skeleton)")
    p.add_argument("--data-root", "--root", dest="root", default=None, help="folder holding the dataset")
    p.add_argument("--n", type=int, default=1000, help="motions per set and repeat (default 1000)")
    p.add_argument("--repeats", type=int, default=20, help="repeats R (default 20)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--evaluator", default=None, help="evaluator file (default: the cached one, trained if missing)")
    p.add_argument("--label", default=None,
                   help="with --run: action for all samples (default: every action equally often, or none "
                        "for unconditional runs)")
    p.add_argument("--name", default=None, help="row name (default: Generated, or the run folder's name)")
    p.add_argument("--out", default=None,
                   help="output prefix: writes PREFIX.json and PREFIX.md (default: next to the samples, "
                        "or RUN/eval/metrics)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from flowkit_motion.eval.protocol import to_markdown
    from flowkit_motion.eval.source import evaluate_source

    result, paths = evaluate_source(
        args.samples, args.run, data=args.data, root=args.root, n=args.n, repeats=args.repeats, seed=args.seed,
        evaluator=args.evaluator, label=args.label, name=args.name, out=args.out,
    )
    print(to_markdown(result))
    print("wrote " + ", ".join(str(p) for p in paths))
    return 0
