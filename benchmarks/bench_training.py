"""Steps/s of the trainer for random, exact_ot and ctransform_ot coupling at batch 256.

Is coupling off the critical path? For each workload, coupler and prefetch mode the
script trains a few steps with the real Trainer and times the interval between
consecutive objective calls (one optimizer step, including waiting for the batch),
median over steps and then over repeats. Goal: with prefetching,
exact_ot costs at most 1.05x the step time of random.

Workloads:
  toy2d   2-D mixture of 8 Gaussians, ``mlp`` drift (hidden 256, depth 3), DerODE loss.
  latent  (B, 15, 512) latents, ``transformer`` drift (on CPU a small one: width 128,
          depth 2; on CUDA width 512, depth 8, heads 8), DerODE loss.

Prefetch modes: ``inline`` (coupling inside the step), ``thread`` (a background thread;
scipy's assignment solver holds the GIL), ``process`` (one DataLoader worker process),
``processN`` (N worker processes building consecutive batches in parallel).

    python benchmarks/bench_training.py                  # everything, auto device
    python benchmarks/bench_training.py --quick          # fewer steps, toy2d only
    python benchmarks/bench_training.py --device cuda --workloads latent
"""

from __future__ import annotations

import argparse
import math
import statistics
import sys
import time

import torch

import flowkit
from flowkit.devices import add_device_argument, resolve_device
from flowkit.train import TrainConfig, Trainer

try:
    import flowkit.objectives as objectives
except ImportError:  # pragma: no cover - objectives are part of the project
    objectives = None


def toy2d(n: int, gen: torch.Generator) -> torch.Tensor:
    angles = torch.randint(0, 8, (n,), generator=gen).float() * (2 * math.pi / 8)
    centers = 4.0 * torch.stack([angles.cos(), angles.sin()], 1)
    return centers + 0.3 * torch.randn(n, 2, generator=gen)


def build(workload: str, device: str):
    gen = torch.Generator().manual_seed(0)
    if workload == "toy2d":
        data = toy2d(256 * 40, gen)
        model = flowkit.drifts.build("mlp", dim=2, hidden=256, depth=3)
    else:
        data = torch.randn(256 * 8, 15, 512, generator=gen)
        if device.startswith("cuda"):
            model = flowkit.drifts.build("transformer", dim=512, seq_len=15, width=512, depth=8, heads=8)
        else:
            model = flowkit.drifts.build("transformer", dim=512, seq_len=15, width=128, depth=2, heads=4)
    return data, model


def time_steps(workload: str, coupler: str, mode: str, steps: int, warmup: int, device: str, seed: int) -> float:
    """Median seconds per step (interval between objective calls after warm-up)."""
    data, model = build(workload, device)
    loss = objectives.build("derode")
    stamps: list[float] = []

    def timed(m, batch, g):
        if device.startswith("cuda"):
            torch.cuda.synchronize()
        stamps.append(time.perf_counter())
        return loss(m, batch, g)

    cfg = TrainConfig(
        max_steps=warmup + steps,
        batch_size=256,
        lr=1e-4,
        seed=seed,
        device=device,
        progress=False,
        tensorboard=False,
        log_every=10**6,
        prefetch_coupling=mode != "inline",
        coupling_workers=(int(mode[7:] or 1) if mode.startswith("process") else 0),
    )
    result = Trainer(model, timed, data, cfg, coupler=flowkit.couplers.build(coupler)).fit()
    if result.interrupted:  # Ctrl-C / SIGTERM stop the benchmark, not just this row
        raise KeyboardInterrupt
    deltas = [b - a for a, b in zip(stamps[warmup:], stamps[warmup + 1 :])]
    return statistics.median(deltas)


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_device_argument(ap)
    ap.add_argument("--workloads", default="toy2d,latent")
    ap.add_argument("--couplers", default="random,exact_ot,ctransform_ot")
    ap.add_argument("--modes", default="inline,thread,process,process4")
    ap.add_argument("--steps", type=int, default=20)
    ap.add_argument("--warmup", type=int, default=3)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--threads", type=int, default=0, help="torch intra-op threads (0 = torch default)")
    ap.add_argument("--quick", action="store_true", help="toy2d only, 10 steps, 1 repeat")
    args = ap.parse_args(argv)
    if args.quick:
        args.workloads, args.steps, args.repeats = "toy2d", 10, 1
    if args.threads:
        torch.set_num_threads(args.threads)
    device = str(resolve_device(args.device))
    if objectives is None:
        print("flowkit.objectives is missing; nothing to benchmark", file=sys.stderr)
        return 1
    name = (
        torch.cuda.get_device_name(device) if device.startswith("cuda") else f"cpu ({torch.get_num_threads()} threads)"
    )
    print(
        f"# bench_training: batch 256, {args.steps} timed steps after {args.warmup},"
        f" median of {args.repeats} repeats, device {name}"
    )
    print(f"{'workload':8} {'coupler':14} {'prefetch':8} {'ms/step':>9} {'steps/s':>8} {'x random':>9}")
    for workload in args.workloads.split(","):
        for mode in args.modes.split(","):
            base = None
            for coupler in args.couplers.split(","):
                runs = [
                    time_steps(workload, coupler, mode, args.steps, args.warmup, device, seed=r)
                    for r in range(args.repeats)
                ]
                sec = statistics.median(runs)
                if coupler == "random":
                    base = sec
                ratio = f"{sec / base:9.3f}" if base else f"{'-':>9}"
                print(f"{workload:8} {coupler:14} {mode:8} {sec * 1e3:9.2f} {1 / sec:8.1f} {ratio}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
