"""``flowkit-motion export-bvh FILE --out DIR``: one BVH per sample of a sample file."""
from __future__ import annotations

import argparse
import re
from pathlib import Path


def register(subparsers) -> None:
    p = subparsers.add_parser("export-bvh", help="write each sample of a sample .npz as a BVH file")
    p.add_argument("file", metavar="FILE", help="sample .npz (see docs/motion-data.md)")
    p.add_argument("--out", required=True, help="output folder (created)")
    p.add_argument("--order", default="ZXY", help="rotation channel order (default ZXY)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from flowkit_motion.data import load_samples, write_bvh

    s = load_samples(Path(args.file))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    for i in range(len(s)):
        label = re.sub(r"[^A-Za-z0-9_.-]+", "-", s.label_name(i)) or "none"
        write_bvh(out / f"sample_{i:04d}_{label}.bvh", s.positions[i], s.skeleton, fps=s.fps, order=args.order)
    print(f"wrote {len(s)} BVH file(s) to {out}")
    return 0
