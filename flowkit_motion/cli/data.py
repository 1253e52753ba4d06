"""``flowkit-motion data info PATH_OR_NAME``: what a dataset or sample file holds;
``flowkit-motion data split NAME --root PATH --out FILE``: write a stratified split file."""

from __future__ import annotations

import argparse
import json
import warnings
from pathlib import Path
from typing import Dict, Optional

import numpy as np

from flowkit.fileio import atomic_write_json
from flowkit.outputs import add_overwrite_argument, check_output_file
from flowkit_motion.data import dataset_names, load_dataset, load_samples
from flowkit_motion.data.bandai import RELEASES
from flowkit_motion.data.bvh.parse import brief_list
from flowkit_motion.data.folder import label_source
from flowkit_motion.data.split import split_report


def _add_source_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--dataset", default=None, help="dataset loader for a PATH (default: guessed)")
    add_loader_arguments(p)


def add_loader_arguments(p: argparse.ArgumentParser) -> None:
    """The dataset loader options of a command (``--on-error``, ``--strict``, and the
    bvh-folder ones); each defaults to None, i.e. the loader's (or a run's) own setting."""
    p.add_argument(
        "--on-error", choices=["raise", "skip"], default=None, help="bad files: fail (default) or skip (listed)"
    )
    p.add_argument(
        "--strict",
        action="store_true",
        default=None,
        help="refuse BVH files whose Frames: header disagrees with their data lines (default: read and warn)",
    )
    p.add_argument(
        "--label-pattern",
        default=None,
        metavar="REGEX",
        help="bvh-folder: labels from file names, named groups (?P<label>...) and (?P<style>...)",
    )
    p.add_argument("--scale", type=float, default=None, help="bvh-folder: length factor (default 0.01: cm -> m)")
    p.add_argument("--up", choices=["y", "z"], default=None, help="bvh-folder: the files' up axis (default y)")
    p.add_argument("--fps", type=float, default=None, help="bvh-folder: resample to this rate (default 20)")


def register(subparsers) -> None:
    p = subparsers.add_parser("data", help="inspect motion datasets and sample files, write split files")
    sub = p.add_subparsers(dest="data_command", metavar="ACTION")
    info = sub.add_parser("info", help="clips, frames, fps, joints, per-class counts, split sizes")
    info.add_argument(
        "target",
        metavar="PATH_OR_NAME",
        help="dataset name (bandai-namco-2, bandai-namco-1), a data folder / archive, "
        "a folder of .bvh files, or a sample .npz",
    )
    _add_source_options(info)
    info.add_argument("--json", action="store_true", help="print JSON instead of text")
    info.set_defaults(func=run_info)
    split = sub.add_parser("split", help="write a deterministic split file stratified by action")
    split.add_argument("target", metavar="PATH_OR_NAME", help="as for 'data info'")
    split.add_argument("--root", default=None, help="data location when PATH_OR_NAME is a dataset name")
    _add_source_options(split)
    split.add_argument("--test-fraction", type=float, default=0.2, help="share of each action held out (default 0.2)")
    split.add_argument("--seed", type=int, default=0, help="shuffle seed (default 0)")
    split.add_argument("--out", required=True, help="split JSON to write")
    add_overwrite_argument(split, "an existing --out file")
    split.set_defaults(func=run_split)
    p.set_defaults(func=lambda args: (p.print_help(), 2)[1])


def _guess(path: Path) -> str:
    if path.is_dir():
        if (path / "new_joints").is_dir() or (path / "new_joint_vecs").is_dir():
            return "humanml3d"
        if any(path.glob("P*G*R*F*T*A*.npy")):
            return "humanact12"
        for cand in (path, *sorted(d for d in path.iterdir() if d.is_dir())):
            if (cand / "data").is_dir() and (cand / "cfg").is_dir():
                return "bandai-namco-1" if any((cand / "data").glob("dataset-1_*.bvh")) else "bandai-namco-2"
        if any(path.glob("*Motiondataset-1*.tar*")):
            return "bandai-namco-1"
        if any(path.glob("*.tar.xz")) or any(path.glob("*.tar.gz")):
            return "bandai-namco-2"
        return "bvh-folder"
    if path.suffix == ".pkl":
        return "humanact12"
    return "bandai-namco-1" if "Motiondataset-1" in path.name else "bandai-namco-2"


