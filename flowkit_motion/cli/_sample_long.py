"""The long-take options of ``flowkit-motion sample`` (:mod:`flowkit_motion.method.long`).

Example::

    flowkit-motion sample --pretrained bandai-namco-2 --seconds 30 --label walk --out walk30.npz
    flowkit-motion sample --pretrained bandai-namco-2 --sequence walk:4,run:3,wave-both-hands:2 --out seq.npz
    flowkit-motion sample --pretrained bandai-namco-2 --start clip.bvh --seconds 5 --out more.npz
    flowkit-motion sample --pretrained bandai-namco-2 --start a.bvh --end b.bvh --seconds 4 --out gap.npz
    flowkit-motion sample --pretrained bandai-namco-2 --edit clip.bvh --keep legs --out arms.npz
"""

from __future__ import annotations

import argparse
from typing import Any, Optional

from flowkit_motion.method.given import JOINT_GROUPS, joint_indices, read_clip
from flowkit_motion.method.long import generate
from flowkit_motion.method.long_segments import MAX_SECONDS, check_seconds

LONG_OPTIONS = ("seconds", "sequence", "start", "end", "edit")


def add_long_arguments(p: argparse.ArgumentParser) -> None:
    """Add the long-take options to the ``sample`` parser."""
    g = p.add_argument_group("long and controlled takes (one take per --n, default 1)")
    g.add_argument("--seconds", type=float, default=None, help="a take of this length, any number of windows")
    g.add_argument(
        "--sequence",
        default=None,
        metavar="ACTION:SECONDS[:STYLE],...",
        help="segments in order with transitions, e.g. walk:4,run:3,wave-both-hands:2 (total = their sum)",
    )
    g.add_argument(
        "--start", default=None, metavar="CLIP", help="continue this clip (.bvh or .npz): first frame = its last pose"
    )
    g.add_argument("--end", default=None, metavar="CLIP", help="lead into this clip: last frame = its first pose")
    g.add_argument("--edit", default=None, metavar="CLIP", help="redo this clip except the --keep joints")
    g.add_argument(
        "--keep",
        default=None,
        metavar="JOINTS",
        help=f"joints --edit keeps: groups ({', '.join(JOINT_GROUPS)}) and joint names or indices, comma-separated",
    )
    g.add_argument(
        "--max-seconds", type=float, default=MAX_SECONDS, help=f"longest take accepted (default {MAX_SECONDS:g})"
    )
    g.add_argument("--overlap", type=int, default=None, metavar="FRAMES", help="frames windows share (default: half)")
    g.add_argument(
        "--inpaint",
        choices=("guide", "replace"),
        default="guide",
        help="how a window holds its fixed frames' latents (flowkit.samplers.InpaintingSampler)",
    )


def wants_long(args: argparse.Namespace) -> bool:
    """Whether the command asks for a long or controlled take."""
    if args.keep is not None and args.edit is None:
        raise ValueError("--keep: applies to --edit CLIP")
    return any(getattr(args, k) is not None for k in LONG_OPTIONS)


def check_long_arguments(args: argparse.Namespace) -> None:
    """Refuse contradictory or out-of-range long-take options before anything runs."""
    if args.seconds is not None:
        check_seconds(args.seconds, "--seconds")
    check_seconds(args.max_seconds, "--max-seconds")
    if args.edit is not None and (args.seconds is not None or args.sequence is not None):
        raise ValueError("--edit: the take has the clip's length; leave out --seconds and --sequence")
    if args.edit is not None and args.keep is None:
        raise ValueError("--keep: --edit needs the joints to keep (e.g. --keep legs)")
    if args.edit is not None and (args.start is not None or args.end is not None):
        raise ValueError("--edit: not with --start / --end")
    if args.edit is None and args.seconds is None and args.sequence is None:
        raise ValueError("--seconds: give the take's length (or --sequence)")


def run_long(
    args: argparse.Namespace, pipe: Any, guidance: Optional[float], sampler: Optional[dict], label: Any, style: Any
) -> Any:
    """Generate the takes the options ask for; returns :class:`flowkit_motion.method.long.LongTake`.

    ``label`` and ``style`` are the parsed ``--label`` / ``--style`` (one action for a
    ``--seconds`` take; a ``--sequence`` names its own).
    """
    check_long_arguments(args)
    clips = {
        k: None if getattr(args, k) is None else read_clip(getattr(args, k), pipe.skeleton, pipe.fps, f"--{k}")
        for k in ("start", "end", "edit")
    }
    keep = None if args.edit is None else joint_indices(pipe.skeleton, args.keep, "--keep")
    return generate(
        pipe,
        seconds=args.seconds,
        sequence=args.sequence,
        label=label,
        style=style,
        start=clips["start"],
        end=clips["end"],
        edit=clips["edit"],
        keep=keep,
        n=1 if args.n is None else args.n,
        seed=args.seed,
        guidance=guidance,
        sampler=sampler,
        overlap=args.overlap,
        inpaint=args.inpaint,
        max_seconds=args.max_seconds,
    )
