"""Careless and hostile use of run folders: ``train --overwrite`` deletes only what a run
consists of, a folder is a run only when this project wrote it, a complete run's weights
are verified before ``--resume`` calls it complete.

Real folders and the real command line in subprocesses; the old run is the fixture written
by commit 0dda51c (before run folders carried a marker).
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from flowkit.outputs import OutputExistsError
from flowkit_motion.method import rundir

ROOT = Path(__file__).resolve().parents[3]
OLD_RUN = Path(__file__).resolve().parents[1] / "fixtures" / "run-0dda51c-tiny"
TINY = ["train", "--config", "dsdfm", "--profile", "tiny"]


def motion(*args: str) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONUNBUFFERED="1", FLOWKIT_THREADS="1")
    env.pop("FLOWKIT_DEBUG", None)
    return subprocess.run(
        [sys.executable, "-m", "flowkit_motion", *args], capture_output=True, text=True, timeout=300, env=env, cwd=ROOT
    )


def one_line(proc: subprocess.CompletedProcess, code: int) -> str:
    err = proc.stderr.strip()
    assert proc.returncode == code, (proc.returncode, err[-2000:])
    assert "Traceback" not in err and len(err.splitlines()) == 1, err
    return err


def snapshot(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


@pytest.fixture
def project(tmp_path) -> Path:
    """A user's project folder: a git repository, sources, and a config.toml of its own."""
    folder = tmp_path / "project"
    (folder / ".git" / "objects").mkdir(parents=True)
    (folder / ".git" / "HEAD").write_text("ref: refs/heads/main\n")
    (folder / "src").mkdir()
    (folder / "src" / "main.py").write_text("print('mine')\n")
    (folder / "config.toml").write_text('[tool.mine]\nname = "x"\n')
    return folder


@pytest.fixture
def old_run(tmp_path) -> Path:
    run = tmp_path / "old"
    shutil.copytree(OLD_RUN, run)
    return run


def test_overwrite_refuses_a_project_folder_with_a_config_toml(project):
    before = snapshot(project)
    for flags in (["--overwrite"], [], ["--resume"]):
        line = one_line(motion(*TINY, "--out", str(project), *flags), 2)
        assert "not a flowkit_motion run folder" in line and "unfinished" not in line, line
        assert "--overwrite" not in line.split("choose")[0], line
    assert snapshot(project) == before


def test_a_meta_json_of_another_program_does_not_make_a_run(project):
    (project / "meta.json").write_text(json.dumps({"name": "my package", "version": 3}))
    assert not rundir.is_run(project)
    (project / "meta.json").write_text(json.dumps({"complete": "yes"}))
    assert not rundir.is_run(project)


def test_overwrite_refuses_a_run_layout_holding_foreign_entries(project, old_run):
    # the exact files of an old run, next to the user's own
    shutil.copy(old_run / "meta.json", project / "meta.json")
    shutil.copy(old_run / "config.toml", project / "config.toml")
    assert rundir.is_run(project)
    before = snapshot(project)
    line = one_line(motion(*TINY, "--out", str(project), "--overwrite"), 2)
    assert "refusing to overwrite run folder" in line and ".git" in line and "src" in line, line
    assert snapshot(project) == before
    with pytest.raises(OutputExistsError, match=r"\.git"):
        rundir.clear(project)
    assert snapshot(project) == before


def test_an_old_run_without_marker_is_still_a_run(old_run):
    assert not (old_run / rundir.MARKER_FILE).exists()
    assert rundir.is_run(old_run)
    with pytest.raises(ValueError, match="holds a complete run"):
        rundir.folder_state(old_run, False, False, "R", "O")
    assert rundir.folder_state(old_run, True, False, "R", "O") == "complete"
    # --resume of a complete old run (no digests recorded) answers without touching it
    before = snapshot(old_run)
    proc = motion(*TINY, "--out", str(old_run), "--resume")
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "nothing to resume" in proc.stdout + proc.stderr and snapshot(old_run) == before
    # an unfinished old run: the meta.json an earlier version wrote at the start
    (old_run / "meta.json").write_text(json.dumps({"complete": False, "stages": {"stage1": {}}, "checksums": {}}))
    assert rundir.is_run(old_run)
    with pytest.raises(ValueError, match="holds an unfinished run"):
        rundir.folder_state(old_run, False, False, "R", "O")


def test_clear_deletes_exactly_the_entries_of_a_run(old_run):
    rundir.write_marker(old_run)
    (old_run / ".meta.json.abc123.tmp.json").write_text("{")  # what a killed atomic write leaves
    (old_run / "eval").mkdir()
    assert rundir.clear(old_run) is None
    assert list(old_run.iterdir()) == []


def test_a_foreign_or_newer_marker_is_named(tmp_path):
    run = tmp_path / "run"
    run.mkdir()
    (run / rundir.MARKER_FILE).write_text(json.dumps({"format": "something-else", "format_version": 1}))
    with pytest.raises(ValueError, match="is not a flowkit_motion-run marker"):
        rundir.is_run(run)
    (run / rundir.MARKER_FILE).write_text(json.dumps({"format": rundir.RUN_FORMAT, "format_version": 99}))
    with pytest.raises(ValueError, match="newer"):
        rundir.is_run(run)
    rundir.write_marker(run)
    assert rundir.read_marker(run) == {"format": rundir.RUN_FORMAT, "format_version": rundir.RUN_FORMAT_VERSION}


def test_resume_of_a_complete_run_verifies_its_weights(old_run):
    meta = json.loads((old_run / "meta.json").read_text())
    for rel in (rundir.STAGE1_FILE, rundir.STAGE2_FILE):
        rundir.record_checksum(meta, old_run, rel)
    rundir.write_meta(old_run, meta)
    with open(old_run / rundir.STAGE2_FILE, "r+b") as fh:  # one flipped byte
        fh.seek(1000)
        b = fh.read(1)
        fh.seek(1000)
        fh.write(bytes([b[0] ^ 0xFF]))
    line = one_line(motion(*TINY, "--out", str(old_run), "--resume"), 1)
    assert "stage2/model.pt" in line and "--overwrite" in line and "nothing to resume" not in line, line


def test_a_run_killed_right_after_its_marker_starts_afresh(tmp_path):
    run = tmp_path / "run"
    run.mkdir()
    rundir.write_marker(run)
    assert rundir.folder_state(run, False, False, "R", "O") == "absent"
    assert rundir.folder_state(run, False, True, "R", "O") == "absent"
