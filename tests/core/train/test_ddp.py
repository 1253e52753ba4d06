"""The trainer under `torchrun --nproc_per_node=2` (gloo on CPU): matches one process with
the same global batch (also with exact-OT coupling and random objective draws), resumes
across world sizes."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch
import torch.distributed as dist

SCRIPT = Path(__file__).with_name("_ddp_script.py")
ENV = {**{k: v for k, v in os.environ.items() if k not in ("WORLD_SIZE", "RANK", "LOCAL_RANK")}, "OMP_NUM_THREADS": "1"}

pytestmark = [pytest.mark.slow, pytest.mark.skipif(not dist.is_available(), reason="torch without distributed")]


def _run(run_dir: Path, world: int, *args: str) -> list[dict]:
    launcher = (
        [sys.executable, "-m", "torch.distributed.run", "--standalone", f"--nproc_per_node={world}"]
        if world > 1
        else [sys.executable]
    )
    proc = subprocess.run(
        [*launcher, str(SCRIPT), str(run_dir), *args], env=ENV, capture_output=True, text=True, timeout=240
    )
    assert proc.returncode == 0, proc.stderr[-4000:]
    return [json.loads(line) for line in proc.stdout.splitlines() if line.startswith("{")]


def _weights(run_dir: Path) -> dict:
    return torch.load(run_dir / "final.pt", weights_only=True)


def _max_diff(a: dict, b: dict) -> float:
    return max(float((a[p][k] - b[p][k]).abs().max()) for p in ("model", "ema") for k in a[p])


def test_two_ranks_match_one_process_and_resume_across_world_sizes(tmp_path):
    single = tmp_path / "single"
    (out,) = _run(single, 1)
    assert out["world"] == 1
    ddp = tmp_path / "ddp"
    (out,) = _run(ddp, 2)  # only rank 0 prints and writes
    assert out["world"] == 2 and out["steps"] == 40
    assert _max_diff(_weights(single), _weights(ddp)) < 1e-5
    lines = (ddp / "metrics.jsonl").read_text().splitlines()
    assert [json.loads(x)["step"] for x in lines] == list(range(1, 41))  # one writer
    # 2 ranks for 20 steps, then 1 process resumes to 40: same math, same global batches
    mixed = tmp_path / "mixed"
    _run(mixed, 2, "--steps", "20")
    (out,) = _run(mixed, 1, "--resume")
    assert out["steps"] == 40
    assert _max_diff(_weights(single), _weights(mixed)) < 1e-5


@pytest.mark.parametrize("workers", [0, 1])
def test_exact_ot_and_random_draws_match_one_process(tmp_path, workers):
    # exact OT within labels over the global batch, t and t' from the objective's
    # generator, condition-dropout coins: every rank must see the one-process numbers of
    # its rows (and the coupling worker process must build the same batches)
    single, ddp = tmp_path / "single", tmp_path / "ddp"
    _run(single, 1, "--objective", "ot", "--workers", str(workers))
    _run(ddp, 2, "--objective", "ot", "--workers", str(workers))
    assert _max_diff(_weights(single), _weights(ddp)) < 1e-5


def test_pooled_exact_ot_over_two_ranks_matches_one_process_and_resumes_inside_a_pool(tmp_path):
    # pool_steps=4: every rank solves each pool of 4 global batches and keeps its slices;
    # the 2-rank run stops at step 10 (inside the pool of steps 8-11) and resumes
    single, ddp = tmp_path / "single", tmp_path / "ddp"
    _run(single, 1, "--objective", "ot", "--pool", "4", "--workers", "1")
    _run(ddp, 2, "--objective", "ot", "--pool", "4", "--steps", "10")
    _run(ddp, 2, "--objective", "ot", "--pool", "4", "--workers", "1", "--resume")
    assert _max_diff(_weights(single), _weights(ddp)) < 1e-5
    unpooled = tmp_path / "unpooled"
    _run(unpooled, 1, "--objective", "ot")
    assert _max_diff(_weights(single), _weights(unpooled)) > 1e-3  # the pool changed the pairs


def test_denoising_score_matching_noise_matches_one_process(tmp_path):
    single, ddp = tmp_path / "single", tmp_path / "ddp"
    _run(single, 1, "--objective", "dsm")
    _run(ddp, 2, "--objective", "dsm", "--steps", "20")
    _run(ddp, 2, "--objective", "dsm", "--resume")
    assert _max_diff(_weights(single), _weights(ddp)) < 1e-5


def test_two_ranks_converge_with_direct_draws(tmp_path):
    # an objective drawing t with torch.rand itself gets each rank's own stream: the ranks'
    # draws differ (no rank repeats another's rows) and DDP still trains
    ddp = tmp_path / "ddp"
    _run(ddp, 2, "--objective", "fm", "--steps", "150")
    first_draws = [torch.load(ddp / f"draws-{rank}.pt") for rank in range(2)]
    assert not torch.equal(*first_draws)
    lines = [json.loads(x) for x in (ddp / "metrics.jsonl").read_text().splitlines()]
    first = sum(r["loss"] for r in lines[:10]) / 10
    last = sum(r["loss"] for r in lines[-10:]) / 10
    assert last < 0.6 * first, (first, last)
