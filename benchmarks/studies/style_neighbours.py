"""Where stage 2 loses style: do generated latents land among training latents of the asked style?

For every latent, its nearest neighbour among the training windows' latents (Euclidean, in
the flow's normalised latent space) and that neighbour's style. Real test windows give the
reference: how well styles separate in the latent space and how far a new real window lies
from the training set. Generated latents are then compared with it: the share whose
nearest training latent has the asked style, their distance, and the style accuracy of
the samples and of their nearest training latents decoded (if the latter is as low as the
former, the sample sits in another style's region of the latent space: the drift, not
the decoder, lost the style).

    python benchmarks/studies/style_neighbours.py --run runs/quality-deep4
    python benchmarks/studies/style_neighbours.py --pretrained bandai-namco-2 --guidance 2

Uses the bandai-namco-2 style evaluator (the shipped one with ``--pretrained``, else the
cached one); ``--train-per-clip`` / ``--test-per-clip`` random windows of every clip.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Optional

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # benchmarks/: the shared helpers
from common import add_source_arguments, load_source, print_header, split_latents, styles_missing  # noqa: E402


def nearest(queries: torch.Tensor, keys: torch.Tensor, chunk: int = 1024) -> tuple[np.ndarray, np.ndarray]:
    """Index of and distance to the nearest row of ``keys`` for every row of ``queries``."""
    from flowkit.couplers.base import squared_distances

    idx, dist = [], []
    for s in range(0, len(queries), chunk):
        d2 = squared_distances(queries[s : s + chunk], keys)
        best = d2.min(1)
        idx.append(best.indices)
        dist.append(best.values.sqrt())
    return torch.cat(idx).numpy(), torch.cat(dist).numpy()


def main(argv: Optional[list[str]] = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_source_arguments(ap)
    ap.add_argument("--n", type=int, default=1000, help="generated samples (default 1000)")
    ap.add_argument("--steps", type=int, default=None, help="sampler steps (default: the run's)")
    ap.add_argument("--guidance", type=float, default=None, help="guidance scale (default: the run's)")
    ap.add_argument("--train-per-clip", type=int, default=4, help="random windows per training clip (default 4)")
    ap.add_argument("--test-per-clip", type=int, default=2, help="random windows per test clip (default 2)")
    a = ap.parse_args(argv)
    pipe, _, style_ev = load_source(a)
    if styles_missing(pipe, a):
        return 2
    rng = np.random.default_rng(a.seed)

    def style_acc(z: torch.Tensor, styles: np.ndarray) -> float:
        with torch.no_grad():
            return float((style_ev.logits(pipe.decode(z)).argmax(1).numpy() == styles).mean())

    z_train, _, s_train = split_latents(pipe, "train", a.train_per_clip, rng)
    z_test, _, s_test = split_latents(pipe, "test", a.test_per_clip, rng)
    sampler = None if a.steps is None else {"steps": a.steps}
    with torch.no_grad():
        z_gen, cond, _ = pipe.sample_latents(a.n, sampler=sampler, seed=a.seed, guidance=a.guidance)
    s_gen = pipe.split_condition(cond, a.n)[1]
    train_flat = z_train.flatten(1)
    print_header()
    print(
        f"source {a.run or a.pretrained}, {pipe.describe_sampler(sampler)}, guidance "
        f"{pipe.config['stage2'].get('guidance', 1.0) if a.guidance is None else a.guidance}; "
        f"{len(z_train)} training latents, {len(z_test)} test latents, {a.n} generated"
    )
    print(
        f"{'latents':28s} {'NN style agreement':>19s} {'NN distance (median)':>21s}"
        f" {'decoded style acc.':>19s} {'NN decoded style acc.':>22s}"
    )
    for name, z, s in (("real test windows", z_test, s_test), ("generated", z_gen, s_gen)):
        idx, dist = nearest(z.flatten(1), train_flat)
        agree = float((s_train[idx] == s).mean())
        nn_acc = style_acc(z_train[torch.from_numpy(idx)], s)
        print(
            f"{name:28s} {agree:19.3f} {float(np.median(dist)):21.2f} {style_acc(z, s):19.3f} {nn_acc:22.3f}",
            flush=True,
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
