"""``flowkit-motion view INPUT... --out page.html``: one self-contained HTML page of 3D skeletons.

INPUT is a sample file (.npz), one or more .bvh files, a dataset split
(``bandai-namco-2:test``) or a trained run folder (sampled, with its training curves).

Example::

    flowkit-motion view samples.npz --compare bandai-namco-2:test --n 16 --out page.html
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any, Dict, List, Optional, Tuple

import numpy as np

from flowkit.outputs import add_overwrite_argument, check_output_file
from flowkit_motion.cli.evaluate import parse_feet
from flowkit_motion.cli.sample import as_option_error, parse_label
from flowkit_motion.data import load_dataset, load_samples
from flowkit_motion.data.clips import resample_linear
from flowkit_motion.data.samples import declared_values
from flowkit_motion.method.pipeline import load
from flowkit_motion.render.files import load_for_render
from flowkit_motion.render.plots import plot_images
from flowkit_motion.render.viewer import Group, write_page

# the most pose values (motions x frames x joints x 3) one page holds: about 27 MB of HTML
# (60,000 motions made a 612 MB page at 3 GB of memory); --n picks fewer
MAX_PAGE_VALUES = 10_000_000


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "view",
        help="write a self-contained HTML page of animated 3D skeletons",
        description="Write one HTML file (no network access needed) with an orbitable 3D view of each motion.",
    )
    p.add_argument(
        "inputs",
        nargs="+",
        metavar="INPUT",
        help="sample .npz, .bvh file(s), a dataset split such as bandai-namco-2:test, or a run folder",
    )
    p.add_argument("--out", required=True, help="output .html")
    add_overwrite_argument(p, "an existing --out page")
    p.add_argument(
        "--compare",
        default=None,
        metavar="INPUT",
        help="real motions shown beside INPUT (a sample .npz, .bvh or dataset split)",
    )
    p.add_argument(
        "--n", type=int, default=None, help="motions per group (default: all of a file, 16 of a dataset split or run)"
    )
    p.add_argument("--label", default=None, help="only this action (name or index)")
    p.add_argument("--seed", type=int, default=0, help="which dataset clips / which samples of a run")
    p.add_argument("--title", default=None, help="page title")
    p.add_argument(
        "--feet",
        default=None,
        metavar="JOINT,JOINT",
        help="joints that touch the floor, for the foot-skating figures under each motion (default: the toe / "
        "foot / ankle joints by name, else the rest pose's lowest end joints)",
    )
    p.add_argument(
        "--stats",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="print each motion's and each group's skating, jerk and bone-length figures (default: on)",
    )
    p.set_defaults(func=run)


def _label_filter(names: List[str], labels: np.ndarray, label: Optional[str], where: str) -> np.ndarray:
    if label is None:
        return np.arange(len(labels))

    want = parse_label(label)
    if isinstance(want, int):
        if not 0 <= want < len(names):
            raise ValueError(f"--label: index {want} is out of range for {where} ({len(names)} actions)")
    elif want not in names:
        raise ValueError(f"--label: unknown action {want!r} in {where}; valid: {', '.join(names)}")
    else:
        want = names.index(want)
    return np.flatnonzero(labels == want)


def _spread(index: np.ndarray, n: Optional[int], default: Optional[int], seed: int) -> np.ndarray:
    n = n if n is not None else default
    if n is None or n >= len(index):
        return index
    return np.sort(np.random.default_rng(seed).choice(index, size=n, replace=False))


def load_group(
    spec: List[str], args: argparse.Namespace
) -> Tuple[List[np.ndarray], List[Dict[str, Any]], Any, float, list]:
    """(motions, captions, skeleton, fps, plots) of one INPUT (or of several .bvh files)."""
    first = spec[0]
    path = Path(first)
    if len(spec) > 1 or path.suffix.lower() == ".bvh":
        return _bvh_group(spec)
    if path.is_dir():
        return _run_group(path, args)
    if path.suffix.lower() == ".npz" or path.exists():
        return _npz_group(path, args)
    if ":" in first:
        return _dataset_group(first, args)
    raise FileNotFoundError(f"INPUT {first}: no such file, folder or dataset split (e.g. bandai-namco-2:test)")


def _bvh_group(files: List[str]):
    motions, captions, skel, fps = [], [], None, None
    for i, f in enumerate(files):
        p = Path(f)
        if p.suffix.lower() != ".bvh":
            raise ValueError(f"INPUT {f}: several inputs must all be .bvh files")
        if not p.is_file():
            raise FileNotFoundError(f"INPUT {f}: no such file")
        ms, s, titles, r = load_for_render(p)
        if skel is not None and (s.joint_names != skel.joint_names or r != fps):
            raise ValueError(f"INPUT {f}: skeleton or frame rate differs from {files[0]}")
        skel, fps = s, r
        motions += ms
        captions.append({"index": i, "label": titles[0]})
    return motions, captions, skel, fps, []


def _npz_group(path: Path, args):
    if declared_values(path) > 10 * MAX_PAGE_VALUES:  # not even loaded: --n could not make it fit cheaply
        raise ValueError(
            f"INPUT {path}: declares {declared_values(path):,} pose values, over 10 x the page limit of "
            f"{MAX_PAGE_VALUES:,}; view a part of it (save fewer motions)"
        )
    s = load_samples(path)
    index = _spread(_label_filter(s.label_names, s.labels, args.label, str(path)), args.n, None, args.seed)
    extra = _extra_fields(path)
    captions = []
    for i in index:
        c: Dict[str, Any] = {"index": int(i), "label": s.label_name(int(i))}
        if "styles" in extra and "style_names" in extra and 0 <= int(extra["styles"][i]) < len(extra["style_names"]):
            c["style"] = str(extra["style_names"][int(extra["styles"][i])])
        if "sampler" in extra:
            c["sampler"] = str(extra["sampler"])
        captions.append(c)
    return [s.positions[i] for i in index], captions, s.skeleton, s.fps, []


def _extra_fields(path: Path) -> Dict[str, Any]:
    # optional fields some writers add (styles, sampler); the format's own fields are validated by load_samples
    with np.load(path, allow_pickle=False) as z:
        return {k: z[k] for k in ("styles", "style_names", "sampler") if k in z.files}


def _dataset_group(spec: str, args):
    name, _, split = spec.partition(":")
    clips = load_dataset(name, split=split or "all")
    index = _spread(_label_filter(clips.label_names, clips.labels, args.label, spec), args.n, 16, args.seed)
    captions = []
    for i in index:
        c = {"index": int(i), "label": clips.label_names[int(clips.labels[i])]}
        st = int(clips.styles[i])
        if 0 <= st < len(clips.style_names):
            c["style"] = clips.style_names[st]
        captions.append(c)
    return [clips.positions[i] for i in index], captions, clips.skeleton, clips.fps, []


def _run_group(path: Path, args):

    pipe = load(path, device="cpu")
    n = args.n or 16
    if n < 1:
        raise ValueError(f"--n must be >= 1, got {n}")
    s = pipe.sample(n, label=parse_label(args.label), seed=args.seed)
    sampler = pipe.describe_sampler()
    style_name = getattr(s, "style_name", None)  # pipelines trained with styles name each motion's
    captions = [
        {
            "index": i,
            "label": s.label_name(i),
            "sampler": sampler,
            **({"style": style_name(i)} if callable(style_name) else {}),
        }
        for i in range(n)
    ]
    return list(s.positions), captions, s.skeleton, s.fps, plot_images(path)


def run(args: argparse.Namespace) -> int:
    if args.n is not None and args.n < 1:
        raise ValueError(f"--n must be >= 1, got {args.n}")
    out = Path(args.out)
    if out.suffix.lower() not in (".html", ".htm"):
        raise ValueError(f"--out: expected an .html path, got {out}")
    check_output_file(out, args.overwrite)
    motions, captions, skel, fps, plots = load_group(args.inputs, args)
    if not motions:
        raise ValueError(f"INPUT {args.inputs[0]}: no motions (after --label)")
    groups = [Group("generated" if args.compare else "", motions, captions)]
    if args.compare:
        real, rcap, rskel, rfps, _ = load_group([args.compare], args)
        if rskel.joint_names != skel.joint_names:
            raise ValueError(f"--compare {args.compare}: skeleton {rskel.name!r} differs from {skel.name!r}")
        if rfps != fps:  # one clock for the whole page: the real clips are resampled to the input's rate
            real = [resample_linear(m, rfps, fps) for m in real]
        groups = [
            Group(f"generated: {Path(args.inputs[0]).name}", motions, captions),
            Group(f"real: {args.compare}", real, rcap),
        ]
    values = sum(int(np.asarray(m).size) for g in groups for m in g.motions)
    if values > MAX_PAGE_VALUES:
        raise ValueError(
            f"INPUT: {values:,} pose values are over the page limit of {MAX_PAGE_VALUES:,}; pick fewer motions with --n"
        )
    title = args.title or " + ".join([Path(args.inputs[0]).name] + ([args.compare] if args.compare else []))
    try:
        write_page(out, groups, skel, fps, title=title, plots=plots, stats=args.stats, feet=parse_feet(args.feet))
    except ValueError as exc:
        raise as_option_error(exc) from None
    total = sum(len(g.motions) for g in groups)
    print(f"wrote {out} ({total} motion(s), {out.stat().st_size / 1e6:.2f} MB)")
    return 0