def loader_options(name: Optional[str], args: argparse.Namespace) -> Dict:
    """The loader options given on the command line (:func:`add_loader_arguments`) that
    apply to dataset ``name`` (None: not known yet, nothing is checked).

    Raises:
        ValueError: a bvh-folder option given for another dataset (names the flag).
    """
    opts: Dict = {}
    if getattr(args, "on_error", None) is not None:
        opts["on_error"] = args.on_error
    if getattr(args, "strict", None) and (name is None or name.startswith("bandai-namco") or name == "bvh-folder"):
        opts["strict"] = True
    folder_only = {"label_pattern": "--label-pattern", "scale": "--scale", "up": "--up", "fps": "--fps"}
    for key, flag in folder_only.items():
        v = getattr(args, key, None)
        if v is None:
            continue
        if name is not None and name != "bvh-folder":
            raise ValueError(f"{flag}: applies to dataset 'bvh-folder' only, not {name!r}")
        opts[key] = v
    return opts


def _resolve(target: str, dataset, root=None):
    """(dataset name, root) for a PATH_OR_NAME."""
    path = Path(target)
    if target in dataset_names() and not (dataset is None and path.exists() and root is None):
        return target, root
    if not path.exists():
        raise ValueError(f"{target}: neither an existing path nor a dataset name ({', '.join(dataset_names())})")
    return dataset or _guess(path), path


def collect_info(target: str, dataset=None, on_error: str = "raise", **options) -> Dict:
    """The facts printed by ``data info`` as a dict.

    Args:
        target: dataset name, data path or sample .npz; dataset: loader name for a path
            (guessed when None); on_error, options: loader options (``strict``,
            ``label_pattern``, ``scale``, ``up``, ``fps``).
    Returns:
        dict (kind, clips, frames, fps, joints, class counts, splits, ...).

    Example:
        >>> collect_info("../shared/data/bandai-namco-1-sample")["clips"]  # doctest: +SKIP
        22
    """
    path = Path(target)
    if path.suffix == ".npz" and path.is_file():
        s = load_samples(path)
        counts = {}
        for y in s.labels.tolist():
            k = s.label_names[y] if 0 <= y < len(s.label_names) else "(none)"
            counts[k] = counts.get(k, 0) + 1
        return dict(
            kind="samples",
            path=str(path),
            clips=len(s),
            frames=int(s.positions.shape[0] * s.positions.shape[1]),
            frames_per_clip=int(s.positions.shape[1]),
            fps=s.fps,
            joints=s.skeleton.num_joints,
            skeleton=s.skeleton.name,
            class_counts=counts,
        )
    name, root = _resolve(target, dataset)
    options = dict(options, on_error=on_error)
    clips = load_dataset(name, split="all", root=root, **options)
    lens = clips.lengths
    out = dict(
        kind="dataset",
        dataset=name,
        source=clips.source,
        clips=len(clips),
        frames=int(lens.sum()),
        fps=clips.fps,
        frames_min=int(lens.min()) if len(lens) else 0,
        frames_median=float(np.median(lens)) if len(lens) else 0.0,
        frames_max=int(lens.max()) if len(lens) else 0,
        joints=clips.skeleton.num_joints,
        skeleton=clips.skeleton.name,
        class_counts=clips.class_counts(),
        skipped=[{"file": f, "reason": r} for f, r in clips.skipped],
    )
    if clips.source_frames is not None:
        out.update(source_frames=int(np.sum(clips.source_frames)), source_fps=clips.source_fps)
    if clips.style_names:
        c = np.bincount(clips.styles[clips.styles >= 0], minlength=len(clips.style_names))
        out["style_counts"] = {n: int(k) for n, k in zip(clips.style_names, c)}
    splits = {}
    for sp in ("train", "test"):
        try:
            splits[sp] = len(load_dataset(name, split=sp, root=root, **options))
        except (ValueError, FileNotFoundError):
            pass
    out["splits"] = splits
    if name == "bvh-folder":
        out["labels_from"] = label_source(root, options.get("label_pattern"))
        out["joint_names"] = list(clips.skeleton.joint_names)
    counts = out["class_counts"]
    out["too_rare_to_split"] = [k for k, v in counts.items() if v == 1]
    return out


