"""SIGKILL a tiny-profile ``flowkit-motion train`` at random moments, resume it each time,
and compare the result with an uninterrupted run, bit for bit.

    python benchmarks/bench_kill_resume.py --kills 10 --out /tmp/kill-resume

Kills cycle through three phases (a random moment after the start, after the data is
loaded, after stage 2 starts), so every phase is hit whatever the machine's speed; each
attempt's output is kept in ``--out/killed-logs``. Compares the stage-1 VQ-VAE weights, the
stage-2 EMA weights and ``sample(8, seed=0)`` of both runs (``torch.equal``: exact). Prints
one JSON object (also written to ``--out/result.json``); exit 0 when everything is identical, 1 otherwise.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any, Optional, Sequence

import torch


def train_command(out: Path, resume: bool, extra: Sequence[str] = ()) -> list[str]:
    # frequent checkpoints (same math) so that kills also land between checkpoints of a stage
    cmd = [
        sys.executable,
        "-m",
        "flowkit_motion",
        "train",
        "--config",
        "dsdfm",
        "--profile",
        "tiny",
        "--set",
        "stage1.train.checkpoint_every=3",
        "--set",
        "stage2.train.checkpoint_every=20",
        "--out",
        str(out),
        "--no-progress",
        *extra,
    ]
    return cmd + (["--resume"] if resume else [])


def run_to_end(out: Path, extra: Sequence[str] = ()) -> float:
    """Train ``out`` uninterrupted; returns its wall time."""
    t0 = time.perf_counter()
    proc = subprocess.run(train_command(out, False, extra), capture_output=True, text=True)
    if proc.returncode != 0:
        raise SystemExit(f"reference run failed (rc {proc.returncode}): {proc.stderr.strip()[-2000:]}")
    return time.perf_counter() - t0


# where a kill lands: a random moment after a line the run prints (None: after the start).
# Cycling through them puts kills into every phase whatever the machine's speed:
# start-up and data loading, stage 1 (or extraction when stage 1 is done), stage 2.
PHASES = ((None, 0.5, 12.0), ("data:", 0.0, 1.5), ("stage 2:", 0.0, 3.0))


def killed_run(out: Path, kills: int, seed: int, extra: Sequence[str] = ()) -> list[dict]:
    """Start, SIGKILL at a random moment of a phase, resume; ``kills`` times, then resume to the end."""
    rng = random.Random(seed)
    log: list[dict] = []
    logs = out.parent / f"{out.name}-logs"
    logs.mkdir(parents=True, exist_ok=True)
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    attempt = 0
    while True:
        phase = PHASES[attempt % len(PHASES)] if len(log) < kills else None
        with open(logs / f"attempt-{attempt}.err", "w") as fe:
            proc = subprocess.Popen(
                train_command(out, attempt > 0, extra), stdout=subprocess.PIPE, stderr=fe, text=True, env=env
            )
            lines: list[str] = []
            reader = threading.Thread(target=lambda: lines.extend(proc.stdout), daemon=True)
            reader.start()
            killed = False
            if phase is not None:
                marker, low, high = phase
                while proc.poll() is None and marker is not None and not any(marker in x for x in lines):
                    time.sleep(0.05)
                delay = rng.uniform(low, high)
                try:
                    proc.wait(timeout=delay)
                except subprocess.TimeoutExpired:
                    proc.send_signal(signal.SIGKILL)
                    proc.wait()
                    killed = True
            else:
                proc.wait()
            reader.join(timeout=10)
        (logs / f"attempt-{attempt}.out").write_text("".join(lines))
        if killed:
            meta = _read_json(out / "meta.json") or {}
            printed = [x.strip() for x in lines if x.strip()]
            log.append(
                {
                    "phase": phase[0] or "start",
                    "after_s": round(delay, 2),
                    "finished_stages": sorted(meta.get("stages") or {}),
                    "last_line": printed[-1][:100] if printed else "(nothing printed yet)",
                }
            )
            attempt += 1
            continue
        if proc.returncode != 0:
            err = (logs / f"attempt-{attempt}.err").read_text()
            raise SystemExit(f"attempt {attempt} failed (rc {proc.returncode}): {err[-2000:]}")
        if phase is not None:
            log.append({"phase": phase[0] or "start", "finished_before_kill": True})
        return log


def _read_json(path: Path) -> Optional[dict]:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def compare(a: Path, b: Path) -> dict[str, Any]:
    """Exact equality of the two runs' VQ-VAE, stage-2 EMA weights and sample(8, seed=0)."""
    import flowkit_motion

    def weights(path: Path) -> dict[str, torch.Tensor]:
        return torch.load(path, map_location="cpu", weights_only=True)["state_dict"]

    def same(x: dict, y: dict) -> bool:
        return x.keys() == y.keys() and all(torch.equal(x[k], y[k]) for k in x)

    s1 = same(weights(a / "stage1" / "vqvae.pt"), weights(b / "stage1" / "vqvae.pt"))
    s2 = same(weights(a / "stage2" / "model.pt"), weights(b / "stage2" / "model.pt"))
    xa = flowkit_motion.load(a, device="cpu").sample(8, seed=0).positions
    xb = flowkit_motion.load(b, device="cpu").sample(8, seed=0).positions
    return {
        "vqvae_equal": s1,
        "stage2_ema_equal": s2,
        "samples_equal": bool((xa == xb).all()),
        "samples_max_abs_diff": float(abs(xa - xb).max()),
    }


def main(argv: Optional[Sequence[str]] = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--kills", type=int, default=10, help="SIGKILLs before the final resume (default 10)")
    p.add_argument("--out", default="out/kill-resume", help="work folder (replaced)")
    p.add_argument("--seed", type=int, default=0, help="seed of the kill moments")
    args = p.parse_args(argv)
    if args.kills < 0:
        p.error(f"--kills must be >= 0, got {args.kills}")
    torch.set_num_threads(1)
    os.environ.setdefault("FLOWKIT_THREADS", "1")
    work = Path(args.out)
    if work.exists():
        shutil.rmtree(work)
    work.mkdir(parents=True)
    ref_s = run_to_end(work / "reference")
    log = killed_run(work / "killed", args.kills, args.seed)
    result = {
        "kills": sum(1 for e in log if not e.get("finished_before_kill")),
        "reference_s": round(ref_s, 1),
        "attempts": log,
        **compare(work / "reference", work / "killed"),
    }
    result["identical"] = result["vqvae_equal"] and result["stage2_ema_equal"] and result["samples_equal"]
    (work / "result.json").write_text(json.dumps(result, indent=2) + "\n")
    print(json.dumps(result, indent=2))
    return 0 if result["identical"] else 1


if __name__ == "__main__":
    sys.exit(main())
