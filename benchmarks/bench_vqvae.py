"""Stage-1 VQ-VAE speed: ms per training step (forward + backward + Adam) of each profile.

Prints one row per profile at its own batch size (paper: 128, cpu-quick: 32) on random
windows of the Bandai-Namco-2 shape (60 frames x 21 joints), median of ``--repeats``
timed steps after one warm-up step, plus parameter counts and the encode+decode time of
one batch in eval mode. Wall time and process CPU time are both shown: on a shared
machine the CPU time per thread is the less contended number.

    python benchmarks/bench_vqvae.py                      # both profiles
    python benchmarks/bench_vqvae.py --profiles cpu-quick --repeats 10 --threads 2
    python benchmarks/bench_vqvae.py --profiles cpu-quick --temporal gru gru-latent conv --threads 1
"""
from __future__ import annotations

import argparse
import statistics
import time

import torch

from flowkit_motion.vqvae.presets import build_vqvae, get_preset


def time_profile(name: str, repeats: int, batch: int | None, joints: int, frames: int,
                 temporal: str | None = None) -> dict[str, float]:
    prof = get_preset(name)
    bs = batch or prof.batch_size
    torch.manual_seed(0)
    model = build_vqvae(name, num_joints=joints, frames=frames, **({} if temporal is None else {"temporal": temporal}))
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
    walls, cpus = [], []
    for _ in range(repeats):
        w0, c0 = time.perf_counter(), time.process_time()
        step()
        walls.append(time.perf_counter() - w0)
        cpus.append(time.process_time() - c0)
    model.eval()
    with torch.no_grad():
        model.reconstruct(x)
        w0 = time.perf_counter()
        model.reconstruct(x)
        infer = time.perf_counter() - w0
    counts = model.num_parameters()
    return {
        "batch": bs, "train_ms": 1000 * statistics.median(walls), "train_cpu_ms": 1000 * statistics.median(cpus),
        "infer_ms": 1000 * infer, "params": counts["total"], "encoder": counts["encoder"],
        "decoder": counts["decoder"], "codebook": counts["codebook"],
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--profiles", nargs="+", default=["cpu-quick", "paper"])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--batch", type=int, default=None, help="override every profile's batch size")
    ap.add_argument("--threads", type=int, default=None, help="torch threads (default: torch's choice)")
    ap.add_argument("--temporal", nargs="+", default=[None], choices=[None, "gru", "gru-latent", "conv"],
                    help="temporal models to compare (default: each profile's own)")
    ap.add_argument("--joints", type=int, default=21)
    ap.add_argument("--frames", type=int, default=60)
    args = ap.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads, {args.frames} frames x {args.joints} joints, "
          f"median of {args.repeats} steps")
    header = f"{'profile':<10} {'temporal':<10} {'batch':>5} {'train ms/step':>13} {'cpu ms/step':>11} {'enc+dec ms':>10} {'params':>10} {'encoder':>9} {'decoder':>9} {'codebook':>9}"
    print(header)
    print("-" * len(header))
    for name in args.profiles:
        for temporal in args.temporal:
            r = time_profile(name, args.repeats, args.batch, args.joints, args.frames, temporal)
            shown = temporal or get_preset(name).model.get("temporal", "gru")
            print(f"{name:<10} {shown:<10} {r['batch']:>5} {r['train_ms']:>13.0f} {r['train_cpu_ms']:>11.0f} {r['infer_ms']:>10.0f} "
                  f"{r['params']:>10,} {r['encoder']:>9,} {r['decoder']:>9,} {r['codebook']:>9,}", flush=True)


if __name__ == "__main__":
    main()
