"""Time the OT couplers against torchcfm's OTPlanSampler("exact") and report ctransform's gap.

Usage:
    python benchmarks/bench_couplers.py                      # B in 128..1024, D in 64, 7680
    python benchmarks/bench_couplers.py --sizes 128,256 --dims 64 --repeats 3 --json out.json
    OPENBLAS_NUM_THREADS=1 python benchmarks/bench_couplers.py --threads 1 --clock cpu   # busy machine

Prints a Markdown table of median wall-clock milliseconds (``--repeats`` timed calls after
one warm-up call, the same float32 batch each time). torchcfm and POT are optional: when
``torchcfm.optimal_transport`` cannot be imported its columns read "n/a" and the script
says so. torchcfm's sampler draws pairs *with replacement* from the plan (its default), so
its output is not a permutation; it is timed as users call it.

Columns ``gap`` and ``lost`` come from one extra ctransform call with ``report_gap=True``:
gap = (cost - OPT) / OPT; lost = (cost - OPT) / (cost of the identity pairing - OPT), the
fraction of the cost reduction of exact OT over independent pairing that ctransform
gives up (the relative gap alone looks tiny in high D, where every pair costs ~2D).
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import tempfile
import time
from typing import Callable, Optional

import torch

import flowkit
from flowkit.couplers.exact import pairing_cost


def _ints(text: str) -> list[int]:
    try:
        values = [int(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated integers, got {text!r}") from None
    if not values or min(values) < 1:
        raise argparse.ArgumentTypeError(f"expected positive integers, got {text!r}")
    return values


CLOCKS = {"wall": time.perf_counter, "cpu": time.process_time}
_clock = time.perf_counter


def median_ms(fn: Callable[[], object], repeats: int) -> float:
    fn()  # warm-up: first-call allocations, lazy imports
    times = []
    for _ in range(repeats):
        start = _clock()
        fn()
        times.append((_clock() - start) * 1e3)
    return statistics.median(times)


def load_torchcfm() -> tuple[Optional[type], str]:
    try:
        import torchcfm
        from torchcfm.optimal_transport import OTPlanSampler
    except Exception as exc:  # absent, or present but broken: either way no comparison rows
        return None, f"torchcfm not importable ({type(exc).__name__}: {exc}); its columns are n/a"
    return OTPlanSampler, f"torchcfm {getattr(torchcfm, '__version__', '?')}"


def run(sizes: list[int], dims: list[int], repeats: int, seed: int, max_iter: int, solver: str) -> tuple[list[dict], str]:
    sampler_cls, cfm_note = load_torchcfm()
    exact = flowkit.couplers.build("exact_ot")
    ctrans = flowkit.couplers.build("ctransform_ot", max_iter=max_iter, solver=solver)
    ctrans_gap = flowkit.couplers.build("ctransform_ot", max_iter=max_iter, report_gap=True, solver=solver)
    rows = []
    for d in dims:
        for b in sizes:
            g = torch.Generator().manual_seed(seed)
            z0 = torch.randn(b, d, generator=g)
            z1 = torch.randn(b, d, generator=g)
            row: dict = {"B": b, "D": d}
            row["exact_ms"] = median_ms(lambda: exact.pair(z0, z1), repeats)
            if sampler_cls is not None:
                cfm = sampler_cls(method="exact")
                row["torchcfm_ms"] = median_ms(lambda: cfm.sample_plan(z0, z1), repeats)
                row["ratio"] = row["exact_ms"] / row["torchcfm_ms"]
            row["ctransform_ms"] = median_ms(lambda: ctrans.pair(z0, z1), repeats)
            _, z1p = ctrans_gap.pair(z0, z1)
            identity = pairing_cost(z0, z1, torch.arange(b))
            opt = ctrans_gap.last_exact_cost
            row["gap"] = ctrans_gap.last_gap
            row["lost"] = (ctrans_gap.last_cost - opt) / (identity - opt) if identity > opt else 0.0
            row["conflicts"] = ctrans_gap.last_conflicts
            row["iterations"] = ctrans_gap.last_iterations
            is_perm = sorted(torch.cdist(z1p, z1).argmin(1).tolist()) == list(range(b))
            row["permutation"] = is_perm
            rows.append(row)
            print(f"# done B={b} D={d}", file=sys.stderr, flush=True)
    return rows, cfm_note


def table(rows: list[dict]) -> str:
    def f(x, fmt):
        return "n/a" if x is None else format(x, fmt)

    lines = [
        "| B | D | exact_ot ms | torchcfm ms | ratio | ctransform ms | gap | lost | conflicts | iters | perm |",
        "|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|:---:|",
    ]
    for r in rows:
        lines.append(
            f"| {r['B']} | {r['D']} | {f(r['exact_ms'], '.1f')} | {f(r.get('torchcfm_ms'), '.1f')} | "
            f"{f(r.get('ratio'), '.2f')} | {f(r['ctransform_ms'], '.1f')} | {f(r['gap'], '.2e')} | "
            f"{f(r['lost'], '.2e')} | {r['conflicts']} | {r['iterations']} | {'yes' if r['permutation'] else 'NO'} |"
        )
    return "\n".join(lines)


def main(argv: Optional[list[str]] = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--sizes", type=_ints, default=[128, 256, 512, 1024], help="batch sizes B")
    p.add_argument("--dims", type=_ints, default=[64, 7680], help="flattened dims D")
    p.add_argument("--repeats", type=int, default=5, help="timed calls per cell (median reported)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--max-iter", type=int, default=500, help="ctransform_ot max_iter")
    p.add_argument("--solver", choices=["torch", "scipy"], default="torch", help="ctransform_ot solver")
    p.add_argument("--threads", type=int, default=None, help="torch.set_num_threads (default: leave torch's)")
    p.add_argument("--clock", choices=sorted(CLOCKS), default="wall",
                   help="wall (default) or cpu = process CPU time: on a shared machine, with --threads 1 "
                        "and OPENBLAS_NUM_THREADS=1, a contention-robust proxy for single-core wall time")
    p.add_argument("--json", default=None, help="also write the rows to this JSON file")
    args = p.parse_args(argv)
    global _clock
    _clock = CLOCKS[args.clock]
    if args.threads is not None:
        if args.threads < 1:
            p.error(f"--threads must be >= 1, got {args.threads}")
        torch.set_num_threads(args.threads)
    if args.repeats < 1:
        p.error(f"--repeats must be >= 1, got {args.repeats}")

    rows, cfm_note = run(args.sizes, args.dims, args.repeats, args.seed, args.max_iter, args.solver)
    env = {
        "python": platform.python_version(),
        "torch": torch.__version__,
        "torch_threads": torch.get_num_threads(),
        "cpus": os.cpu_count(),
        "loadavg_at_end": os.getloadavg() if hasattr(os, "getloadavg") else None,
        "torchcfm": cfm_note,
        "repeats": args.repeats,
        "clock": args.clock,
        "ctransform_solver": args.solver,
        "openblas_threads_env": os.environ.get("OPENBLAS_NUM_THREADS"),
    }
    print(f"{cfm_note}. torch {env['torch']} ({env['torch_threads']} threads), {env['cpus']} CPUs, "
          f"load average at end {env['loadavg_at_end']}; "
          f"OPENBLAS_NUM_THREADS={env['openblas_threads_env']}; ctransform solver {args.solver}; {args.clock} clock, "
          f"median of {args.repeats} after 1 warm-up, float32 N(0, I) batches.\n")
    print(table(rows))
    if args.json:
        out = os.path.abspath(args.json)
        fd, tmp = tempfile.mkstemp(dir=os.path.dirname(out), suffix=".tmp")
        with os.fdopen(fd, "w") as fh:
            json.dump({"env": env, "rows": rows}, fh, indent=2)
        os.replace(tmp, out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
