"""The run-folder lock with real processes: a reused pid does not keep a stale lock alive."""

from __future__ import annotations

import json
import os
import platform
import shutil
import subprocess
import time
from pathlib import Path

import pytest

from flowkit.train.lock import RunLock, RunLockedError, boot_id, check_unlocked, process_start, read_lock

pytestmark = pytest.mark.skipif(not Path("/proc/self/stat").is_file(), reason="needs Linux /proc")


@pytest.fixture
def stranger():
    """A live process that has nothing to do with any run folder."""
    before = time.time()
    proc = subprocess.Popen(["sleep", "60"])
    after = time.time()
    try:
        yield proc, before, after
    finally:
        proc.kill()
        proc.wait()


def _write_lock(folder: Path, **info) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    (folder / ".lock").write_text(
        json.dumps(
            {"host": platform.node(), "started": "2026-01-01T00:00:00Z", "command": ["flowkit-motion", "train"], **info}
        )
        + "\n"
    )


def test_process_start_is_the_creation_time(stranger):
    proc, before, after = stranger
    # an independent clock: boot time (btime of /proc/stat) + ticks / CLK_TCK
    btime = next(
        int(line.split()[1]) for line in Path("/proc/stat").read_text().splitlines() if line.startswith("btime ")
    )
    started = btime + process_start(proc.pid) / os.sysconf("SC_CLK_TCK")
    assert before - 1.5 < started < after + 1.5, (before, started, after)
    assert process_start(2**22 + 12345) is None  # no such pid (above pid_max's default ceiling)


def test_process_start_reads_a_command_name_with_spaces_and_parentheses(tmp_path):
    odd = tmp_path / "a) b ("
    shutil.copy(shutil.which("sleep"), odd)
    proc = subprocess.Popen([str(odd), "60"])
    try:
        time.sleep(0.2)
        stat = Path(f"/proc/{proc.pid}/stat").read_text()
        assert "(a) b ()" in stat
        assert process_start(proc.pid) == int(stat[stat.rfind(")") + 1 :].split()[19])
        assert process_start(proc.pid) >= process_start(os.getpid())  # started after this test process
    finally:
        proc.kill()
        proc.wait()


def test_a_reused_pid_with_another_start_time_is_taken_over(stranger, tmp_path):
    proc, _, _ = stranger
    run = tmp_path / "run"
    _write_lock(run, pid=proc.pid, proc_start=process_start(proc.pid) + 1, boot_id=boot_id())
    check_unlocked(run)  # reads as stale: no error
    messages = []
    with RunLock(run, log=messages.append):
        info = read_lock(run)
        assert info["pid"] == os.getpid() and info["proc_start"] == process_start(os.getpid())
        assert info["boot_id"] == boot_id()
    assert len(messages) == 1 and f"pid {proc.pid} now belongs to another process" in messages[0], messages
    assert proc.poll() is None  # the unrelated process is left alone


def test_the_holder_with_its_own_start_time_is_refused(stranger, tmp_path):
    proc, _, _ = stranger
    run = tmp_path / "run"
    _write_lock(run, pid=proc.pid, proc_start=process_start(proc.pid), boot_id=boot_id())
    with pytest.raises(RunLockedError, match=f"is being written by pid {proc.pid} on host"):
        check_unlocked(run)
    with pytest.raises(RunLockedError, match=f"is being written by pid {proc.pid} on host"):
        RunLock(run, log=pytest.fail).acquire()
    assert read_lock(run)["pid"] == proc.pid  # untouched


def test_a_lock_from_before_the_last_boot_is_taken_over(stranger, tmp_path):
    proc, _, _ = stranger
    run = tmp_path / "run"
    _write_lock(run, pid=proc.pid, proc_start=process_start(proc.pid), boot_id="00000000-0000-0000-0000-000000000000")
    messages = []
    with RunLock(run, log=messages.append):
        pass
    assert len(messages) == 1 and "before this machine rebooted" in messages[0], messages


def test_a_lock_without_start_time_falls_back_to_the_pid(stranger, tmp_path):
    # locks written before the start time was recorded: a live pid still holds
    proc, _, _ = stranger
    run = tmp_path / "run"
    _write_lock(run, pid=proc.pid)
    with pytest.raises(RunLockedError, match=f"pid {proc.pid}"):
        RunLock(run, log=pytest.fail).acquire()
    proc.kill()
    proc.wait()
    messages = []
    with RunLock(run, log=messages.append):
        pass
    assert len(messages) == 1 and "no longer running" in messages[0], messages


def test_a_lock_of_another_host_is_never_taken_over(tmp_path):
    run = tmp_path / "run"
    _write_lock(run, host=platform.node() + "-elsewhere", pid=os.getpid(), proc_start=0, boot_id="x")
    with pytest.raises(RunLockedError, match="-elsewhere"):
        RunLock(run, log=pytest.fail).acquire()
