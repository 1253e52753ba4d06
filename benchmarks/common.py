"""Helpers that more than one benchmark or study uses (the scripts import nothing else of each other).

- :func:`print_header`: the date / commit / machine / load line every table starts with;
- :func:`median_time`, :func:`parse_ints`: timing and ``--sizes 256,1024`` arguments;
- :func:`interleaved_ms`, :func:`load_torchcfm`: the coupler benchmarks' interleaved
  timing and their optional TorchCFM side;
- :data:`FAMILIES`, :func:`family_batch`: the coupler benchmarks' batch families
  (Gaussian, the 2-D toys, real motion frames, the pretrained model's latents);
- :func:`add_source_arguments`, :func:`load_source`, :func:`split_latents`,
  :func:`styles_missing`: the style studies' ``--run`` / ``--pretrained`` model, its
  evaluators and its latents of real windows.

A script in ``benchmarks/studies/`` puts ``benchmarks/`` on ``sys.path`` to import this.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import subprocess
import sys
import time
from pathlib import Path
from typing import Callable, Optional

import numpy as np
import torch

FAMILIES = ("gauss", "8gaussians-to-moons", "normal-to-8gaussians", "motion", "latents")


def print_header() -> None:
    """One line: date, commit, machine and load, so a printed table says where it was measured."""
    try:
        commit = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"],
            capture_output=True,
            text=True,
            cwd=Path(__file__).parent,
            check=True,
        ).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        commit = "unknown"
    load = ", ".join(f"{v:.2f}" for v in os.getloadavg())
    print(
        f"date {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}   commit {commit}   "
        f"machine {platform.node()} ({os.cpu_count()} cores, {platform.machine()})   load {load} (1/5/15 min)"
    )


def median_time(fn: Callable[[], object], repeats: int) -> float:
    """Median wall seconds of ``repeats`` calls of ``fn``."""
    ts = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    return statistics.median(ts)


def interleaved_ms(fns: list[Callable[[], object]], repeats: int) -> list[dict[str, float]]:
    """Median CPU and wall ms of each function, timed in turn A B A B ... after one warm-up each."""
    for fn in fns:
        fn()
    cpu: list[list[float]] = [[] for _ in fns]
    wall: list[list[float]] = [[] for _ in fns]
    for _ in range(repeats):
        for k, fn in enumerate(fns):
            c, w = time.process_time(), time.perf_counter()
            fn()
            cpu[k].append((time.process_time() - c) * 1e3)
            wall[k].append((time.perf_counter() - w) * 1e3)
    return [{"cpu": statistics.median(c), "wall": statistics.median(w)} for c, w in zip(cpu, wall)]


def load_torchcfm() -> tuple[Optional[type], str]:
    """(TorchCFM's ``OTPlanSampler`` or None, a note naming its version or why it is absent)."""
    try:
        import torchcfm
        from torchcfm.optimal_transport import OTPlanSampler
    except Exception as exc:  # absent, or present but broken: either way no comparison rows
        return None, f"torchcfm not importable ({type(exc).__name__}: {exc}); its columns are n/a"
    return OTPlanSampler, f"torchcfm {getattr(torchcfm, '__version__', '?')}"


def parse_ints(text: str) -> list[int]:
    """``"256,1024"`` -> [256, 1024] (positive integers), for an argparse ``type=``."""
    try:
        values = [int(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated integers, got {text!r}") from None
    if not values or min(values) < 1:
        raise argparse.ArgumentTypeError(f"expected positive integers, got {text!r}")
    return values


_MOTION: list = []


def motion_frames() -> Optional[torch.Tensor]:
    """All Bandai-Namco-2 frames as one (F, 63) float32 tensor, or None without the data."""
    if not _MOTION:
        try:
            from flowkit_motion.data.bandai import load_bandai

            clips = load_bandai("all")
            _MOTION.append(torch.cat([torch.as_tensor(p).reshape(p.shape[0], -1) for p in clips.positions]).float())
        except Exception as exc:  # no data here: the family is skipped, and the reason printed
            print(f"# motion family skipped: {type(exc).__name__}: {exc}", file=sys.stderr)
            _MOTION.append(None)
    return _MOTION[0]


_LATENTS: list = []


def motion_latents() -> Optional[torch.Tensor]:
    """(clips, 960) normalised latents of the pretrained model, one window per training clip."""
    if not _LATENTS:
        try:
            import flowkit_motion
            from flowkit_motion.data import load_dataset

            pipe = flowkit_motion.load_pretrained("bandai-namco-2", device="cpu")
            x, _ = load_dataset("bandai-namco-2", split="train").windows(pipe.window, mode="random", rng=0)
            _LATENTS.append(torch.cat([pipe.encode(x[s : s + 256]).flatten(1) for s in range(0, len(x), 256)]).float())
        except Exception as exc:  # no data or no model here: the family is skipped, and the reason printed
            print(f"# latents family skipped: {type(exc).__name__}: {exc}", file=sys.stderr)
            _LATENTS.append(None)
    return _LATENTS[0]


def family_batch(family: str, b: int, d: int, g: torch.Generator) -> Optional[tuple[torch.Tensor, torch.Tensor]]:
    """(z0, z1) of ``family`` with B = b, D = d, or None where the family has no such cell."""
    if family == "latents":
        z = motion_latents() if d == 960 else None
        if z is None or b > z.shape[0]:
            return None
        return z[torch.randperm(z.shape[0], generator=g)[:b]], torch.randn(b, d, generator=g)
    if family == "gauss":
        return torch.randn(b, d, generator=g), torch.randn(b, d, generator=g)
    if family in ("8gaussians-to-moons", "normal-to-8gaussians"):
        if d != 2:
            return None
        from flowkit.bench.toy2d import draw

        return draw(family, b, g)
    frames = motion_frames() if d > 2 else None
    if frames is None:
        return None
    span = -(-d // frames.shape[1])  # frames per window
    starts = torch.randint(0, frames.shape[0] - span, (b,), generator=g)
    z0 = torch.stack([frames[s : s + span].reshape(-1)[:d] for s in starts.tolist()])
    z0 = (z0 - z0.mean(0)) / z0.std(0).clamp_min(1e-6)
    return z0, torch.randn(b, d, generator=g)


def split_latents(
    pipe, split: str, per_clip: int, rng: np.random.Generator
) -> tuple[torch.Tensor, np.ndarray, np.ndarray]:
    """Normalised latents of ``per_clip`` random windows of every bandai-namco-2 clip of
    ``split``, with their actions and styles."""
    from flowkit_motion.data import load_dataset

    data = load_dataset("bandai-namco-2", split=split)
    windows = [data.windows(60, mode="random", rng=rng) for _ in range(per_clip)]
    x = np.concatenate([w[0] for w in windows])
    with torch.no_grad():
        z = torch.cat([pipe.encode(x[s : s + 512]) for s in range(0, len(x), 512)])
    return z, np.concatenate([w[1] for w in windows]), np.tile(data.styles, per_clip)


def add_source_arguments(ap: argparse.ArgumentParser) -> None:
    """``--run`` / ``--pretrained`` (one of them), ``--seed`` and ``--threads``."""
    src = ap.add_mutually_exclusive_group(required=True)
    src.add_argument("--run", help="a trained run folder")
    src.add_argument("--pretrained", help="a shipped pretrained model name")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, default=1)


def load_source(a: argparse.Namespace) -> tuple:
    """The pipeline of ``--run`` / ``--pretrained`` and its action and style evaluators
    (the shipped ones of a pretrained model, else the cached bandai-namco-2 ones)."""
    torch.set_num_threads(a.threads)
    import flowkit_motion
    from flowkit_motion.eval.registry import load_evaluator

    if a.pretrained:
        from flowkit_motion.eval.shipped import pretrained_evaluators

        return (flowkit_motion.load_pretrained(a.pretrained), *pretrained_evaluators(a.pretrained))
    return (
        flowkit_motion.load(a.run),
        load_evaluator("bandai-namco-2", log=None),
        load_evaluator("bandai-namco-2", target="style", log=None),
    )


def styles_missing(pipe, a: argparse.Namespace) -> bool:
    """True (after a one-line error naming the source) when the run has no style factor."""
    if "style" in pipe.factors:
        return False
    print(
        f"error: --{'run' if a.run else 'pretrained'}: {a.run or a.pretrained} was trained without styles",
        file=sys.stderr,
    )
    return True
