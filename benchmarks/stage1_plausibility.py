"""How much a stage-1 VQ-VAE round trip keeps a body a body: jerk, skating, bone lengths, FID.

Real test windows of Bandai-Namco-2 (three random 60-frame windows per clip, seed 0: the
evaluation protocol's Reconstruction pool) go through each VQ-VAE given; every figure is
computed on the real windows (Real row) and on each model's reconstructions, per action,
then averaged over the actions. The first table's plausibility measures are plain numpy
here (their definitions are printed under it), written apart from
:mod:`flowkit_motion.eval.plausibility`, whose figures the second table gives as a
cross-check; FID and accuracy are the evaluation protocol's (``evaluate_samples``,
train-split reference, n windows, R repeats).

Usage:
    python benchmarks/stage1_plausibility.py RUN_DIR [RUN_DIR ...] [--n 1000] [--repeats 5]

Each RUN_DIR is a folder holding ``vqvae.pt`` (``train_vqvae(..., run_dir=...)``) or a
pipeline run (its ``stage1/``).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch

from flowkit_motion.data import MotionSamples, load_dataset
from flowkit_motion.eval.plausibility import floor_height, measure_plausibility, standing_actions
from flowkit_motion.eval.protocol import evaluate_samples
from flowkit_motion.vqvae.train import load_vqvae

FPS = 20.0


def jerk(x: np.ndarray) -> np.ndarray:
    """(N, T, J, 3) -> (N,): mean over joints and frames of |3rd finite difference| * fps^3."""
    return np.linalg.norm(np.diff(x, n=3, axis=1), axis=-1).mean(axis=(1, 2)) * FPS**3


def hips_horizontal_jerk(x: np.ndarray, root: int = 0) -> np.ndarray:
    """(N,): the same on the root joint's (x, z) alone."""
    return np.linalg.norm(np.diff(x[:, :, root, [0, 2]], n=3, axis=1), axis=-1).mean(axis=1) * FPS**3


def toe_skating(x: np.ndarray, toes: list[int]) -> np.ndarray:
    """(N,): share of frames with a toe within 5 cm of the motion's lowest toe height at this
    and the previous frame whose horizontal speed and its 5-frame average both exceed
    0.5 m/s (the GMD definition; a frame counts once whichever toes skate)."""
    h = x[:, :, toes, 1]
    low = h - h.min(axis=(1, 2), keepdims=True) < 0.05
    contact = low[:, 1:] & low[:, :-1]
    speed = np.linalg.norm(np.diff(x[:, :, toes][..., [0, 2]], axis=1), axis=-1) * FPS  # (N, T-1, F)
    kernel = np.ones(5) / 5.0
    avg = np.apply_along_axis(lambda s: np.convolve(s, kernel, mode="same"), 1, speed)
    return (contact & (speed > 0.5) & (avg > 0.5)).any(axis=2).mean(axis=1)


def contact_feet_moving(x: np.ndarray, toes: list[int]) -> np.ndarray:
    """(N,): share of toe-contact frames (as above) whose toe moves more than 2.5 mm (NaN: none)."""
    h = x[:, :, toes, 1]
    low = h - h.min(axis=(1, 2), keepdims=True) < 0.05
    contact = low[:, 1:] & low[:, :-1]
    step = np.linalg.norm(np.diff(x[:, :, toes], axis=1), axis=-1)
    n = contact.sum(axis=(1, 2))
    with np.errstate(invalid="ignore"):
        return np.where(n > 0, (contact & (step > 0.0025)).sum(axis=(1, 2)) / np.maximum(n, 1), np.nan)


