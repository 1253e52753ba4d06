"""Do later windows of a long take keep their action better when they hold fewer overlap frames?

Usage:
    python benchmarks/studies/long_overlap.py --per-action 2 --seed 10 --overlaps 30,20,12 --out overlap.json

For each overlap: ``--per-action`` 30-s takes of every action of the shipped model (seeds
``--seed`` + action index), cut into 3-s windows; reported: FID of the cut windows against
the real test windows, their action accuracy (all, and the first cut of each take), the
window-seam jerk / skating ratios of the walking actions' takes
(:func:`flowkit_motion.eval.takes.seam_ratios` at each window's first new frame) and the
wall time (docs/long-takes.md).
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
import torch

from flowkit.metrics.fid import fid
from flowkit_motion.data import load_dataset
from flowkit_motion.eval import takes
from flowkit_motion.eval.protocol import real_pool
from flowkit_motion.eval.shipped import pretrained_evaluators
from flowkit_motion.method.long import generate
from flowkit_motion.method.packed import load_pretrained


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--per-action", type=int, default=2)
    p.add_argument("--seed", type=int, default=10)
    p.add_argument("--overlaps", default="30,20,12")
    p.add_argument("--out", default=None, help="JSON of the figures (default: print only)")
    p.add_argument("--threads", type=int, default=1)
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    pipe = load_pretrained("bandai-namco-2", device="cpu")
    evaluator, _ = pretrained_evaluators("bandai-namco-2")
    real_f, _, _ = real_pool(evaluator, load_dataset("bandai-namco-2", split="test"), "test")
    W = pipe.window
    out = {}
    for overlap in (int(o) for o in args.overlaps.split(",")):
        t0 = time.perf_counter()
        cuts, ys, jerk, skating = [], [], [], []
        for a, name in enumerate(pipe.label_names):
            t = generate(pipe, seconds=30, label=name, n=args.per_action, seed=args.seed + a, overlap=overlap)
            x = t.samples.positions
            c = takes.cut_windows(x, W)
            cuts.append(c)
            ys += [a] * len(c)
            if name.startswith("walk"):
                r = takes.seam_ratios(x, [w + W for w in t.windows[:-1]], pipe.skeleton, pipe.fps)
                jerk.append(r["jerk"])
                skating.append(r["skating"])
        cut, y = np.concatenate(cuts), np.asarray(ys)
        per_take = len(cut) // (len(pipe.label_names) * args.per_action)
        hit = evaluator.logits(cut).argmax(1).numpy() == y
        res = {
            "fid": round(fid(evaluator.features(cut), real_f), 3),
            "acc": round(float(hit.mean()), 3),
            "acc_first_cut": round(float(hit[::per_take].mean()), 3),
            "walk_seam_jerk": round(float(np.mean(jerk)), 3),
            "walk_seam_skating": round(float(np.mean(skating)), 3),
            "windows": len(cut),
            "wall_s": round(time.perf_counter() - t0, 1),
        }
        out[str(overlap)] = res
        print(f"overlap {overlap}: {res}", flush=True)
    if args.out:
        with open(args.out, "w") as fh:
            json.dump(out, fh, indent=1)


if __name__ == "__main__":
    main()
