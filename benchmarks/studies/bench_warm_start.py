"""exact_ot with and without its warm start across batches: CPU time and whether the pairing changes.

Usage:
    OPENBLAS_NUM_THREADS=1 python benchmarks/studies/bench_warm_start.py --sizes 256,1024 --batches 5
    python benchmarks/studies/bench_warm_start.py --sizes 256 --batches 100 --cells gauss:2,motion:16   # tie count

For every cell (``family:D``, families as in bench_couplers.py) a warm-starting coupler
first sees one batch (its reference), then both couplers pair the same ``--batches`` new
batches, timed in turn (warm, cold, warm, ...). Reported: median process-CPU ms of each,
how many batches the warm start was used for, how many permutations differed and how
many batches held identical rows (the ties that ``canonical_ties`` orders).
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path
from typing import Optional

import torch

from flowkit.couplers.exact import ExactOT  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # benchmarks/: the shared helpers
from common import FAMILIES, family_batch, parse_ints  # noqa: E402

CELLS = "gauss:2,8gaussians-to-moons:2,normal-to-8gaussians:2,motion:16,motion:64,gauss:16,gauss:64,motion:960"


def cell(family: str, n: int, d: int, batches: int, seed: int) -> Optional[dict]:
    g = torch.Generator().manual_seed(seed)
    first = family_batch(family, n, d, g)
    if first is None:
        return None
    warm, cold = (
        ExactOT(solver="scipy"),
        ExactOT(solver="scipy", warm_start=False),
    )  # the warm start is the scipy solver's
    warm.assign(*first)
    tw, tc, differ, ties, used = [], [], 0, 0, 0
    for _ in range(batches):
        a, b = family_batch(family, n, d, g)
        refs = list(warm._references.values())
        before = refs[0].cold_wins if refs else None
        s = time.process_time()
        pw = warm.assign(a, b)
        tw.append((time.process_time() - s) * 1e3)
        s = time.process_time()
        pc = cold.assign(a, b)
        tc.append((time.process_time() - s) * 1e3)
        used += refs != [] and refs[0].cold_wins == 0 and before is not None
        differ += not torch.equal(pw, pc)
        ties += torch.unique(a, dim=0).shape[0] < n or torch.unique(b, dim=0).shape[0] < n
    return {
        "family": family,
        "B": n,
        "D": d,
        "warm_ms": statistics.median(tw),
        "cold_ms": statistics.median(tc),
        "warm_used": used,
        "batches": batches,
        "differ": differ,
        "identical_rows": ties,
    }


def main(argv: Optional[list[str]] = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--sizes", type=parse_ints, default=[256, 1024])
    p.add_argument("--cells", default=CELLS, help="comma-separated family:D")
    p.add_argument("--batches", type=int, default=5)
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    if args.batches < 1:
        p.error(f"--batches must be >= 1, got {args.batches}")
    try:
        cells = [(f, int(d)) for f, d in (c.split(":") for c in args.cells.split(",") if c)]
    except ValueError:
        p.error(f"--cells must be family:D pairs, got {args.cells!r}")
    unknown = sorted({f for f, _ in cells} - set(FAMILIES))
    if unknown:
        p.error(f"--cells: unknown family {unknown[0]!r}; families: {', '.join(FAMILIES)}")
    torch.set_num_threads(1)
    print(f"load average {os.getloadavg()} at start; process CPU ms, medians of {args.batches} batches\n")
    print("| family | B | D | warm ms | cold ms | warm used | permutations differ | batches with identical rows |")
    print("|:---|---:|---:|---:|---:|---:|---:|---:|")
    for n in args.sizes:
        for family, d in cells:
            r = cell(family, n, d, args.batches, args.seed)
            if r is not None:
                print(
                    f"| {family} | {n} | {d} | {r['warm_ms']:.1f} |"
                    f" {r['cold_ms']:.1f} | {r['warm_used']}/{r['batches']} "
                    f"| {r['differ']} | {r['identical_rows']} |",
                    flush=True,
                )
    print(f"\nload average {os.getloadavg()} at end")
    return 0


if __name__ == "__main__":
    sys.exit(main())