def bone_std_mm(x: np.ndarray, parents: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(N,) mean over bones and (N,) worst bone of each bone length's std within a motion (mm)."""
    child = np.nonzero(parents >= 0)[0]
    lengths = np.linalg.norm(x[:, :, child] - x[:, :, parents[child]], axis=-1)  # (N, T, B)
    std = lengths.std(axis=1) * 1000.0
    return std.mean(axis=1), std.max(axis=1)


def per_action(values: np.ndarray, labels: np.ndarray, keep: np.ndarray | None = None) -> float:
    """Mean over actions of the per-action mean (NaN entries and actions outside ``keep`` skipped)."""
    means = []
    for y in np.unique(labels):
        if keep is not None and y not in keep:
            continue
        v = values[labels == y]
        v = v[np.isfinite(v)]
        if len(v):
            means.append(v.mean())
    return float(np.mean(means))


def measures(x: np.ndarray, labels: np.ndarray, skel, standing: np.ndarray) -> dict[str, float]:
    toes = [j for j, n in enumerate(skel.joint_names) if "toe" in n.lower()]
    parents = np.asarray(skel.parents)
    mean_std, worst_std = bone_std_mm(x, parents)
    return {
        "jerk": per_action(jerk(x), labels),
        "hips_jerk": per_action(hips_horizontal_jerk(x, skel.root), labels),
        "skating": per_action(toe_skating(x, toes), labels),
        "standing_feet_moving": per_action(contact_feet_moving(x, toes), labels, keep=standing),
        "bone_std_mm": per_action(mean_std, labels),
        "bone_std_worst_mm": per_action(worst_std, labels),
    }


@torch.no_grad()
def round_trip(model, x: np.ndarray, batch: int = 256) -> np.ndarray:
    out = [model.reconstruct(torch.from_numpy(x[i : i + batch])).numpy() for i in range(0, len(x), batch)]
    return np.concatenate(out)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="+", help="folders holding vqvae.pt (or pipeline runs)")
    ap.add_argument("--n", type=int, default=1000, help="windows per set for FID (default 1000)")
    ap.add_argument("--repeats", type=int, default=5, help="FID repeats (default 5)")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--json", help="write the table as JSON here")
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    test = load_dataset("bandai-namco-2", split="test")
    skel = test.skeleton
    rng = np.random.default_rng(0)
    parts = [test.windows(60, mode="random", rng=rng) for _ in range(3)]
    x = np.concatenate([p[0] for p in parts])
    labels = np.concatenate([p[1] for p in parts])
    standing = np.array([i for i, n in enumerate(test.label_names) if n.startswith(("wave", "raise"))])
    rows = {"Real": measures(x.astype(np.float64), labels, skel, standing)}
    sets = {"Real": x}
    for run in args.runs:
        path = Path(run)
        model = load_vqvae(path / "stage1" if (path / "stage1" / "vqvae.pt").is_file() else path).eval()
        xr = round_trip(model, x)
        row = measures(xr.astype(np.float64), labels, skel, standing)
        samples = MotionSamples(xr.astype(np.float32), labels, list(test.label_names), skel, FPS)
        ev = evaluate_samples(samples, "bandai-namco-2", n=args.n, repeats=args.repeats, name=path.name)
        row["fid"] = ev["rows"][path.name]["fid"]["mean"]
        row["accuracy"] = ev["rows"][path.name]["accuracy"]["mean"]
        rows["Real"].setdefault("fid", ev["rows"]["Real"]["fid"]["mean"])
        rows["Real"].setdefault("accuracy", ev["rows"]["Real"]["accuracy"]["mean"])
        rows[f"Reconstruction: {path.name} ({model.output})"] = row
        sets[f"Reconstruction: {path.name} ({model.output})"] = xr
    print_table(rows)
    print(
        f"\n{len(x)} test windows (3 per clip, seed 0), 60 frames at {FPS:g} fps; per-action means averaged "
        "over the actions; jerk = mean |3rd difference| * fps^3 (m/s^3); skating: GMD definition on the toes; "
        "standing_feet_moving: wave / raise actions, share of toe-contact frames moving > 2.5 mm; bone std within "
        f"a motion (mm); FID and accuracy: evaluate_samples, n={args.n}, R={args.repeats}.\n"
    )
    floor = floor_height(x, skel)
    still = standing_actions(test)
    plaus = {}
    for name, xs in sets.items():
        summary = measure_plausibility(xs, skel, FPS, labels, test.label_names, floor=floor, standing=still).summary()
        plaus[name] = {m: summary["all"][m]["mean"] for m in PLAUS_COLUMNS}
    print_table(plaus)
    print("\nflowkit_motion.eval.plausibility, summary over all actions (docs/metrics.md, Plausibility).")
    if args.json:
        Path(args.json).write_text(json.dumps({"numpy": rows, "plausibility": plaus}, indent=1))
    return 0


PLAUS_COLUMNS = ("jerk", "root_jerk", "skating", "contact_moving", "bone_std", "bone_std_max", "bone_deviation")


def print_table(rows: dict[str, dict[str, float]]) -> None:
    cols = list(next(iter(rows.values())))
    print("| set | " + " | ".join(cols) + " |")
    print("| --- |" + " --- |" * len(cols))
    for name, row in rows.items():
        print(f"| {name} | " + " | ".join(_fmt(row.get(c)) for c in cols) + " |")


def _fmt(v) -> str:
    return "n/a" if v is None or not np.isfinite(v) else f"{v:.4g}"


if __name__ == "__main__":
    raise SystemExit(main())
