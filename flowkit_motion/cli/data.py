"""``flowkit-motion data info PATH_OR_NAME``: what a dataset or sample file holds."""
from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Dict

import numpy as np


def register(subparsers) -> None:
    p = subparsers.add_parser("data", help="inspect motion datasets and sample files")
    sub = p.add_subparsers(dest="data_command", metavar="ACTION")
    info = sub.add_parser("info", help="clips, frames, fps, joints, per-class counts, split sizes")
    info.add_argument("target", metavar="PATH_OR_NAME",
                      help="dataset name (bandai-namco-2), a data folder / archive, or a sample .npz")
    info.add_argument("--dataset", default=None, help="dataset loader for a PATH (default: guessed)")
    info.add_argument("--on-error", choices=["raise", "skip"], default="raise", help="bad files: fail or skip (listed)")
    info.add_argument("--json", action="store_true", help="print JSON instead of text")
    info.set_defaults(func=run_info)
    p.set_defaults(func=lambda args: (p.print_help(), 2)[1])


def _guess(path: Path) -> str:
    if path.is_dir():
        if (path / "new_joints").is_dir() or (path / "new_joint_vecs").is_dir():
            return "humanml3d"
        if any(path.glob("P*G*R*F*T*A*.npy")):
            return "humanact12"
        return "bandai-namco-2"
    if path.suffix == ".pkl":
        return "humanact12"
    return "bandai-namco-2"


def collect_info(target: str, dataset=None, on_error: str = "raise") -> Dict:
    """The facts printed by ``data info`` as a dict."""
    from flowkit_motion.data import dataset_names, load_dataset, load_samples

    path = Path(target)
    if path.suffix == ".npz" and path.is_file():
        s = load_samples(path)
        counts = {}
        for y in s.labels.tolist():
            k = s.label_names[y] if 0 <= y < len(s.label_names) else "(none)"
            counts[k] = counts.get(k, 0) + 1
        return dict(kind="samples", path=str(path), clips=len(s), frames=int(s.positions.shape[0] * s.positions.shape[1]),
                    frames_per_clip=int(s.positions.shape[1]), fps=s.fps, joints=s.skeleton.num_joints,
                    skeleton=s.skeleton.name, class_counts=counts)
    if target in dataset_names() or not path.exists():
        name, root = target, None
        if name not in dataset_names():
            raise ValueError(f"{target}: neither an existing path nor a dataset name ({', '.join(dataset_names())})")
    else:
        name, root = dataset or _guess(path), path
    clips = load_dataset(name, split="all", root=root, on_error=on_error)
    lens = clips.lengths
    out = dict(kind="dataset", dataset=name, source=clips.source, clips=len(clips), frames=int(lens.sum()),
               fps=clips.fps, frames_min=int(lens.min()) if len(lens) else 0,
               frames_median=float(np.median(lens)) if len(lens) else 0.0,
               frames_max=int(lens.max()) if len(lens) else 0, joints=clips.skeleton.num_joints,
               skeleton=clips.skeleton.name, class_counts=clips.class_counts(),
               skipped=[{"file": f, "reason": r} for f, r in clips.skipped])
    if clips.source_frames is not None:
        out.update(source_frames=int(np.sum(clips.source_frames)), source_fps=clips.source_fps)
    if clips.style_names:
        c = np.bincount(clips.styles[clips.styles >= 0], minlength=len(clips.style_names))
        out["style_counts"] = {n: int(k) for n, k in zip(clips.style_names, c)}
    splits = {}
    for sp in ("train", "test"):
        try:
            splits[sp] = len(load_dataset(name, split=sp, root=root, on_error=on_error))
        except (ValueError, FileNotFoundError):
            pass
    out["splits"] = splits
    return out


def run_info(args: argparse.Namespace) -> int:
    import warnings

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        info = collect_info(args.target, args.dataset, args.on_error)
    if args.json:
        print(json.dumps(info, indent=1))
        return 0
    if info["kind"] == "samples":
        print(f"sample file {info['path']}: {info['clips']} clips x {info['frames_per_clip']} frames, "
              f"{info['fps']:g} fps, {info['joints']} joints ({info['skeleton']})")
    else:
        print(f"dataset {info['dataset']} ({info['source']})")
        print(f"  clips: {info['clips']}   frames: {info['frames']} at {info['fps']:g} fps "
              f"(min {info['frames_min']}, median {info['frames_median']:g}, max {info['frames_max']})")
        if "source_frames" in info:
            print(f"  source frames: {info['source_frames']} at {info['source_fps']:g} fps")
        print(f"  joints: {info['joints']} ({info['skeleton']})")
        if info["splits"]:
            print("  splits: " + ", ".join(f"{k} {v}" for k, v in info["splits"].items()))
    print("  per class:")
    for k, v in info["class_counts"].items():
        print(f"    {k:24s} {v}")
    if info.get("style_counts"):
        print("  per style: " + ", ".join(f"{k} {v}" for k, v in info["style_counts"].items()))
    for s in info.get("skipped", []):
        print(f"  skipped {s['file']}: {s['reason']}")
    return 0
