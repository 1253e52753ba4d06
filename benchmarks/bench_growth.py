"""How exact_ot's time and peak memory grow with the batch size B, beside TorchCFM and the
B x B cost-matrix computation (its lower bound at high D), with the fitted exponents.

Usage:
    python benchmarks/bench_growth.py --threads 1                      # B 256..4096, D 64 and 7680
    python benchmarks/bench_growth.py --sizes 128,256,512 --dims 64 --repeats 1   # smoke run (seconds)
    PYTHONPATH=$PWD:/opt/torchcfm python benchmarks/bench_growth.py    # with TorchCFM beside it

TorchCFM is optional (``pip install --no-deps --target /opt/torchcfm torchcfm`` beside
POT keeps it out of the environment); without it its columns read n/a. Its cells stop at
the first B where one call takes longer than ``--budget-s`` (its larger B at that D then
read "over budget").

Per cell (batch family, D, B): one float32 batch (``benchmarks/bench_couplers.py``'s
families: ``gauss`` N(0, I) on both sides, ``motion`` real pose windows against N(0, I),
...). The first call of each method on a fresh coupler measures its peak memory: the
growth of the process's peak resident set (``VmHWM``, reset before the call through
``/proc/self/clear_refs``) over its resident set before it; n/a where the kernel does not
allow the reset. Then ``--repeats`` calls of exact_ot, of the cost matrix
(``|x|^2 + |y|^2 - 2 x y^T`` in float32) and of TorchCFM's ``OTPlanSampler("exact")
.sample_plan`` are timed interleaved (A B C A B C ...), medians of process CPU and wall
time. The exponent k fits ``time ~ B^k`` by least squares over the sizes of a row group.
Lines every 10 s say how far it is where stdout is not a terminal.
"""

from __future__ import annotations

import argparse
import ctypes
import ctypes.util
import math
import os
import re
import sys
import time
from pathlib import Path
from typing import Any, Callable, Optional

import torch
from common import FAMILIES, family_batch, interleaved_ms, load_torchcfm, parse_ints, print_header

import flowkit
from flowkit.couplers import auction
from flowkit.progress import track


def _kb(field: str) -> Optional[int]:
    match = re.search(rf"^{field}:\s+(\d+) kB", Path("/proc/self/status").read_text(), re.M)
    return int(match.group(1)) if match else None


_LIBC = ctypes.CDLL(ctypes.util.find_library("c") or None)


def peak_mb(fn: Callable[[], object]) -> tuple[Optional[float], float]:
    """``(peak resident growth in MB over one call of fn or None, its wall seconds)``."""
    if hasattr(_LIBC, "malloc_trim"):  # hand freed heap back, so the call's pages count anew
        _LIBC.malloc_trim(0)
    try:
        Path("/proc/self/clear_refs").write_text("5")  # resets VmHWM to the current RSS
        before = _kb("VmRSS")
    except OSError:
        before = None
    start = time.perf_counter()
    fn()
    seconds = time.perf_counter() - start
    peak = _kb("VmHWM") if before is not None else None
    return (None if peak is None else max(0, peak - before) / 1024.0), seconds


def cost_matrix(z0: torch.Tensor, z1: torch.Tensor) -> torch.Tensor:
    """The B x B squared-distance matrix in float32: the work any exact solver starts with."""
    return (z0 * z0).sum(1, keepdim=True) + (z1 * z1).sum(1)[None] - 2.0 * (z0 @ z1.T)


def exponent(sizes: list[int], times: list[Optional[float]]) -> Optional[float]:
    """Least-squares slope of log(time) on log(B) over the measured cells (None below 2)."""
    pts = [(math.log(b), math.log(t)) for b, t in zip(sizes, times) if t]
    if len(pts) < 2:
        return None
    mx, my = sum(x for x, _ in pts) / len(pts), sum(y for _, y in pts) / len(pts)
    sxx = sum((x - mx) ** 2 for x, _ in pts)
    return sum((x - mx) * (y - my) for x, y in pts) / sxx if sxx else None


