"""Shared fixtures: where the real data lives, and a cache folder outside the repository."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
import torch

ROOT = Path(__file__).resolve().parents[1]
SHARED = Path(os.environ.get("FLOWKIT_SHARED", ROOT.parent / "shared"))
DATA = SHARED / "data"

# The suite is dominated by small tensor ops, where intra-op threads cost more than
# they give (measured: a 100-step VP sampler on 4000x2 took 8.0 s with 2 threads, 0.06 s
# with 1, on a loaded 2-core machine).
torch.set_num_threads(1)


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line("markers", "slow: long-running test (deselected by default, run in CI)")


@pytest.fixture(scope="session")
def shared_data() -> Path:
    if not DATA.is_dir():
        pytest.skip(f"real data folder {DATA} is absent (CI has it)")
    return DATA


@pytest.fixture(scope="session")
def motion_cli() -> list[str]:
    """The installed ``flowkit-motion`` script (or its entry point run by this interpreter), for subprocesses."""
    import sys

    script = Path(sys.executable).with_name("flowkit-motion")
    if script.is_file():
        return [str(script)]
    return [sys.executable, "-c", "import sys; from flowkit_motion.cli import main; sys.exit(main())"]


@pytest.fixture
def spinning_cores():
    """``spin(n)``: n processes that each keep one core busy until the test ends (real load
    for the 'auto' thread and prefetch rules)."""
    import subprocess
    import sys
    import time

    procs: list = []

    def spin(n: int) -> None:
        procs.extend(subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(n))
        time.sleep(0.5)

    yield spin
    for p in procs:
        p.kill()
        p.wait()
