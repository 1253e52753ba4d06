"""Real training subprocesses killed (SIGKILL) or signalled (SIGTERM/SIGINT) and resumed
end with bitwise the same weights as an uninterrupted run."""

from __future__ import annotations

import json
import os
import random
import shlex
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

SCRIPT = Path(__file__).with_name("_train_script.py")
STEPS = 120
ENV = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


def _start(run_dir: Path, *args: str) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, str(SCRIPT), str(run_dir), "--steps", str(STEPS), *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=ENV,
        start_new_session=True,  # its own process group, like a job in a terminal
    )


def _finish(proc: subprocess.Popen, timeout: float = 120) -> tuple[int, str, str]:
    out, err = proc.communicate(timeout=timeout)
    return proc.returncode, out, err


def _logged_step(run_dir: Path) -> int:
    path = run_dir / "metrics.jsonl"
    if not path.exists():
        return 0
    lines = path.read_text().splitlines()
    for line in reversed(lines):
        try:
            return int(json.loads(line)["step"])
        except (ValueError, KeyError):
            continue
    return 0


def _wait_for_step(proc: subprocess.Popen, run_dir: Path, step: int, timeout: float = 60) -> None:
    end = time.monotonic() + timeout
    while _logged_step(run_dir) < step:
        if proc.poll() is not None:
            raise AssertionError(f"training ended before step {step}: {proc.communicate()}")
        if time.monotonic() > end:
            proc.kill()
            raise AssertionError(f"step {step} not reached in {timeout} s")
        time.sleep(0.005)


def _assert_same_weights(a_path: Path, b_path: Path, note: str = "") -> None:
    a, b = torch.load(a_path, weights_only=True), torch.load(b_path, weights_only=True)
    for part in ("model", "ema"):
        assert a[part].keys() == b[part].keys()
        for key in a[part]:
            assert torch.equal(a[part][key], b[part][key]), f"{part}.{key} differs {note}"


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> Path:
    run_dir = tmp_path_factory.mktemp("reference")
    rc, out, err = _finish(_start(run_dir))
    assert rc == 0, err
    return run_dir / "final.pt"


def test_sigterm_then_ctrl_c_checkpoint_exit0_and_resume_bitwise(tmp_path, reference):
    run_dir = tmp_path / "run"
    for sig, at in ((signal.SIGTERM, 20), (signal.SIGINT, 60)):
        proc = _start(run_dir, "--sleep", "0.02", *(["--resume"] if sig == signal.SIGINT else []))
        _wait_for_step(proc, run_dir, at)
        if sig == signal.SIGINT:
            os.killpg(proc.pid, sig)  # Ctrl-C: the main process AND its batch worker get it
        else:
            proc.send_signal(sig)
        rc, out, err = _finish(proc)
        assert rc == 0, err
        assert "interrupted=True" in out
        hint = [line for line in out.splitlines() if "resume with:" in line]
        assert hint and "--resume" in hint[0], out
        stopped = int(out.split("stopped at step ")[1].split()[0])
        assert stopped >= at
        assert (run_dir / "checkpoints" / f"ckpt-{stopped:08d}.pt").exists()
        assert not (run_dir / "final.pt").exists()
    # the printed command, run as printed, finishes the run
    command = shlex.split(hint[0].split("resume with:", 1)[1])
    rc = subprocess.run(command, env=ENV, capture_output=True, text=True, timeout=120)
    assert rc.returncode == 0, rc.stderr
    _assert_same_weights(reference, run_dir / "final.pt")


@pytest.mark.slow
def test_sigkill_at_three_random_moments_then_resume_is_bitwise_equal(tmp_path, reference):
    seed = int.from_bytes(os.urandom(4), "little")
    rng = random.Random(seed)
    note = f"(kill-point seed {seed})"
    run_dir = tmp_path / "run"
    for k, (lo, hi) in enumerate(((5, 35), (40, 75), (80, 112))):
        proc = _start(run_dir, "--sleep", "0.01", *(["--resume"] if k else []))
        _wait_for_step(proc, run_dir, rng.randint(lo, hi))
        time.sleep(rng.uniform(0.0, 0.02))  # land anywhere in a step or a checkpoint write
        proc.send_signal(signal.SIGKILL)
        proc.communicate()
        assert proc.returncode == -signal.SIGKILL, note
        assert not (run_dir / "final.pt").exists()
    rc, out, err = _finish(_start(run_dir, "--resume"))
    assert rc == 0, f"{err} {note}"
    _assert_same_weights(reference, run_dir / "final.pt", note)
    # the metrics log has each step exactly once despite the kills
    steps = [json.loads(line)["step"] for line in (run_dir / "metrics.jsonl").read_text().splitlines()]
    assert steps == list(range(1, STEPS + 1)), note
    # and so has metrics.csv, under one header
    lines = (run_dir / "metrics.csv").read_text().splitlines()
    assert lines[0].startswith("step,") and sum(line.startswith("step,") for line in lines) == 1, note
    assert [int(line.split(",")[0]) for line in lines[1:]] == list(range(1, STEPS + 1)), note
