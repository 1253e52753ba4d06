"""The command lines keep the training engine's promises: resume, one writer per run
folder, fail fast, integrity of weight files, one-line errors, progress only on a terminal.

Every test runs the real commands in subprocesses, on the real Bandai-Namco-2 data, with
real signals; the tiny profile keeps the training ones at seconds (marked slow).
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch

ROOT = Path(__file__).resolve().parents[3]
TINY = ["train", "--config", "dsdfm", "--profile", "tiny"]


def _env(**extra: str) -> dict[str, str]:
    env = dict(os.environ, PYTHONUNBUFFERED="1", FLOWKIT_THREADS="1")
    env.pop("FLOWKIT_DEBUG", None)
    env.update(extra)
    return env


def motion(*args: str, timeout: float = 300, **env: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "flowkit_motion", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        env=_env(**env),
        cwd=ROOT,
    )


def one_error_line(proc: subprocess.CompletedProcess, code: int, *needles: str) -> str:
    """The command failed with ``code`` and exactly one stderr line holding every needle."""
    err = proc.stderr.strip()
    assert proc.returncode == code, (proc.returncode, proc.stderr[-3000:])
    assert "Traceback" not in err, err
    lines = err.splitlines()
    assert len(lines) == 1, err
    for needle in needles:
        assert needle in lines[0], (needle, lines[0])
    return lines[0]


# -- fail fast ------------------------------------------------------------------------------
def test_every_bad_value_is_named_before_anything_is_written(tmp_path):
    out = tmp_path / "run"
    proc = motion(
        *TINY,
        "--out",
        str(out),
        "--set",
        "stage2.train.lr=-1",
        "--set",
        "stage2.train.batch_size=0",
        "--set",
        "stage2.drift.heads=3",
        "--set",
        "stage2.sampler.steps=0",
        "--set",
        "stage1.train.lr=0",
    )
    line = one_error_line(
        proc,
        2,
        "config has 5 problems",
        "[stage2.train] lr",
        "[stage2.train] batch_size",
        "[stage2.drift] width (32) must be divisible by heads (3)",
        "[stage2.sampler]",
        "steps",
        "[stage1.train] lr",
    )
    assert "range() arg" not in line
    assert not out.exists()


def test_batch_size_zero_of_stage1_is_named(tmp_path):
    proc = motion(*TINY, "--out", str(tmp_path / "r"), "--set", "stage1.train.batch_size=0")
    one_error_line(proc, 2, "[stage1.train] batch_size")
    assert not (tmp_path / "r").exists()


# -- one writer -----------------------------------------------------------------------------
def test_live_lock_refuses_a_second_writer_and_a_dead_one_is_taken_over(tmp_path):
    from flowkit.train.lock import RunLock, read_lock

    run = tmp_path / "run"
    holder = subprocess.Popen(
        [
            sys.executable,
            "-c",
            "import sys, time; from flowkit.train.lock import RunLock; "
            f"RunLock({str(run)!r}).acquire(); print('locked', flush=True); time.sleep(120)",
        ],
        stdout=subprocess.PIPE,
        text=True,
        env=_env(),
    )
    try:
        assert holder.stdout.readline().strip() == "locked"
        for extra in ([], ["--overwrite"], ["--resume"]):
            proc = motion(*TINY, "--out", str(run), *extra)
            one_error_line(proc, 1, f"run folder {run} is being written by pid {holder.pid} on host")
        assert read_lock(run)["pid"] == holder.pid  # nobody touched it
    finally:
        holder.send_signal(signal.SIGKILL)
        holder.wait()
    messages = []
    with RunLock(run, log=messages.append):
        assert read_lock(run)["pid"] == os.getpid()
    assert len(messages) == 1 and f"pid {holder.pid}" in messages[0] and "no longer running" in messages[0]
    assert not (run / ".lock").exists()


# -- errors -----------------------------------------------------------------------------------
def test_device_errors_are_one_line(tmp_path):
    one_error_line(
        motion("sample", "--run", str(tmp_path), "--device", "tpu", "--out", str(tmp_path / "s.npz")),
        2,
        "error: device 'tpu' is unknown",
    )
    # train reads --device the way sample does (one resolver): the same one line, nothing written
    one_error_line(motion(*TINY, "--out", str(tmp_path / "r"), "--device", "tpu"), 2, "error: device 'tpu' is unknown")
    assert not (tmp_path / "r").exists()
    if not torch.cuda.is_available():
        one_error_line(
            motion("sample", "--run", str(tmp_path), "--device", "cuda", "--out", str(tmp_path / "s.npz")),
            1,
            "device 'cuda' is not available",
        )
        one_error_line(
            motion(*TINY, "--out", str(tmp_path / "r"), "--device", "cuda"), 1, "device 'cuda' is not available"
        )
        assert not (tmp_path / "r").exists()


def test_sample_batch_size_zero_is_named(tmp_path):
    one_error_line(
        motion("sample", "--run", str(tmp_path), "--batch-size", "0", "--out", str(tmp_path / "s.npz")),
        2,
        "--batch-size must be >= 1, got 0",
    )


def test_debug_shows_the_traceback(tmp_path):
    args = ("sample", "--run", str(tmp_path), "--device", "tpu", "--out", str(tmp_path / "s.npz"))
    assert "Traceback" in motion("--debug", *args).stderr
    assert "Traceback" in motion(*args, FLOWKIT_DEBUG="1").stderr


def _fake_run(folder: Path, meta_text: str) -> Path:
    from flowkit_motion.method.config import load_config, save_config

    folder.mkdir(parents=True)
    save_config(load_config("dsdfm", profile="tiny"), folder / "config.toml")
    (folder / "meta.json").write_text(meta_text)
    return folder


@pytest.mark.parametrize(
    "text, needle",
    [("[1, 2]", "must hold a JSON object, got list"), ('{"complete": tru', "is not valid JSON (line 1, column")],
)
def test_broken_meta_json_is_named(tmp_path, text, needle):
    run = _fake_run(tmp_path / "run", text)
    one_error_line(
        motion("sample", "--run", str(run), "--n", "2", "--out", str(tmp_path / "s.npz"), "--device", "cpu"),
        2,
        str(run / "meta.json"),
        needle,
    )


@pytest.mark.parametrize(
    "args, needle",
    [
        (["--steps", "0"], "--steps"),
        (["--batch", "-3"], "--batch"),
        (["--lr", "-1"], "--lr"),
        (["--seeds", "0"], "--seeds"),
        (["--couplers", "nope"], "unknown coupler 'nope'"),
        (["--threads", "0"], "--threads"),
    ],
)
def test_flowkit_toy2d_bad_values_are_one_line(tmp_path, args, needle):
    proc = subprocess.run(
        [sys.executable, "-m", "flowkit.cli", "toy2d", "--quick", "--out", str(tmp_path / "t"), *args],
        capture_output=True,
        text=True,
        timeout=120,
        env=_env(),
        cwd=ROOT,
    )
    one_error_line(proc, 2, "flowkit toy2d: error:", needle)
    assert not (tmp_path / "t").exists()


def test_run_ablation_bad_value_is_one_line(tmp_path):
    proc = subprocess.run(
        [
            sys.executable,
            "benchmarks/run_ablation.py",
            "--profile",
            "tiny",
            "--threads",
            "0",
            "--out",
            str(tmp_path / "a"),
        ],
        capture_output=True,
        text=True,
        timeout=120,
        env=_env(),
        cwd=ROOT,
    )
    one_error_line(proc, 2, "run_ablation.py: error: --threads must be >= 1")


def test_broken_plugin_sampler_is_one_line(tmp_path):
    info = tmp_path / "fk_cli_broken-0.1.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: fk-cli-broken\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text("[flowkit.samplers]\nshaky = fk_cli_broken:Shaky\n")
    (tmp_path / "fk_cli_broken.py").write_text("raise RuntimeError('boom on import')\n")
    proc = motion(*TINY, "--out", str(tmp_path / "r"), "--set", 'stage2.sampler.name="shaky"', PYTHONPATH=str(tmp_path))
    assert proc.returncode == 1 and "Traceback" not in proc.stderr, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert all(": warning: " in x for x in lines[:-1]), lines  # the registry's warning, one line
    assert "error: sampler 'shaky' from fk_cli_broken 0.1 failed to load: RuntimeError: boom on import" in lines[-1]
    assert not (tmp_path / "r").exists()


def test_long_messages_are_cut_with_a_count():
    from flowkit.cli_errors import one_line

    text = one_line("x" * 1000, limit=400)
    assert len(text) < 500 and "600 more characters" in text


# -- with training (slow) -------------------------------------------------------------------
def _start(args: list[str]) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "flowkit_motion", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=_env(),
        cwd=ROOT,
    )


def _signal_at(args: list[str], marker: str, sig: int, delay: float) -> subprocess.CompletedProcess:
    """Run, wait for a stdout line containing ``marker``, wait ``delay`` s, send ``sig``."""
    proc = _start(args)
    seen = []
    for line in proc.stdout:
        seen.append(line)
        if marker in line:
            time.sleep(delay)
            proc.send_signal(sig)
            break
    out, err = proc.communicate(timeout=300)
    return subprocess.CompletedProcess(proc.args, proc.returncode, "".join(seen) + out, err)


def _weights(path: Path) -> dict:
    return torch.load(path, map_location="cpu", weights_only=True)["state_dict"]


def _same_run(a: Path, b: Path) -> None:
    import flowkit_motion

    for rel in ("stage1/vqvae.pt", "stage2/model.pt"):
        wa, wb = _weights(a / rel), _weights(b / rel)
        assert wa.keys() == wb.keys() and all(torch.equal(wa[k], wb[k]) for k in wa), rel
    xa = flowkit_motion.load(a, device="cpu").sample(8, seed=0).positions
    xb = flowkit_motion.load(b, device="cpu").sample(8, seed=0).positions
    assert np.array_equal(xa, xb)


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("cli") / "reference"
    proc = motion(*TINY, "--out", str(out))
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "\r" not in proc.stderr, "progress bars drawn although stderr is not a terminal"
    return out


@pytest.mark.slow
def test_signals_checkpoint_hint_and_resume_to_the_same_weights(reference, tmp_path):
    run = tmp_path / "run"
    args = [*TINY, "--out", str(run)]
    # SIGINT during latent extraction (stage 1 takes about a second, extraction several)
    first = _signal_at(args, "stage 1: training", signal.SIGINT, 3.0)
    assert first.returncode in (130, 0), first.stderr
    assert "Traceback" not in first.stderr
    if first.returncode == 130:
        assert "interrupted:" in first.stderr and "resume with: " in first.stderr
        meta = json.loads((run / "meta.json").read_text())
        assert meta["complete"] is False
        # re-running without --resume names both possible commands
        again = motion(*args)
        line = one_error_line(again, 2, "holds an unfinished run", "--resume", "--overwrite")
        resume_cmd = line.split("continue it with: ", 1)[1].split(" or start it over with: ")[0]
        assert resume_cmd.endswith("--resume")
        # SIGTERM during stage 2 of the resumed run
        second = _signal_at(
            resume_cmd.split()[3:] if resume_cmd.startswith(sys.executable) else resume_cmd.split()[1:],
            "stage 2:",
            signal.SIGTERM,
            0.5,
        )
        assert second.returncode in (143, 0), second.stderr
        assert "Traceback" not in second.stderr
        if second.returncode == 143:
            hint = second.stderr.strip().splitlines()[-1].split("resume with: ", 1)[1]
            assert hint.endswith("--resume")
    final = motion(*args, "--resume")
    assert final.returncode == 0, final.stderr[-3000:]
    meta = json.loads((run / "meta.json").read_text())
    assert meta["complete"] is True and set(meta["checksums"]) == {"stage1/vqvae.pt", "stage2/model.pt"}
    _same_run(reference, run)


@pytest.mark.slow
def test_three_sigkills_resume_bitwise(tmp_path):
    proc = subprocess.run(
        [sys.executable, "benchmarks/bench_kill_resume.py", "--kills", "3", "--out", str(tmp_path)],
        capture_output=True,
        text=True,
        timeout=900,
        env=_env(),
        cwd=ROOT,
    )
    result = json.loads((tmp_path / "result.json").read_text())
    assert proc.returncode == 0, (result, proc.stderr[-2000:])
    assert result["kills"] >= 1 and result["identical"], result


@pytest.mark.slow
def test_altered_or_truncated_weights_are_refused_and_old_runs_load(reference, tmp_path):
    for rel in ("stage2/model.pt", "stage1/vqvae.pt"):
        for how in ("flip", "truncate"):
            run = tmp_path / f"{how}-{rel.replace('/', '-')}"
            shutil.copytree(reference, run)
            data = bytearray((run / rel).read_bytes())
            if how == "flip":
                data[len(data) // 2] ^= 0x01
            else:
                data = data[: len(data) // 3]
            (run / rel).write_bytes(bytes(data))
            proc = motion("sample", "--run", str(run), "--n", "2", "--device", "cpu", "--out", str(tmp_path / "s.npz"))
            one_error_line(proc, 1, str(run / rel), "is corrupt or was altered")
    old = tmp_path / "old"
    shutil.copytree(reference, old)
    meta = json.loads((old / "meta.json").read_text())
    del meta["checksums"]
    (old / "meta.json").write_text(json.dumps(meta))
    proc = motion("sample", "--run", str(old), "--n", "2", "--device", "cpu", "--out", str(tmp_path / "o.npz"))
    assert proc.returncode == 0 and "records no checksums" in proc.stderr, proc.stderr


@pytest.mark.slow
def test_stage1_from_and_load_refuse_an_unfinished_run(reference, tmp_path):
    half = tmp_path / "half"
    shutil.copytree(reference, half)
    meta = json.loads((half / "meta.json").read_text())
    (half / "meta.json").write_text(json.dumps({"complete": False, "stages": {}, "checksums": {}}))
    one_error_line(
        motion(
            "train", "--config", "vpsde", "--profile", "tiny", "--stage1-from", str(half), "--out", str(tmp_path / "vp")
        ),
        2,
        f"--stage1-from {half}: its stage 1 did not finish",
    )
    assert not (tmp_path / "vp").exists()
    one_error_line(
        motion("sample", "--run", str(half), "--n", "2", "--device", "cpu", "--out", str(tmp_path / "s.npz")),
        2,
        "is incomplete",
        "--resume",
    )
    assert meta["complete"] is True


def _tmpfs(folder: Path, size: str) -> None:
    folder.mkdir(parents=True)
    try:
        subprocess.run(
            ["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(folder)],
            check=True,
            capture_output=True,
            timeout=30,
        )
    except (OSError, subprocess.SubprocessError):
        pytest.skip("mounting a small tmpfs needs root")


@pytest.mark.slow
def test_disk_full_is_one_line_naming_the_file(reference, tmp_path):
    full = tmp_path / "full"
    _tmpfs(full, "64k")
    try:
        proc = motion(
            "sample", "--run", str(reference), "--n", "400", "--device", "cpu", "--out", str(full / "samples.npz")
        )
        one_error_line(proc, 1, "disk full", str(full / "samples.npz"))
        assert not list(full.iterdir())  # nothing half-written
        proc = motion(*TINY, "--out", str(full / "run"))
        one_error_line(proc, 1, "disk full", str(full / "run"))
    finally:
        subprocess.run(["umount", str(full)], capture_output=True, timeout=30)


def _torchrun(*args: str) -> list[str]:
    return [
        sys.executable,
        "-m",
        "torch.distributed.run",
        "--standalone",
        "--nproc_per_node",
        "2",
        "-m",
        "flowkit_motion",
        *args,
    ]


@pytest.mark.slow
@pytest.mark.skipif(not torch.distributed.is_available(), reason="torch without distributed")
def test_torchrun_two_ranks_train_resume_and_match_one_process(reference, tmp_path):
    run = tmp_path / "ddp"
    args = [*TINY, "--out", str(run)]
    env = _env(OMP_NUM_THREADS="1")
    for k in ("WORLD_SIZE", "RANK", "LOCAL_RANK"):
        env.pop(k, None)
    proc = subprocess.Popen(
        _torchrun(*args), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env, cwd=ROOT
    )
    for line in proc.stdout:  # rank 0 alone prints
        if "stage 2:" in line:
            time.sleep(0.5)
            proc.send_signal(signal.SIGTERM)  # torchrun forwards it to both ranks
            break
    _, err = proc.communicate(timeout=300)
    assert proc.returncode != 0
    assert json.loads((run / "meta.json").read_text())["complete"] is False
    done = subprocess.run(_torchrun(*args, "--resume"), capture_output=True, text=True, env=env, cwd=ROOT, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    assert done.stdout.count("run written to") == 1  # one rank reports
    meta = json.loads((run / "meta.json").read_text())
    assert meta["complete"] is True
    # stage 1 is trained by rank 0 alone: the very weights of one process
    a, b = _weights(reference / "stage1" / "vqvae.pt"), _weights(run / "stage1" / "vqvae.pt")
    assert all(torch.equal(a[k], b[k]) for k in a)
    # stage 2 is DDP over 2 ranks that couple the global batch and draw the one-process
    # numbers of their rows (docs/training.md): the one-process model to float rounding
    a, b = _weights(reference / "stage2" / "model.pt"), _weights(run / "stage2" / "model.pt")
    assert a.keys() == b.keys()
    width = a["blocks.0.qkv.bias"].shape[0] // 3
    for k in a:
        diff = (a[k] - b[k]).abs()
        if k.endswith(".qkv.bias"):
            # the key bias adds one constant to all of a query's attention scores, which the
            # softmax removes: its true gradient is 0 and Adam turns the rounding noise of
            # that 0 into steps of lr size; it changes no output (the samples below)
            diff = torch.cat([diff[:width], diff[2 * width :]])
        assert float(diff.max()) < 1e-5, (k, float(diff.max()))
    import flowkit_motion

    xa = flowkit_motion.load(reference, device="cpu").sample(8, seed=0).positions
    xb = flowkit_motion.load(run, device="cpu").sample(8, seed=0).positions
    assert float(np.abs(xa - xb).max()) < 1e-5


@pytest.mark.slow
def test_demo_resumes_after_sigterm(tmp_path):
    out = tmp_path / "demo"
    args = ["demo", "--quick", "--no-eval", "--out", str(out)]
    first = _signal_at(args, "stage 2:", signal.SIGTERM, 0.3)
    assert first.returncode in (143, 0) and "Traceback" not in first.stderr, first.stderr[-3000:]
    if first.returncode == 143:
        hint = first.stderr.strip().splitlines()[-1].split("resume with: ", 1)[1]
        assert hint.endswith("--resume") and " demo " in hint
    done = motion(*args, "--resume")
    assert done.returncode == 0, done.stderr[-3000:]
    assert json.loads((out / "run" / "meta.json").read_text())["complete"] is True
    assert (out / "samples.npz").is_file()


@pytest.mark.slow
def test_run_ablation_sigterm_is_one_line(tmp_path):
    proc = subprocess.Popen(
        [
            sys.executable,
            "benchmarks/run_ablation.py",
            "--profile",
            "tiny",
            "--only",
            "t3-dsdfm-s10",
            "--out",
            str(tmp_path / "a"),
            "--threads",
            "1",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=_env(),
        cwd=ROOT,
    )
    time.sleep(6.0)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=300)
    if proc.returncode == 0:
        pytest.skip("the ablation finished before the signal")
    assert proc.returncode == 143, err[-3000:]
    assert "Traceback" not in err
    last = err.strip().splitlines()[-1]
    assert last.startswith("run_ablation.py: interrupted: ") and "benchmarks/run_ablation.py" in last, last
    assert "continue with: " in last or "resume with: " in last, last


@pytest.mark.parametrize(
    "args, env, needle",
    [
        (["--threads", "0"], {}, "--threads must be 'auto' or an integer >= 1, got '0'"),
        ([], {"FLOWKIT_THREADS": "many"}, "$FLOWKIT_THREADS must be 'auto'"),
    ],
)
def test_bad_thread_count_is_one_line(tmp_path, args, env, needle):
    proc = motion(*args, "demo", "--quick", "--out", str(tmp_path / "d"), **env)
    one_error_line(proc, 2, "flowkit-motion demo: error:", needle)
    assert not (tmp_path / "d").exists()
