"""Where a VQ-VAE loses the style of a motion: action and style accuracy of real test windows
after the VQ-VAE round trip and after controlled changes of the same windows.

The rows separate the suspects: the quantiser (decode(encode(x)) without quantising),
the root path versus the pose (each swapped back to the real one), the size of the error
(the round trip's own error vectors added to OTHER windows, and isotropic noise) and
temporal smoothing (a moving average, what an autoencoder's upsampling tends to do).

    python benchmarks/studies/style_ceiling.py --run runs/quality            # a run folder
    python benchmarks/studies/style_ceiling.py --pretrained bandai-namco-2   # the shipped model

Uses the bandai-namco-2 action and style evaluators (the shipped ones with
``--pretrained``, else the cached ones), ``--per-clip`` random windows of every test clip.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Callable, Optional

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # benchmarks/: the shared helpers
from common import add_source_arguments, load_source, print_header  # noqa: E402


def batched(fn: Callable[[torch.Tensor], torch.Tensor], x: np.ndarray, batch: int = 512) -> np.ndarray:
    with torch.no_grad():
        return np.concatenate([fn(torch.from_numpy(x[i : i + batch])).numpy() for i in range(0, len(x), batch)])


def moving_average(x: np.ndarray, frames: int) -> np.ndarray:
    from scipy.ndimage import uniform_filter1d

    return uniform_filter1d(x, frames, axis=1, mode="nearest")


def variants(x: np.ndarray, vqvae: torch.nn.Module, root: int, seed: int) -> dict[str, np.ndarray]:
    """Real windows ``x`` (N, T, J, 3) and the changed copies, by row name."""
    recon = batched(vqvae.reconstruct, x)
    rng = np.random.default_rng(seed)
    path = slice(root, root + 1)
    return {
        "Real": x,
        "VQ-VAE round trip": recon,
        "decode(encode(x)), not quantised": batched(lambda t: vqvae.decode(vqvae.encode(t)), x),
        "real pose on the round trip's root path": x - x[:, :, path] + recon[:, :, path],
        "round trip's pose on the real root path": recon - recon[:, :, path] + x[:, :, path],
        "real + round-trip errors of other windows": x + (recon - x)[rng.permutation(len(x))],
        "real + N(0, 15 mm) per coordinate": x + rng.normal(0.0, 0.015, x.shape).astype(np.float32),
        "real, 5-frame moving average": moving_average(x, 5),
    }


def main(argv: Optional[list[str]] = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_source_arguments(ap)
    ap.add_argument("--per-clip", type=int, default=3, help="random windows per test clip (default 3)")
    a = ap.parse_args(argv)
    from flowkit_motion.data import load_dataset

    pipe, action_ev, style_ev = load_source(a)
    test = load_dataset("bandai-namco-2", split="test")
    rng = np.random.default_rng(a.seed)
    windows = [test.windows(60, mode="random", rng=rng) for _ in range(a.per_clip)]
    x = np.concatenate([w[0] for w in windows])
    actions = np.concatenate([w[1] for w in windows])
    styles = np.tile(test.styles, a.per_clip)
    vqvae = pipe.vqvae.eval()
    print_header()
    print(f"{len(x)} test windows ({a.per_clip} per clip), source {a.run or a.pretrained}")
    print(f"{'windows':44s} {'MPJPE mm':>9s} {'action acc.':>12s} {'style acc.':>11s}")
    for name, v in variants(x, vqvae, test.skeleton.root, a.seed).items():
        err = float(np.linalg.norm(v - x, axis=-1).mean() * 1000)
        with torch.no_grad():
            acc = float((action_ev.logits(v).argmax(1).numpy() == actions).mean())
            sacc = float((style_ev.logits(v).argmax(1).numpy() == styles).mean())
        print(f"{name:44s} {err:9.1f} {acc:12.3f} {sacc:11.3f}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
