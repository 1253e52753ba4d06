"""Outputs never replace what exists unless asked, and an interrupted BVH set never looks complete.

Real commands in subprocesses on the real sample file of the old-run fixture (two motions
sampled by commit 0dda51c), a real SIGKILL in the middle of a 3,000-file export.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from flowkit.fileio import atomic_write_text
from flowkit.outputs import OutputExistsError, check_output_folder, write_folder
from flowkit_motion.cli import build_parser
from flowkit_motion.data import load_samples, save_samples

ROOT = Path(__file__).resolve().parents[3]
FIXTURES = Path(__file__).resolve().parents[1] / "fixtures"
OLD_RUN = FIXTURES / "run-0dda51c-tiny"
SAMPLES = FIXTURES / "run-0dda51c-tiny-samples.npz"


def motion(*args: str, **kw) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONUNBUFFERED="1", FLOWKIT_THREADS="1")
    env.pop("FLOWKIT_DEBUG", None)
    return subprocess.run(
        [sys.executable, "-m", "flowkit_motion", *args], capture_output=True, text=True, timeout=300, env=env, **kw
    )


def refused(proc: subprocess.CompletedProcess, *needles: str) -> str:
    err = proc.stderr.strip()
    assert proc.returncode == 2, (proc.returncode, err[-2000:])
    assert "Traceback" not in err and len(err.splitlines()) == 1, err
    for needle in needles:
        assert needle in err, (needle, err)
    return err


def test_every_writing_command_refuses_an_existing_file(tmp_path):
    mine = b"my own file, not to be lost\n"
    cases = [
        ("x.npz", ["sample", "--run", str(OLD_RUN), "--n", "2", "--out"]),
        ("x.html", ["view", str(SAMPLES), "--out"]),
        ("x.gif", ["render", str(SAMPLES), "--out"]),
        ("x.png", ["plot", str(OLD_RUN), "--out"]),
        ("x.json", ["data", "split", "bandai-namco-1", "--root", str(tmp_path), "--out"]),
        ("x.pt", ["train-evaluator", "--epochs", "1", "--out"]),
        ("x-report.json", ["train-evaluator", "--epochs", "1", "--out", str(tmp_path / "new.pt"), "--report"]),
    ]
    for name, args in cases:
        target = tmp_path / name
        target.write_bytes(mine)
        refused(motion(*args, str(target)), str(target), "--overwrite")
        assert target.read_bytes() == mine, name
    # asked to: replaced, atomically (no temporary file left beside it)
    target = tmp_path / "x.npz"
    proc = motion("sample", "--run", str(OLD_RUN), "--n", "2", "--out", str(target), "--overwrite", "--no-progress")
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert len(load_samples(target)) == 2
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "x-report.json",
        "x.gif",
        "x.html",
        "x.json",
        "x.npz",
        "x.png",
        "x.pt",
    ]  # no new.pt: the --report refusal came before training


def test_train_evaluator_force_is_overwrite():
    parser = build_parser()
    for flag in ("--overwrite", "--force"):
        assert parser.parse_args(["train-evaluator", flag]).overwrite is True
    assert parser.parse_args(["train-evaluator"]).overwrite is False


def test_evaluate_and_demo_refuse_what_they_did_not_write(tmp_path):
    prefix = tmp_path / "metrics"
    (tmp_path / "metrics.md").write_text("my notes\n")
    refused(motion("evaluate", "--samples", str(SAMPLES), "--out", str(prefix)), "metrics.md", "--overwrite")
    assert (tmp_path / "metrics.md").read_text() == "my notes\n" and not (tmp_path / "metrics.json").exists()
    project = tmp_path / "project"
    (project / "src").mkdir(parents=True)
    (project / "src" / "main.py").write_text("print('mine')\n")
    for flags in ([], ["--overwrite"], ["--resume"]):
        refused(motion("demo", "--quick", "--no-eval", "--out", str(project), *flags), "src")
    assert sorted(p.name for p in project.iterdir()) == ["src"]
    # pack-pretrained --overwrite replaces a packed model only
    proc = motion("pack-pretrained", "--run", str(OLD_RUN), "--name", "project", "--out", str(tmp_path), "--overwrite")
    assert proc.returncode == 2 and "not a packed model" in proc.stderr, proc.stderr[-2000:]
    assert sorted(p.name for p in project.iterdir()) == ["src"]


def test_a_bvh_folder_is_replaced_as_a_whole_or_refused(tmp_path):
    out = tmp_path / "bvh"
    out.mkdir()
    for i in range(5):  # an older, larger set: none of it may stay mixed with the new one
        (out / f"sample_{i:04d}_old.bvh").write_text("HIERARCHY\n")
    refused(motion("export-bvh", str(SAMPLES), "--out", str(out)), "not empty", "--overwrite")
    assert len(list(out.iterdir())) == 5
    proc = motion("export-bvh", str(SAMPLES), "--out", str(out), "--overwrite")
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert sorted(p.name for p in out.iterdir()) == ["sample_0000_walk.bvh", "sample_0001_walk-turn-left.bvh"] or (
        len(list(out.iterdir())) == 2 and all(p.suffix == ".bvh" and "_old" not in p.name for p in out.iterdir())
    )
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no temporary folder left
    # a file the command does not write is never deleted, even with --overwrite
    (out / "notes.txt").write_text("mine")
    refused(motion("export-bvh", str(SAMPLES), "--out", str(out), "--overwrite"), "notes.txt")
    assert (out / "notes.txt").read_text() == "mine"
    refused(
        motion("sample", "--run", str(OLD_RUN), "--n", "2", "--out", str(tmp_path / "s.npz"), "--bvh", str(out)),
        "--bvh",
    )
    assert not (tmp_path / "s.npz").exists()  # refused before sampling: nothing half-written


def test_write_folder_keeps_the_old_set_when_the_writer_fails(tmp_path):
    out = tmp_path / "set"
    out.mkdir()
    (out / "a.bvh").write_text("old")
    with pytest.raises(RuntimeError, match="boom"):
        with write_folder(out, overwrite=True, owns=lambda p: p.suffix == ".bvh") as tmp:
            (tmp / "b.bvh").write_text("new")
            raise RuntimeError("boom")
    assert [p.name for p in out.iterdir()] == ["a.bvh"] and (out / "a.bvh").read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["set"]
    (tmp_path / "file").write_text("x")
    with pytest.raises(OutputExistsError, match="is a file"):
        check_output_folder(tmp_path / "file", True, lambda p: True)


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into read-only folders")
def test_a_read_only_target_is_named(tmp_path):
    folder = tmp_path / "ro"
    folder.mkdir()
    folder.chmod(0o500)
    try:
        with pytest.raises(PermissionError) as info:
            atomic_write_text(folder / "out.md", "x")
        assert str(folder / "out.md") in str(info.value) and ".tmp" not in str(info.value)
    finally:
        folder.chmod(0o700)


@pytest.mark.slow
def test_sigkill_during_an_export_never_leaves_a_set_that_looks_complete(tmp_path):
    s = load_samples(SAMPLES)
    many = tmp_path / "many.npz"
    idx = np.arange(3000) % len(s)
    save_samples(many, s.positions[idx], s.labels[idx], s.label_names, s.skeleton, s.fps)
    out = tmp_path / "bvh"
    env = dict(os.environ, FLOWKIT_THREADS="1")
    proc = subprocess.Popen(
        [sys.executable, "-m", "flowkit_motion", "export-bvh", str(many), "--out", str(out)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        env=env,
    )
    deadline = time.monotonic() + 240
    written = 0
    while time.monotonic() < deadline and proc.poll() is None:
        partial = [p for p in tmp_path.iterdir() if p.name.startswith(".bvh.partial-")]
        written = len(list(partial[0].iterdir())) if partial else 0
        if written >= 200:
            break
        time.sleep(0.05)
    assert proc.poll() is None, "the export finished before it could be killed"
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    assert written >= 200
    assert not out.exists()  # the target never held a partial set
    # the next export is not confused by what the killed one left, and finishes the set
    done = motion("export-bvh", str(many), "--out", str(out))
    assert done.returncode == 0, done.stderr[-2000:]
    assert len(list(out.glob("*.bvh"))) == 3000
