"""Sampling throughput: samples/s at 1, 10 and 100 network evaluations, drift vs VQ-VAE decoder.

A sample is what ``MotionPipeline.sample`` returns: noise z1 integrated to a latent by a
sampler (the stage-2 drift, ``nfe`` evaluations: ``--sampler`` with ``steps`` = each
``--nfe``, Euler by default, plus the run's own sampler, whose DivSDE evaluates the drift
once whatever its steps), then
de-normalised and decoded to 60 frames of joint positions by the stage-1 decoder. The two
parts are timed separately (median of ``--repeats``, after one warm-up call), so the table
shows which one a faster sampler would have to beat.

    python benchmarks/bench_sampling.py --smoke                       # committed tiny run, seconds
    python benchmarks/bench_sampling.py --run runs/dsdfm --threads 1  # a trained run folder
    python benchmarks/bench_sampling.py --untrained cpu-quick         # random weights, cpu-quick shapes

Speed does not depend on the weights, so ``--untrained`` measures a profile's shapes
without a training run (the drift is built from the method config's profile, the
VQ-VAE from its stage-1 preset).
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path
from typing import Any, Callable, Optional

import torch
from common import median_time, print_header

FIXTURE = Path(__file__).resolve().parent.parent / "tests" / "motion" / "fixtures" / "run-0dda51c-tiny"


def median_s(fn: Callable[[], Any], repeats: int) -> float:
    fn()  # warm-up: allocations, first-call dispatch
    return median_time(fn, repeats)


def untrained_parts(profile: str, config: str = "dsdfm") -> dict[str, Any]:
    """VQ-VAE, drift and identity latent statistics of ``profile``'s shapes, random weights."""
    from flowkit_motion.method.config import load_config
    from flowkit_motion.method.latents import LatentStats
    from flowkit_motion.method.stage2 import build_model
    from flowkit_motion.vqvae.presets import build_vqvae

    cfg = load_config(config, profile=profile)
    torch.manual_seed(0)
    frames = int(cfg["data"]["window"])
    vqvae = build_vqvae(cfg["stage1"]["preset"], num_joints=21, frames=frames, **cfg["stage1"]["model"]).eval()
    latent_shape = (frames // vqvae.downsample, vqvae.code_dim)
    num_classes = 10 if cfg["data"]["cond"] == "action" else None
    model = build_model(cfg, latent_shape, num_classes).eval()
    stats = LatentStats.fit(torch.randn(64, *latent_shape))
    return {
        "config": cfg,
        "vqvae": vqvae,
        "model": model,
        "stats": stats,
        "latent_shape": latent_shape,
        "num_classes": num_classes,
        "source": f"untrained {config} profile {profile}",
    }


def run_parts(run_dir: Path) -> dict[str, Any]:
    """The parts of a trained run folder (loaded on CPU)."""
    import flowkit_motion

    pipe = flowkit_motion.load(run_dir, device="cpu")
    num_classes = len(pipe.label_names) if pipe.conditional else None
    return {
        "config": pipe.config,
        "vqvae": pipe.vqvae,
        "model": pipe.model,
        "stats": pipe.stats,
        "latent_shape": tuple(pipe.latent_shape),
        "num_classes": num_classes,
        "source": f"run {run_dir}",
    }


def measure(
    parts: dict[str, Any], n: int, samplers: list[Optional[dict[str, Any]]], repeats: int
) -> list[dict[str, Any]]:
    """One row per sampler override (None: the run's own): drift s, decoder s, samples/s for ``n`` samples."""
    from flowkit_motion.method.stage2 import sample_latents, sampler_for

    gen = torch.Generator().manual_seed(0)
    labels = None if parts["num_classes"] is None else torch.arange(n) % parts["num_classes"]
    vqvae, stats = parts["vqvae"], parts["stats"]
    rows = []
    z_holder: dict[str, torch.Tensor] = {}
    for override in samplers:
        sampler, section = sampler_for(parts["config"], override)

        def drift() -> None:
            z_holder["z"], z_holder["nfe"] = sample_latents(
                parts["model"], sampler, n, parts["latent_shape"], labels, generator=gen, batch_size=n
            )

        t_drift = median_s(drift, repeats)

        @torch.no_grad()
        def decode() -> None:
            vqvae.decode(stats.denormalize(z_holder["z"]))

        t_dec = median_s(decode, repeats)
        rows.append(
            {
                "sampler": section["name"],
                "steps": section.get("steps", 0),
                "nfe": int(z_holder["nfe"]),
                "n": n,
                "drift_s": t_drift,
                "decode_s": t_dec,
                "samples_per_s": n / (t_drift + t_dec),
            }
        )
    return rows


def main(argv: Optional[list[str]] = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    src = ap.add_mutually_exclusive_group()
    src.add_argument("--run", type=Path, help="a trained run folder")
    src.add_argument("--untrained", metavar="PROFILE", help="random weights of this profile's shapes (e.g. cpu-quick)")
    src.add_argument("--smoke", action="store_true", help="the committed tiny run (the default)")
    ap.add_argument("--n", type=int, default=256, help="samples per timed call (one batch)")
    ap.add_argument("--nfe", type=int, nargs="+", default=[1, 10, 100], help="steps of --sampler to time")
    ap.add_argument("--sampler", default="euler", help="fixed-step sampler of the NFE sweep (one drift call per step)")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--threads", type=int, default=1, help="torch threads")
    args = ap.parse_args(argv)
    if args.n < 1 or args.repeats < 1 or min(args.nfe) < 1:
        ap.error("--n, --repeats and --nfe must be positive")
    if args.run is not None and not args.run.is_dir():
        ap.error(f"--run: no run folder at {args.run}")
    torch.set_num_threads(args.threads)
    parts = (
        run_parts(args.run)
        if args.run is not None
        else untrained_parts(args.untrained)
        if args.untrained
        else run_parts(FIXTURE)
    )
    print_header()
    vq_params = parts["vqvae"].num_parameters()["total"]
    drift_params = sum(p.numel() for p in parts["model"].parameters())
    print(
        f"torch {torch.__version__}, {torch.get_num_threads()} threads; {parts['source']}; "
        f"latents {parts['latent_shape']}; VQ-VAE {vq_params:,} params, drift {drift_params:,}; "
        f"{args.n} samples per call, median of {args.repeats}"
    )
    header = f"{'sampler':<8} {'steps':>5} {'NFE':>4} {'samples/s':>10}"
    f" {'drift ms':>9} {'decoder ms':>10} {'drift %':>8} {'decoder %':>9}"
    print(header)
    print("-" * len(header))
    samplers = [{"name": args.sampler, "steps": k} for k in args.nfe] + [None]
    for r in measure(parts, args.n, samplers, args.repeats):
        total = r["drift_s"] + r["decode_s"]
        print(
            f"{r['sampler']:<8} {r['steps']:>5} {r['nfe']:>4} {r['samples_per_s']:>10.1f} {1000 * r['drift_s']:>9.1f} "
            f"{1000 * r['decode_s']:>10.1f} {100 * r['drift_s'] / total:>8.1f} {100 * r['decode_s'] / total:>9.1f}",
            flush=True,
        )
    print(f"load at the end {', '.join(f'{x:.2f}' for x in os.getloadavg())} (1/5/15 min)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
