"""``flowkit-motion sample``: draw motions from a trained run and save them (.npz, optional BVH).

Example::

    flowkit-motion sample --run runs/dsdfm --n 1000 --out samples.npz
    flowkit-motion sample --run runs/dsdfm --n 16 --label run --sampler euler --steps 1 --out one_step.npz
    flowkit-motion sample --run runs/styles --n 16 --label walk --style elderly --guidance 2 --out walk.npz
    flowkit-motion sample --pretrained dsdfm-bandai --n 16 --label walk --out walk.npz
    flowkit-motion sample --pretrained bandai-namco-2 --sequence walk:4,run:3 --out take.npz  (_sample_long.py)
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

from flowkit.cli_errors import command_device
from flowkit.devices import add_device_argument
from flowkit.guidance import check_guidance_scale
from flowkit.outputs import add_overwrite_argument, check_output_file, check_output_folder
from flowkit_motion.cli._sample_long import add_long_arguments, run_long, wants_long
from flowkit_motion.cli.train import add_progress_arguments
from flowkit_motion.eval.footlock import foot_lock
from flowkit_motion.method.bvh_files import is_bvh_file
from flowkit_motion.method.config import parse_value
from flowkit_motion.method.packed import load_pretrained, recommended_sampling
from flowkit_motion.method.pipeline import load
from flowkit_motion.method.schema import ConfigError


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
    p.add_argument("--n", type=int, default=None, help="number of motions (default 100; long takes: 1)")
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
    add_device_argument(p, default=None, what="sampling")
    p.add_argument("--out", required=True, help="output .npz (flowkit_motion.data.save_samples format)")
    p.add_argument("--bvh", default=None, metavar="DIR", help="also write every motion as a BVH file into DIR")
    p.add_argument(
        "--foot-lock",
        action="store_true",
        help="also write OUT.footlock.npz: the same motions after the foot-lock clean-up (contact feet held, legs "
        "bent to follow); --out keeps the model's own motions",
    )
    add_overwrite_argument(p, "an existing --out file and the BVH files of a non-empty --bvh DIR")

    add_progress_arguments(p)
    add_long_arguments(p)
    p.set_defaults(func=run)


def sampler_overrides(args: argparse.Namespace) -> dict:
    """The sampler options given on the command line (name, steps, eta, --set)."""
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


OPTION_WORDS = ("label", "style", "guidance", "snap", "pretrained", "reconstruct_from", "feet", "foot_lock")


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
        return exc  # its own class: a corrupt file stays exit 1
    return ValueError("--" + word.replace("_", "-") + first[len(word) :] + sep + rest)


def footlock_path(out: str) -> Path:
    """Where ``--foot-lock`` writes the cleaned-up motions, beside the model's own file.

    Example:
        >>> footlock_path("runs/gen.npz").as_posix()
        'runs/gen.footlock.npz'
    """
    p = Path(out)
    return p.with_name(p.stem + ".footlock" + p.suffix)


def run(args: argparse.Namespace) -> int:
    long_take = wants_long(args)
    if args.n is None:
        args.n = 1 if long_take else 100
    if args.n < 1:
        raise ValueError(f"--n must be >= 1, got {args.n}")
    if args.batch_size < 1:
        raise ValueError(f"--batch-size must be >= 1, got {args.batch_size}")
    # refused before anything is loaded or sampled
    check_output_file(args.out, args.overwrite)
    if args.foot_lock:
        check_output_file(footlock_path(args.out), args.overwrite)
    if args.bvh:
        check_output_folder(args.bvh, args.overwrite, is_bvh_file, "--bvh", "BVH files")
    device = command_device(args.device)
    if args.guidance is not None:
        check_guidance_scale(args.guidance, "--guidance")
    guidance, snap = args.guidance, args.snap
    if args.pretrained:
        try:
            pipe = load_pretrained(args.pretrained, device=device)
        except ValueError as exc:
            raise as_option_error(exc) from None
        guidance, snap = recommended_sampling(pipe, guidance, snap)
    else:
        pipe = load(args.run, device=device)
    if long_take:
        return _write_long(args, pipe, guidance)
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
    _write_footlock(args, pipe, samples)
    if args.bvh:
        paths = pipe.write_bvh(samples, Path(args.bvh), overwrite=args.overwrite)
        print(f"{len(paths)} BVH files written to {args.bvh}")
    return 0


def _write_footlock(args: argparse.Namespace, pipe, samples) -> None:
    if args.foot_lock:
        locked = foot_lock(samples.positions, samples.skeleton).astype("float32")
        path = pipe.save(dataclasses.replace(samples, positions=locked), footlock_path(args.out))
        print(f"the same motions after the foot-lock clean-up written to {path}")


def _write_long(args: argparse.Namespace, pipe, guidance) -> int:
    try:
        take = run_long(
            args, pipe, guidance, sampler_overrides(args) or None, parse_label(args.label), parse_label(args.style)
        )
    except ValueError as exc:
        raise as_option_error(exc) from None
    out = pipe.save(take.samples, args.out)
    seconds = take.samples.positions.shape[1] / pipe.fps
    print(f"{args.n} take(s) of {seconds:g} s ({len(take.windows)} windows, {take.wall_s:.1f} s) written to {out}")
    _write_footlock(args, pipe, take.samples)
    if args.bvh:
        paths = pipe.write_bvh(take.samples, Path(args.bvh), overwrite=args.overwrite)
        print(f"{len(paths)} BVH files written to {args.bvh}")
    return 0
