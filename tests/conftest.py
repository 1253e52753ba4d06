"""Shared fixtures: where the real data lives, and a cache folder outside the repository."""
from __future__ import annotations

import os
from pathlib import Path

import pytest
import torch

ROOT = Path(__file__).resolve().parents[1]
SHARED = Path(os.environ.get("FLOWKIT_SHARED", ROOT.parent / "shared"))
DATA = SHARED / "data"

# Two cores are shared by the suite; more threads than cores only adds contention.
torch.set_num_threads(min(2, os.cpu_count() or 1))


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line("markers", "slow: long-running test (deselected by default, run in CI)")
    config.addinivalue_line("markers", "data: needs ../shared/data")


@pytest.fixture(scope="session")
def shared_data() -> Path:
    if not DATA.is_dir():
        pytest.skip(f"real data folder {DATA} is absent (CI has it)")
    return DATA
