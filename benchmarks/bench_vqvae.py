"""Stage-1 VQ-VAE speed: ms per training step (forward + backward + Adam) of each profile.

Prints one row per variant (profile x temporal model x spatial encoder) at the profile's
batch size (paper: 128, cpu-quick: 32) on random windows of the Bandai-Namco-2 shape
(60 frames x 21 joints): the median of ``--repeats`` timed steps after one warm-up step,
parameter counts and the encode+decode time of one batch in eval mode. All variants are
built first and their steps are interleaved (A, B, A, B, ...), so a change of machine
load hits every variant alike. Wall time and process CPU time are both shown: on a shared
machine the CPU time of a one-thread process is the less contended number.

    python benchmarks/bench_vqvae.py                      # both profiles
    python benchmarks/bench_vqvae.py --profiles cpu-quick --spatial transformer mlp --threads 1 --repeats 15
    python benchmarks/bench_vqvae.py --profiles cpu-quick --temporal gru gru-latent conv --threads 1
"""

from __future__ import annotations

import argparse
import itertools
import os
import statistics
import time
from typing import Callable, Optional

import torch
from common import print_header

from flowkit_motion.vqvae.presets import build_vqvae, get_preset


def prepare(name: str, batch: Optional[int], joints: int, frames: int, **overrides: str) -> dict:
    """Build one variant, run its warm-up step and return its timing closure and facts."""
    prof = get_preset(name)
    bs = batch or prof.batch_size
    torch.manual_seed(0)
    model = build_vqvae(name, num_joints=joints, frames=frames, **overrides)
    x = torch.randn(bs, frames, joints, 3) * 0.3
    model.set_normalization(x)
    opt = torch.optim.Adam(model.parameters(), lr=1e-4)

    def step() -> None:
        _, out = model(x)
        opt.zero_grad(set_to_none=True)
        out.loss.backward()
        opt.step()

    model.train()
    step()  # warm-up (allocations, codebook initialisation)
    return {"model": model, "x": x, "step": step, "batch": bs, "walls": [], "cpus": []}


def timed(fn: Callable[[], object]) -> tuple[float, float]:
    """(wall s, process CPU s) of one call."""
    w0, c0 = time.perf_counter(), time.process_time()
    fn()
    return time.perf_counter() - w0, time.process_time() - c0


def main(argv: Optional[list[str]] = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--profiles", nargs="+", default=["cpu-quick", "paper"])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--batch", type=int, default=None, help="override every profile's batch size")
    ap.add_argument("--threads", type=int, default=None, help="torch threads (default: torch's choice)")
    ap.add_argument(
        "--temporal",
        nargs="+",
        default=[None],
        choices=[None, "gru", "gru-latent", "conv"],
        help="temporal models to compare (default: each profile's own)",
    )
    ap.add_argument(
        "--spatial",
        nargs="+",
        default=[None],
        choices=[None, "transformer", "mlp"],
        help="per-frame encoders to compare (default: each profile's own)",
    )
    ap.add_argument("--joints", type=int, default=21)
    ap.add_argument("--frames", type=int, default=60)
    args = ap.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    print_header()
    print(
        f"torch {torch.__version__} (CPU capability {torch.backends.cpu.get_cpu_capability()}), "
        f"{torch.get_num_threads()} threads, {args.frames} frames x {args.joints} joints, "
        f"median of {args.repeats} interleaved steps"
    )
    variants = []
    for name, temporal, spatial in itertools.product(args.profiles, args.temporal, args.spatial):
        overrides = {k: v for k, v in (("temporal", temporal), ("spatial", spatial)) if v is not None}
        model_opts = {**get_preset(name).model, **overrides}
        v = prepare(name, args.batch, args.joints, args.frames, **overrides)
        v.update(
            name=name, temporal=model_opts.get("temporal", "gru"), spatial=model_opts.get("spatial", "transformer")
        )
        variants.append(v)
    for _ in range(args.repeats):
        for v in variants:
            wall, cpu = timed(v["step"])
            v["walls"].append(wall)
            v["cpus"].append(cpu)
    header = (
        f"{'profile':<10} {'temporal':<10} {'spatial':<11} {'batch':>5} {'train ms/step':>13} {'cpu ms/step':>11} "
        f"{'enc+dec ms':>10} {'params':>10} {'encoder':>9} {'decoder':>9} {'codebook':>9}"
    )
    print(header)
    print("-" * len(header))
    for v in variants:
        model = v["model"].eval()
        with torch.no_grad():
            model.reconstruct(v["x"])
            infer = min(timed(lambda: model.reconstruct(v["x"]))[0] for _ in range(3))
        c = model.num_parameters()
        print(
            f"{v['name']:<10} {v['temporal']:<10} {v['spatial']:<11} {v['batch']:>5} "
            f"{1000 * statistics.median(v['walls']):>13.0f} {1000 * statistics.median(v['cpus']):>11.0f} "
            f"{1000 * infer:>10.0f} {c['total']:>10,} {c['encoder']:>9,} {c['decoder']:>9,} {c['codebook']:>9,}",
            flush=True,
        )
    print(f"load at the end {', '.join(f'{x:.2f}' for x in os.getloadavg())} (1/5/15 min)")


if __name__ == "__main__":
    main()
