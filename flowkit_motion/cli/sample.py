"""``flowkit-motion sample``: draw motions from a trained run and save them (.npz, optional BVH).

Example::

    flowkit-motion sample --run runs/dsdfm --n 1000 --out samples.npz
    flowkit-motion sample --run runs/dsdfm --n 16 --label run --sampler euler --steps 1 --out one_step.npz
    flowkit-motion sample --run runs/styles --n 16 --label walk --style elderly --guidance 2 --out walk.npz
    flowkit-motion sample --pretrained dsdfm-bandai --n 16 --label walk --out walk.npz
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from flowkit.outputs import add_overwrite_argument, check_output_file, check_output_folder
from flowkit_motion.method.pipeline import is_bvh_file


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "sample",
        help="generate motions from a trained run",
        description="Sample motions from a run folder written by 'flowkit-motion train'.",
    )
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--run", help="run folder")
    src.add_argument(
        "--pretrained",
        metavar="NAME",
        help="a pretrained model shipped in the package (or a packed folder); its recommended "
        "guidance and snap settings are the defaults",
    )
    p.add_argument("--n", type=int, default=100, help="number of motions")
    p.add_argument(
        "--label", default=None, help="action name or index (conditional runs; default: equally many of every action)"
    )
    p.add_argument(
        "--style",
        default=None,
        help="style name or index (runs trained with data.cond = 'action+style' or 'style'; "
        "default: every style in turn)",
    )
    p.add_argument(
        "--guidance",
        type=float,
        default=None,
        metavar="W",
        help="classifier-free guidance scale w >= 0 (default: the run's stage2.guidance, 1 = plain conditional "
        "sampling when unset; "
        "> 1 strengthens the action/style; conditional runs only)",
    )
    p.add_argument("--sampler", default=None, help="sampler name (default: the run's), e.g. divsde, euler, vp_sde")
    p.add_argument("--steps", type=int, default=None, help="sampler steps")
    p.add_argument("--eta", type=float, default=None, help="DivSDE diversity strength")
    p.add_argument(
        "--set",
        dest="sampler_options",
        action="append",
        default=[],
        metavar="OPTION=VALUE",
        help="another sampler option, e.g. --set probability_flow=true (repeatable)",
    )
    p.add_argument(
        "--snap",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="quantise generated latents to the codebook before decoding (default: the run's setting)",
    )
    p.add_argument("--seed", type=int, default=0, help="random seed")
    p.add_argument("--batch-size", type=int, default=512, help="motions per sampler call")
    p.add_argument("--device", default=None, help="auto, cpu, cuda or cuda:N (default: cuda when available)")
    p.add_argument("--out", required=True, help="output .npz (flowkit_motion.data.save_samples format)")
    p.add_argument("--bvh", default=None, metavar="DIR", help="also write every motion as a BVH file into DIR")
    add_overwrite_argument(p, "an existing --out file and the BVH files of a non-empty --bvh DIR")
    from flowkit_motion.cli.train import add_progress_arguments

    add_progress_arguments(p)
    p.set_defaults(func=run)


def sampler_overrides(args: argparse.Namespace) -> dict:
    """The sampler options given on the command line (name, steps, eta, --set)."""
    from flowkit_motion.method.config import parse_value
    from flowkit_motion.method.schema import ConfigError

    opts: dict = {}
    if args.sampler is not None:
        opts["name"] = args.sampler
    if args.steps is not None:
        opts["steps"] = args.steps
    if args.eta is not None:
        opts["eta"] = args.eta
    for item in args.sampler_options:
        if "=" not in item:
            raise ConfigError(f"--set {item!r} must look like option=value (e.g. --set probability_flow=true)")
        key, _, text = item.partition("=")
        opts[key.strip()] = parse_value(text.strip())
    return opts


def parse_label(text):
    """An action given on the command line: an index if it is an integer, else a name."""
    if text is None:
        return None
    return int(text) if text.lstrip("-").isdigit() else text


OPTION_WORDS = ("label", "style", "guidance", "snap", "pretrained", "reconstruct_from", "feet")


def as_option_error(exc: ValueError) -> ValueError:
    """The pipeline's message with its Python argument name written as the command-line option.

    Example:
        >>> str(as_option_error(ValueError("reconstruct_from: applies to samples")))
        '--reconstruct-from: applies to samples'
    """
    msg = str(exc)
    first, sep, rest = msg.partition(" ")
    word = first.rstrip(":")
    if word not in OPTION_WORDS:
        return ValueError(msg)
    return ValueError("--" + word.replace("_", "-") + first[len(word) :] + sep + rest)


def run(args: argparse.Namespace) -> int:
    from flowkit.cli_errors import command_device
    from flowkit_motion.method.pipeline import load

    if args.n < 1:
        raise ValueError(f"--n must be >= 1, got {args.n}")
    if args.batch_size < 1:
        raise ValueError(f"--batch-size must be >= 1, got {args.batch_size}")
    # refused before anything is loaded or sampled
    check_output_file(args.out, args.overwrite)
    if args.bvh:
        check_output_folder(args.bvh, args.overwrite, is_bvh_file, "--bvh", "BVH files")
    device = command_device(args.device)
    if args.guidance is not None:
        from flowkit.guidance import check_guidance_scale

        check_guidance_scale(args.guidance, "--guidance")
    guidance, snap = args.guidance, args.snap
    if args.pretrained:
        from flowkit_motion.pretrained import load_pretrained, recommended_sampling

        try:
            pipe = load_pretrained(args.pretrained, device=device)
        except ValueError as exc:
            raise as_option_error(exc) from None
        guidance, snap = recommended_sampling(pipe, guidance, snap)
    else:
        pipe = load(args.run, device=device)
    try:
        samples = pipe.sample(
            args.n,
            label=parse_label(args.label),
            sampler=sampler_overrides(args) or None,
            seed=args.seed,
            batch_size=args.batch_size,
            progress=sys.stderr.isatty() if args.progress is None else args.progress,
            snap=snap,
            style=parse_label(args.style),
            guidance=guidance,
        )
    except ValueError as exc:
        raise as_option_error(exc) from None
    out = pipe.save(samples, args.out)
    print(f"{args.n} motions ({pipe.describe_sampler(sampler_overrides(args) or None)}) written to {out}")
    if args.bvh:
        paths = pipe.write_bvh(samples, Path(args.bvh), overwrite=args.overwrite)
        print(f"{len(paths)} BVH files written to {args.bvh}")
    return 0
