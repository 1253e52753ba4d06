"""What the viewer, server and browser tests share: a tiny trained run, a served app, page data."""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path
from typing import Any, Optional, Tuple

import numpy as np

CLIPS_PER_LABEL = 8
CLI = "import sys; from flowkit_motion.cli import main; sys.exit(main(sys.argv[1:]))"
ENV = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "MPLBACKEND": "Agg"}


def page_data(html: str) -> dict:
    """The JSON a viewer page carries."""
    m = re.search(r'<script id="flowkit-data" type="application/json">(.*?)</script>', html, re.S)
    assert m, "page has no data element"
    return json.loads(m.group(1))


def tiny_run(tmp_path_factory) -> Path:
    """A ``tiny``-profile DSDFM run on a label-stratified subset of the real training split,
    trained once per test session (seconds) and shared by every module that asks."""
    import flowkit_motion
    from flowkit_motion.data import load_dataset

    load_config, train_run = flowkit_motion.load_config, flowkit_motion.train_run

    out = tmp_path_factory.getbasetemp() / "viewer-tiny-run"
    if (out / "meta.json").is_file() and json.loads((out / "meta.json").read_text()).get("complete"):
        return out
    if out.exists():
        shutil.rmtree(out)
    clips = load_dataset("bandai-namco-2", split="train")
    rng = np.random.default_rng(0)
    index = []
    for c in range(len(clips.label_names)):
        rows = np.flatnonzero(clips.labels == c)
        index += rng.choice(rows, size=min(CLIPS_PER_LABEL, rows.size), replace=False).tolist()
    train_run(
        load_config("dsdfm", profile="tiny"),
        out,
        clips=clips.subset(sorted(index)),
        progress=False,
        device="cpu",
        log=lambda m: None,
    )
    return out


def start_server(
    run_dir: Optional[Path], *args: str, timeout: float = 120, pretrained: str = ""
) -> Tuple[subprocess.Popen, str]:
    """``flowkit-motion serve`` as a real subprocess on a free port of 127.0.0.1; (process, base URL).

    Serves ``run_dir``, or the pipeline named by ``pretrained``."""
    source = ["--pretrained", pretrained] if pretrained else ["--run", str(run_dir)]
    proc = subprocess.Popen(
        [sys.executable, "-c", CLI, "serve", *source, "--port", "0", "--quiet", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=ENV,
    )
    end = time.monotonic() + timeout
    line = ""
    while time.monotonic() < end:
        line = proc.stdout.readline()
        if "serving" in line or proc.poll() is not None:
            break
    m = re.search(r"http://127\.0\.0\.1:\d+", line)
    if not m:
        proc.kill()
        raise AssertionError(f"server did not start: {line!r} {proc.communicate()[1][-2000:]}")
    return proc, m.group(0)


def stop_server(proc: subprocess.Popen, timeout: float = 30) -> Tuple[int, str]:
    """Ctrl-C the server; (exit code, stderr)."""
    import signal

    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=timeout)
    return proc.returncode, err


def post(url: str, body: Any, raw: bool = False, timeout: float = 60) -> Tuple[int, Any, dict]:
    """POST a JSON body (or raw bytes); (status, parsed JSON or bytes, headers)."""
    import urllib.error
    import urllib.request

    data = body if raw else json.dumps(body).encode()
    req = urllib.request.Request(url, data=data, method="POST", headers={"Content-Type": "application/json"})
    try:
        with urllib.request.urlopen(req, timeout=timeout) as r:
            payload, status, headers = r.read(), r.status, dict(r.headers)
    except urllib.error.HTTPError as e:
        payload, status, headers = e.read(), e.code, dict(e.headers)
    if headers.get("Content-Type", "").startswith("application/json"):
        return status, json.loads(payload), headers
    return status, payload, headers


def chromium() -> str:
    """Path of a Chromium playwright can drive, or '' (then browser tests skip)."""
    for name in ("chromium", "chromium-browser"):
        path = shutil.which(name)
        if path:
            return path
    return "/usr/bin/chromium" if Path("/usr/bin/chromium").exists() else ""
