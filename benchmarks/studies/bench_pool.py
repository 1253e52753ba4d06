"""Pools of k batches (``TrainConfig.pool_steps``): how close the pairs come to the population OT map, and the cost.

Usage:
    OPENBLAS_NUM_THREADS=1 python benchmarks/studies/bench_pool.py --dims 2,16 --batch 256 --ks 1,2,4,8,16

Data with a closed-form population map: noise z1 ~ N(0, I_D) and data z0 ~ N(2, diag(s^2))
with s spread over [0.5, 2]; the squared-Euclidean OT map from noise to data is
T(x) = 2 + s * x. ``--batches`` batches of ``--batch`` rows each are paired by exact_ot in
pools of k batches (one solve per pool). Reported per (D, k): the mean squared distance of
each data row from T(its noise row) (0 for the population plan; independent pairs give
E|z0 - T(z1)|^2 = 2 sum s^2), the mean pair cost, and the median process-CPU ms of one
pool's solve and per training step (a pool's solve divided by k).
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import torch

from flowkit.couplers.exact import ExactOT

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # benchmarks/: the shared helpers
from common import parse_ints, print_header  # noqa: E402


def measure(d: int, b: int, ks: list[int], batches: int, seed: int) -> list[dict]:
    g = torch.Generator().manual_seed(seed)
    s = torch.linspace(0.5, 2.0, d)
    z1 = torch.randn(batches * b, d, generator=g)
    z0 = 2.0 + s * torch.randn(batches * b, d, generator=g)
    rows = [{"D": d, "k": "independent", "map_err": float(((z0 - (2.0 + s * z1)) ** 2).sum(1).mean())}]
    rows[0]["cost"] = float(((z0 - z1) ** 2).sum(1).mean())
    for k in ks:
        coupler, cpu, paired = ExactOT(), [], []
        for start in range(0, batches - k + 1, k):
            a, c = z0[start * b : (start + k) * b], z1[start * b : (start + k) * b]
            t = time.process_time()
            perm = coupler.permutation(a, c)
            cpu.append((time.process_time() - t) * 1e3)
            paired.append((a, c[perm]))
        a = torch.cat([p[0] for p in paired])
        c = torch.cat([p[1] for p in paired])
        ms = statistics.median(cpu)
        rows.append(
            {
                "D": d,
                "k": k,
                "map_err": float(((a - (2.0 + s * c)) ** 2).sum(1).mean()),
                "cost": float(((a - c) ** 2).sum(1).mean()),
                "pool_ms": ms,
                "step_ms": ms / k,
            }
        )
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--dims", type=parse_ints, default=[2, 16])
    ap.add_argument("--batch", type=int, default=256)
    ap.add_argument("--ks", type=parse_ints, default=[1, 2, 4, 8, 16])
    ap.add_argument("--batches", type=int, default=16, help="batches per (D, k): a multiple of every k")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    print_header()
    print("| D | k | mean sq. distance from the OT map | mean pair cost | CPU ms per pool | CPU ms per step |")
    print("| ---: | ---: | ---: | ---: | ---: | ---: |")
    for d in args.dims:
        for r in measure(d, args.batch, args.ks, args.batches, args.seed):
            pool, step = (f"{r['pool_ms']:.1f}", f"{r['step_ms']:.1f}") if "pool_ms" in r else ("-", "-")
            print(f"| {r['D']} | {r['k']} | {r['map_err']:.4f} | {r['cost']:.3f} | {pool} | {step} |")


if __name__ == "__main__":
    main()
