"""The stage-1 and sampling speed benchmarks run and report what they claim (tiny sizes)."""

from __future__ import annotations

import re
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "benchmarks"))

import bench_sampling  # noqa: E402
import bench_vqvae  # noqa: E402


def _rows(text: str, first: str) -> list[list[str]]:
    return [line.split() for line in text.splitlines() if line.startswith(first)]


def test_sampling_benchmark_counts_network_evaluations(capsys):
    assert bench_sampling.main(["--smoke", "--n", "8", "--nfe", "1", "3", "--repeats", "1"]) == 0
    out = capsys.readouterr().out
    assert re.search(r"date \d{4}-\d\d-\d\d .* commit \S+ .* load ", out)
    euler = _rows(out, "euler")
    assert [(r[1], r[2]) for r in euler] == [("1", "1"), ("3", "3")]  # steps, NFE counted by the sampler
    own = _rows(out, "divsde")  # the fixture run's sampler: DivSDE, 10 steps, one evaluation
    assert len(own) == 1 and own[0][1:3] == ["10", "1"]
    for r in euler + own:
        drift_pct, dec_pct = float(r[6]), float(r[7])
        assert float(r[3]) > 0 and abs(drift_pct + dec_pct - 100.0) < 0.2


def test_sampling_benchmark_rejects_a_missing_run(tmp_path, capsys):
    with pytest.raises(SystemExit) as exc:
        bench_sampling.main(["--run", str(tmp_path / "nope")])
    assert exc.value.code != 0 and "--run: no run folder" in capsys.readouterr().err


def test_vqvae_benchmark_interleaves_the_variants(capsys):
    bench_vqvae.main(
        [
            "--profiles",
            "cpu-quick",
            "--spatial",
            "transformer",
            "mlp",
            "--threads",
            "1",
            "--repeats",
            "1",
            "--batch",
            "2",
        ]
    )
    rows = _rows(capsys.readouterr().out, "cpu-quick")
    assert [(r[1], r[2], r[3]) for r in rows] == [("conv", "transformer", "2"), ("conv", "mlp", "2")]
    params = [int(r[7].replace(",", "")) for r in rows]
    # joint_in + joint embedding + one pre-norm layer (QKV, out, FF 64, 2 norms) + final norm + Linear(672, 128)
    transformer = (
        (3 * 32 + 32)
        + 21 * 32
        + (32 * 96 + 96)
        + (32 * 32 + 32)
        + (32 * 64 + 64)
        + (64 * 32 + 32)
        + 3 * 64
        + 672 * 128
        + 128
    )
    mlp = (63 * 128 + 128) + (128 * 128 + 128)  # Linear(63, 128) + the frame projection Linear(128, 128)
    assert params[0] - params[1] == transformer - mlp
