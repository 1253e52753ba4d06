"""Time the OT couplers against torchcfm's OTPlanSampler("exact") and report ctransform's gap.

Usage:
    python benchmarks/bench_couplers.py                      # every family, B 256..1024
    python benchmarks/bench_couplers.py --families gauss --sizes 128,256 --dims 64 --repeats 3 --json out.json
    OPENBLAS_NUM_THREADS=1 python benchmarks/bench_couplers.py --threads 1   # busy machine

Batch families (``--families``): ``gauss`` N(0, I) on both sides at every ``--dims``;
``8gaussians-to-moons`` and ``normal-to-8gaussians`` the 2-D toy tasks (D = 2 only);
``motion`` windows of real Bandai-Namco-2 joint positions (consecutive 20 fps frames,
21 joints x 3, flattened, cut to D columns and standardised per column) against N(0, I)
noise, at every ``--dims`` > 2 (needs the data in ../shared/data; skipped otherwise);
``latents`` the shipped pretrained model's normalised VQ-VAE latents (15 x 64 = 960
dims, as its DerODE stage trained on them) of one random 60-frame window per real
Bandai-Namco-2 training clip, drawn without replacement, against N(0, I) noise (D = 960
only; encoding the ~2300 windows takes about a minute).

exact_ot's default solver (``solver="auto"``) subtracts a compiled auction's prices
before scipy's solve where numba is installed; the column "scipy alone" times
``solver="scipy"`` in the same interleaved loop (n/a without numba). With scipy alone
exact_ot warm-starts from the potentials of an earlier batch of the same shape (see
``flowkit/couplers/exact.py``), so before the timed calls each cell feeds a fresh
coupler ``--stream`` independent batches of the same family, as training would; the
timed calls then solve a batch the coupler has not seen. TorchCFM keeps no state.

flowkit and torchcfm are timed INTERLEAVED (A B A B ..., ``--repeats`` pairs after one
warm-up call each, the same float32 batch each time), so load changes on a shared
machine hit both alike; the table has the median process-CPU and wall milliseconds of
each and their ratios. torchcfm and POT are optional: when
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
import datetime
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Callable, Optional

import torch
from common import FAMILIES, family_batch, interleaved_ms, load_torchcfm, parse_ints

import flowkit
from flowkit.couplers import auction
from flowkit.couplers.exact import pairing_cost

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


def run(
    sizes: list[int],
    dims: list[int],
    repeats: int,
    seed: int,
    max_iter: int,
    solver: str,
    families: tuple[str, ...] = ("gauss",),
    ctransform: bool = True,
    stream: int = 10,
) -> tuple[list[dict], str]:
    sampler_cls, cfm_note = load_torchcfm()
    ctrans = flowkit.couplers.build("ctransform_ot", max_iter=max_iter, solver=solver)
    ctrans_gap = flowkit.couplers.build("ctransform_ot", max_iter=max_iter, report_gap=True, solver=solver)
    rows = []
    for family in families:
        for d in dims:
            for b in sizes:
                g = torch.Generator().manual_seed(seed)
                batch = family_batch(family, b, d, g)
                if batch is None:
                    continue
                z0, z1 = batch
                row: dict = {"family": family, "B": b, "D": d}
                exact = flowkit.couplers.build("exact_ot")
                # the scipy solver alone (with its warm start), where the default is the auction's prices
                scipy_only = flowkit.couplers.build("exact_ot", solver="scipy") if auction.available() else None
                for k in range(stream):  # earlier batches of a training stream: the warm start's reference
                    earlier = family_batch(family, b, d, torch.Generator().manual_seed(seed + 1 + k))
                    for coupler in (exact, scipy_only):
                        if coupler is not None:
                            coupler.pair(*earlier)
                fns: list[Callable[[], object]] = [lambda: exact.pair(z0, z1)]
                if sampler_cls is not None:
                    cfm = sampler_cls(method="exact")
                    fns.append(lambda: cfm.sample_plan(z0, z1))
                if scipy_only is not None:
                    fns.append(lambda: scipy_only.pair(z0, z1))
                times = interleaved_ms(fns, repeats)
                row["exact_cpu_ms"], row["exact_ms"] = times[0]["cpu"], times[0]["wall"]
                if sampler_cls is not None:
                    row["torchcfm_cpu_ms"], row["torchcfm_ms"] = times[1]["cpu"], times[1]["wall"]
                    row["ratio_cpu"] = row["exact_cpu_ms"] / row["torchcfm_cpu_ms"]
                    row["ratio"] = row["exact_ms"] / row["torchcfm_ms"]
                if scipy_only is not None:
                    row["scipy_cpu_ms"] = times[-1]["cpu"]
                if not ctransform:
                    rows.append(row)
                    print(f"# done {family} B={b} D={d}", file=sys.stderr, flush=True)
                    continue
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
                print(f"# done {family} B={b} D={d}", file=sys.stderr, flush=True)
    return rows, cfm_note


def table(rows: list[dict]) -> str:
    def f(x, fmt):
        return "n/a" if x is None else format(x, fmt)

    lines = [
        "| family | B | D | exact_ot CPU ms | torchcfm CPU ms | ratio CPU |"
        " exact_ot wall ms | torchcfm wall ms | ratio wall "
        "| scipy alone CPU ms | ctransform ms | gap | lost | conflicts | iters | perm |",
        "|:---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|:---:|",
    ]
    for r in rows:
        lines.append(
            f"| {r.get('family', 'gauss')} | {r['B']} | {r['D']} | {f(r.get('exact_cpu_ms'), '.1f')} |"
            f" {f(r.get('torchcfm_cpu_ms'), '.1f')} | "
            f"{f(r.get('ratio_cpu'), '.2f')} | {f(r['exact_ms'], '.1f')} | {f(r.get('torchcfm_ms'), '.1f')} | "
            f"{f(r.get('ratio'), '.2f')} | {f(r.get('scipy_cpu_ms'), '.1f')} | {f(r.get('ctransform_ms'), '.1f')} | "
            f"{f(r.get('gap'), '.2e')} | "
            f"{f(r.get('lost'), '.2e')} | {r.get('conflicts', 'n/a')} | {r.get('iterations', 'n/a')} | "
            f"{ {True: 'yes', False: 'NO', None: 'n/a'}[r.get('permutation')] } |"
        )
    return "\n".join(lines)


def _commit() -> str:
    try:
        out = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"],
            cwd=Path(__file__).resolve().parent,
            capture_output=True,
            text=True,
            timeout=10,
        )
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return out.stdout.strip() or "unknown"


def _families(text: str) -> tuple[str, ...]:
    names = tuple(v.strip() for v in text.split(",") if v.strip())
    bad = [n for n in names if n not in FAMILIES]
    if not names or bad:
        raise argparse.ArgumentTypeError(f"families must be among {', '.join(FAMILIES)}, got {text!r}")
    return names


def main(argv: Optional[list[str]] = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--sizes", type=parse_ints, default=[256, 512, 1024], help="batch sizes B")
    p.add_argument("--dims", type=parse_ints, default=[2, 16, 64, 960, 7680], help="flattened dims D")
    p.add_argument(
        "--families", type=_families, default=FAMILIES, help=f"batch families, comma-separated: {', '.join(FAMILIES)}"
    )
    p.add_argument("--repeats", type=int, default=5, help="timed calls per cell (median reported)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument(
        "--stream",
        type=int,
        default=10,
        help="independent batches exact_ot sees before the timed ones (its warm start learns from them)",
    )
    p.add_argument("--max-iter", type=int, default=500, help="ctransform_ot max_iter")
    p.add_argument("--solver", choices=["torch", "scipy"], default="torch", help="ctransform_ot solver")
    p.add_argument(
        "--no-ctransform", action="store_true", help="time exact_ot and torchcfm only (no ctransform columns)"
    )
    p.add_argument("--threads", type=int, default=None, help="torch.set_num_threads (default: leave torch's)")
    p.add_argument(
        "--clock",
        choices=sorted(CLOCKS),
        default="wall",
        help="clock of the ctransform column: wall (default) or cpu = process CPU time (the "
        "exact_ot and torchcfm columns report both)",
    )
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
    if args.stream < 0:
        p.error(f"--stream must be >= 0, got {args.stream}")

    start_load = os.getloadavg() if hasattr(os, "getloadavg") else None
    rows, cfm_note = run(
        args.sizes,
        args.dims,
        args.repeats,
        args.seed,
        args.max_iter,
        args.solver,
        args.families,
        not args.no_ctransform,
        args.stream,
    )
    env = {
        "date": datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC"),
        "commit": _commit(),
        "machine": f"{platform.machine()} {platform.processor() or platform.system()}",
        "loadavg_at_start": start_load,
        "python": platform.python_version(),
        "torch": torch.__version__,
        "torch_threads": torch.get_num_threads(),
        "cpus": os.cpu_count(),
        "loadavg_at_end": os.getloadavg() if hasattr(os, "getloadavg") else None,
        "torchcfm": cfm_note,
        "repeats": args.repeats,
        "stream": args.stream,
        "clock": args.clock,
        "ctransform_solver": args.solver,
        "openblas_threads_env": os.environ.get("OPENBLAS_NUM_THREADS"),
    }
    print(
        f"{env['date']}, commit {env['commit']}, {env['machine']}, {env['cpus']} CPUs, load average "
        f"{env['loadavg_at_start']} at start, {env['loadavg_at_end']} at end. {cfm_note}. torch {env['torch']} "
        f"({env['torch_threads']} threads), OPENBLAS_NUM_THREADS={env['openblas_threads_env']}; ctransform solver "
        f"{args.solver}, {args.clock} clock; exact_ot and torchcfm interleaved, medians of {args.repeats} pairs "
        f"after 1 warm-up each, float32 batches; exact_ot saw {args.stream} earlier batches per cell.\n"
    )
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
