"""The growth benchmark runs at tiny sizes, reports what it claims, and fits exponents right."""

from __future__ import annotations

import re
import sys
from pathlib import Path

import pytest
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[3] / "benchmarks"))

import bench_growth  # noqa: E402


def test_the_exponent_fit_recovers_a_power_law():
    sizes = [256, 512, 1024, 2048]
    assert bench_growth.exponent(sizes, [3e-9 * b**2.5 for b in sizes]) == pytest.approx(2.5)
    assert bench_growth.exponent(sizes, [None, None, 1.0, None]) is None  # one point fits nothing


def test_the_cost_matrix_is_the_squared_distances():
    g = torch.Generator().manual_seed(0)
    z0, z1 = torch.randn(40, 16, generator=g), torch.randn(40, 16, generator=g)
    want = torch.cdist(z0.double(), z1.double()) ** 2
    assert torch.allclose(bench_growth.cost_matrix(z0, z1).double(), want, rtol=1e-4, atol=1e-4)


def test_peak_memory_sees_a_large_allocation():
    peak, seconds = bench_growth.peak_mb(lambda: torch.empty(64, 1024, 1024, dtype=torch.uint8).fill_(1))
    if peak is None:
        pytest.skip("this kernel does not allow resetting the peak resident set")
    assert 60 <= peak <= 100 and seconds >= 0  # 64 MiB written


def test_tiny_run_prints_the_header_the_table_and_the_exponents(capsys):
    assert bench_growth.main(["--sizes", "64,128", "--dims", "8", "--repeats", "1", "--threads", "1"]) == 0
    out = capsys.readouterr().out
    assert re.search(r"^date \d{4}-\d\d-\d\d \d\d:\d\d UTC   commit \S+   machine .* load [0-9.]+", out, re.M)
    assert re.search(r"^load [0-9.]+ at the end; .* exact_ot solver: ", out, re.M)
    rows = [ln for ln in out.splitlines() if ln.startswith("| gauss | 8 |")]
    assert [ln.split("|")[3].strip() for ln in rows[:2]] == ["64", "128"]
    assert len(rows) == 3 and rows[2].split("|")[3].strip() == "64-128"  # the exponent row
    assert all(float(ln.split("|")[4]) > 0 for ln in rows[:2])
