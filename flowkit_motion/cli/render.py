"""``flowkit-motion render FILE --out OUT.gif``: stick figures of a sample file (or a BVH)."""

from __future__ import annotations

import argparse
from pathlib import Path

from flowkit.outputs import add_overwrite_argument, check_output_file
from flowkit_motion.data.motion import check_fps
from flowkit_motion.data.samples import declared_values
from flowkit_motion.render import render_animation, render_filmstrip
from flowkit_motion.render.files import load_for_render

# the most frames one rendered motion may have (8 minutes at 20 fps): a GIF of more is
# not watchable and its frames would not fit in memory
MAX_RENDER_FRAMES = 10_000
# the most pose values a sample file may declare to be rendered (about 400 MB as float32)
MAX_RENDER_VALUES = 100_000_000


def register(subparsers) -> None:
    p = subparsers.add_parser("render", help="render a sample .npz (or a .bvh) to GIF / MP4 / filmstrip PNG")
    p.add_argument("file", metavar="FILE", help="sample .npz (see docs/motion-data.md) or .bvh")
    p.add_argument(
        "--out", required=True, help="output .gif, .mp4 (ffmpeg, or pip install 'flowkit[mp4]') or .png (filmstrip)"
    )
    p.add_argument(
        "--format", choices=("gif", "mp4", "png"), default=None, help="output format (default: --out's suffix)"
    )
    add_overwrite_argument(p, "an existing --out file")
    p.add_argument("--max", type=int, default=16, help="render at most this many samples (default 16)")
    p.add_argument("--cols", type=int, default=None, help="grid columns (default: square grid)")
    p.add_argument("--fps", type=float, default=None, help="playback rate (default: the file's)")
    p.add_argument("--frames", type=int, default=6, help="poses per row of a filmstrip")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    if args.max < 1:
        raise ValueError(f"--max: expected >= 1, got {args.max}")
    out = Path(args.out)
    if args.format and out.suffix.lower() != "." + args.format:
        out = out.with_name(out.name + "." + args.format)
    check_output_file(out, args.overwrite)
    if args.fps is not None:
        check_fps(args.fps, "--fps")
    if Path(args.file).suffix.lower() == ".npz" and declared_values(args.file) > MAX_RENDER_VALUES:
        raise ValueError(f"FILE {args.file}: declares more than {MAX_RENDER_VALUES:,} pose values; render a part of it")
    motions, skel, titles, fps = load_for_render(Path(args.file))
    motions, titles = motions[: args.max], titles[: args.max]
    longest = max((len(m) for m in motions), default=0)
    if longest > MAX_RENDER_FRAMES:
        raise ValueError(f"FILE {args.file}: a motion of {longest:,} frames is over the limit of {MAX_RENDER_FRAMES:,}")
    if out.suffix.lower() == ".png":
        render_filmstrip(motions, skel, out, titles=titles, frames=args.frames)
    else:
        render_animation(motions, skel, out, titles=titles, fps=args.fps or fps, cols=args.cols)
    print(f"wrote {out} ({len(motions)} motion(s))")
    return 0