def run(sizes: list[int], dims: list[int], families: tuple[str, ...], repeats: int, budget_s: float, seed: int):
    sampler_cls, note = load_torchcfm()
    cells = [(f, d, b) for f in families for d in dims for b in sizes]
    # compile (or load) the solver's kernels before the first measured call
    flowkit.couplers.build("exact_ot").pair(torch.randn(128, 8), torch.randn(128, 8))
    rows: list[dict[str, Any]] = []
    over: set[tuple[str, int]] = set()
    for family, d, b in track(cells, "growth cells", unit="cell", bar=False):
        batch = family_batch(family, b, d, torch.Generator().manual_seed(seed))
        if batch is None:
            continue
        z0, z1 = (t.float() for t in batch)
        row: dict[str, Any] = {"family": family, "D": d, "B": b}
        exact = flowkit.couplers.build("exact_ot")
        row["exact_peak_mb"], _ = peak_mb(lambda: exact.pair(z0, z1))
        row["matrix_peak_mb"], _ = peak_mb(lambda: cost_matrix(z0, z1))
        fns: list[Callable[[], object]] = [lambda: exact.pair(z0, z1), lambda: cost_matrix(z0, z1)]
        if sampler_cls is not None and (family, d) not in over:
            cfm = sampler_cls(method="exact")
            row["torchcfm_peak_mb"], first_s = peak_mb(lambda: cfm.sample_plan(z0, z1))
            if first_s > budget_s:
                over.add((family, d))
                row["torchcfm_note"] = f"one call {first_s:.0f} s > --budget-s"
            else:
                fns.append(lambda: cfm.sample_plan(z0, z1))
        elif sampler_cls is not None:
            row["torchcfm_note"] = "over budget"
        times = interleaved_ms(fns, repeats)
        row["exact_ms"], row["exact_cpu_ms"] = times[0]["wall"], times[0]["cpu"]
        row["matrix_ms"], row["matrix_cpu_ms"] = times[1]["wall"], times[1]["cpu"]
        if len(times) > 2:
            row["torchcfm_ms"], row["torchcfm_cpu_ms"] = times[2]["wall"], times[2]["cpu"]
        rows.append(row)
    return rows, note


def _f(v: Any, spec: str = ".1f") -> str:
    return "n/a" if v is None else format(v, spec)


def table(rows: list[dict[str, Any]], clock: str) -> str:
    key = "_cpu_ms" if clock == "cpu" else "_ms"
    out = [
        f"| family | D | B | exact_ot {clock} ms | peak MB | cost matrix ms | exact / matrix | torchcfm ms | "
        "torchcfm peak MB | exact / torchcfm |",
        "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    for r in rows:
        e, m, c = r["exact" + key], r["matrix" + key], r.get("torchcfm" + key)
        cfm = _f(c) if c is not None else r.get("torchcfm_note", "n/a")
        out.append(
            f"| {r['family']} | {r['D']} | {r['B']} | {e:.1f} | {_f(r['exact_peak_mb'])} | {m:.1f} | {e / m:.2f} | "
            f"{cfm} | {_f(r.get('torchcfm_peak_mb'))} | {_f(e / c if c else None, '.2f')} |"
        )
    out += [
        "",
        "| family | D | B range | exponent exact_ot | cost matrix | torchcfm |",
        "| --- | ---: | --- | ---: | ---: | ---: |",
    ]
    for family, d in dict.fromkeys((r["family"], r["D"]) for r in rows):
        group = [r for r in rows if r["family"] == family and r["D"] == d]
        bs = [r["B"] for r in group]
        fits = [exponent(bs, [r.get(name + key) for r in group]) for name in ("exact", "matrix", "torchcfm")]
        out.append(f"| {family} | {d} | {min(bs)}-{max(bs)} | " + " | ".join(_f(k, ".2f") for k in fits) + " |")
    return "\n".join(out)


def main(argv: Optional[list[str]] = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--sizes", type=parse_ints, default=[256, 512, 1024, 2048, 4096], help="batch sizes B")
    p.add_argument("--dims", type=parse_ints, default=[64, 7680], help="flattened dims D")
    p.add_argument("--families", default="gauss", help=f"comma-separated, among {', '.join(FAMILIES)}")
    p.add_argument("--repeats", type=int, default=3, help="timed calls per method and cell (median)")
    p.add_argument("--budget-s", type=float, default=60.0, help="TorchCFM stops at a D once one call takes longer")
    p.add_argument(
        "--clock",
        choices=["wall", "cpu"],
        default="cpu",
        help="clock of the table: process CPU time (default; steadier on a shared machine) or wall",
    )
    p.add_argument("--threads", type=int, default=None, help="torch.set_num_threads (default: leave torch's)")
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    families = tuple(f.strip() for f in args.families.split(",") if f.strip())
    if not families or any(f not in FAMILIES for f in families):
        p.error(f"--families must be among {', '.join(FAMILIES)}, got {args.families!r}")
    if args.repeats < 1 or args.budget_s <= 0:
        p.error("--repeats must be >= 1 and --budget-s > 0")
    if args.threads is not None:
        if args.threads < 1:
            p.error(f"--threads must be >= 1, got {args.threads}")
        torch.set_num_threads(args.threads)
    print_header()  # at the start: the commit whose code runs, the load before the run
    rows, note = run(args.sizes, args.dims, families, args.repeats, args.budget_s, args.seed)
    print(
        f"load {os.getloadavg()[0]:.2f} at the end; torch {torch.__version__} ({torch.get_num_threads()} threads); "
        f"exact_ot solver: {auction.describe()}; {note}; medians of {args.repeats} interleaved calls after 1 "
        "first call each (its peak memory).\n"
    )
    print(table(rows, args.clock))
    return 0


if __name__ == "__main__":
    sys.exit(main())
