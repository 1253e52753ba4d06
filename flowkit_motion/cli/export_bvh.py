"""``flowkit-motion export-bvh FILE --out DIR``: one BVH per sample of a sample file."""

from __future__ import annotations

import argparse
from pathlib import Path

from flowkit.outputs import add_overwrite_argument, check_output_folder
from flowkit_motion.data import load_samples
from flowkit_motion.method.bvh_files import is_bvh_file, write_bvh_files


def register(subparsers) -> None:
    p = subparsers.add_parser("export-bvh", help="write each sample of a sample .npz as a BVH file")
    p.add_argument("file", metavar="FILE", help="sample .npz (see docs/motion-data.md)")
    p.add_argument("--out", required=True, help="output folder (created)")
    add_overwrite_argument(p, "the BVH files of a non-empty --out folder")
    p.add_argument("--order", default="ZXY", help="rotation channel order (default ZXY)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    check_output_folder(args.out, args.overwrite, is_bvh_file, "--out", "BVH files")
    s = load_samples(Path(args.file))
    write_bvh_files(
        s,
        Path(args.out),
        prefix="sample_",
        order=args.order,
        unlabelled="none",
        overwrite=args.overwrite,
        option="--out",
    )
    print(f"wrote {len(s)} BVH file(s) to {args.out}")
    return 0