def run_info(args: argparse.Namespace) -> int:
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        path = Path(args.target)
        is_samples = path.suffix == ".npz" and path.is_file()
        opts = {} if is_samples else loader_options(_resolve(args.target, args.dataset)[0], args)
        opts.pop("on_error", None)
        info = collect_info(args.target, args.dataset, args.on_error or "raise", **opts)
    if args.json:
        print(json.dumps(info, indent=1))
        return 0
    if info["kind"] == "samples":
        print(
            f"sample file {info['path']}: {info['clips']} clips x {info['frames_per_clip']} frames, "
            f"{info['fps']:g} fps, {info['joints']} joints ({info['skeleton']})"
        )
    else:
        print(f"dataset {info['dataset']} ({info['source']})")
        print(
            f"  clips: {info['clips']}   frames: {info['frames']} at {info['fps']:g} fps "
            f"(min {info['frames_min']}, median {info['frames_median']:g}, max {info['frames_max']})"
        )
        if "source_frames" in info:
            print(f"  source frames: {info['source_frames']} at {info['source_fps']:g} fps")
        print(f"  joints: {info['joints']} ({info['skeleton']})")
        if "joint_names" in info:
            print(f"    {brief_list(info['joint_names'], 'joints', limit=12)}")
            print(f"  labels from: {info['labels_from']}")
        if info["splits"]:
            print("  splits: " + ", ".join(f"{k} {v}" for k, v in info["splits"].items()))
    print("  per class:" if info["class_counts"] else "  per class: (unlabelled: unconditional training only)")
    for k, v in info["class_counts"].items():
        print(f"    {k:24s} {v}")
    if info.get("style_counts"):
        print("  per style: " + ", ".join(f"{k} {v}" for k, v in info["style_counts"].items()))
    if info.get("too_rare_to_split"):
        print("  too rare to split (1 clip, train only): " + ", ".join(info["too_rare_to_split"]))
    for s in info.get("skipped", []):
        print(f"  skipped {s['file']}: {s['reason']}")
    seen = set()
    for w in caught:  # the loads of all / train / test repeat them; skipped files are listed above
        msg = str(w.message)
        if msg not in seen and not msg.startswith(f"{info.get('dataset')}: skipped "):
            seen.add(msg)
            print(f"  warning: {msg}")
    return 0


def run_split(args: argparse.Namespace) -> int:
    """Write the split file of a dataset (the committed ones come from this command)."""
    name, root = _resolve(args.target, args.dataset, args.root)
    if args.root is not None and root is None:
        root = Path(args.root)
    if not 0 < args.test_fraction < 1:
        raise ValueError(f"--test-fraction: expected a number in (0, 1), got {args.test_fraction}")
    check_output_file(args.out, args.overwrite)
    clips = load_dataset(name, split="all", root=root, **loader_options(name, args))
    by_style = name in RELEASES and RELEASES[name].split_by_style
    rep = split_report(
        clips.names,
        np.maximum(clips.labels, 0),
        clips.label_names or ["(none)"],
        clips.styles if by_style else None,
        args.test_fraction,
        args.seed,
    )
    cell = "(action, style) cell" if by_style else "action"
    doc = dict(
        dataset=name,
        source=Path(clips.source).name,
        method=f"per {cell}: sorted names, numpy default_rng({args.seed}) permutation, first "
        f"round({args.test_fraction:g} n) (>= 1 when n >= 2) to test",
        command=f"flowkit-motion data split {name} --root <data> --out <file>",
        seed=args.seed,
        test_fraction=args.test_fraction,
        num_train=len(rep["train"]),
        num_test=len(rep["test"]),
        too_rare=rep["too_rare"],
        train=rep["train"],
        test=rep["test"],
    )
    atomic_write_json(args.out, doc)
    print(
        f"split of {name} ({len(clips)} clips) written to {args.out}: train {len(rep['train'])}, "
        f"test {len(rep['test'])}"
    )
    if rep["too_rare"]:
        print(f"  too rare to split (train only): {', '.join(rep['too_rare'])}")
    return 0
