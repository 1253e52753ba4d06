"""Run folders written by earlier versions still load and sample the same motions.

The fixture ``run-0dda51c-tiny`` is a real run written by flowkit_motion at commit 0dda51c
(``flowkit-motion train --config dsdfm --profile tiny --set stage1.model.num_codes=16 --set
stage2.drift.width=16 --set stage2.drift.heads=1``, trainer checkpoints left out): three
``config.toml`` files in two schemas and ``stage1.profile`` instead of ``stage1.preset``.
``run-0dda51c-tiny-samples.npz`` holds the two motions that code sampled from it
(``flowkit-motion sample --n 2 --seed 0``).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

import flowkit_motion
from flowkit_motion.cli import main as cli_main
from flowkit_motion.data import load_samples
from flowkit_motion.method.rundir import read_run_config

FIXTURES = Path(__file__).resolve().parents[1] / "fixtures"
OLD_RUN = FIXTURES / "run-0dda51c-tiny"


def test_the_old_run_fixture_stays_small_and_has_the_old_layout():
    size = sum(p.stat().st_size for p in OLD_RUN.rglob("*") if p.is_file())
    assert size < 400_000
    assert sorted(str(p.relative_to(OLD_RUN)) for p in OLD_RUN.rglob("config.toml")) == [
        "config.toml",
        "stage1/config.toml",
        "stage2/config.toml",
    ]
    assert 'profile = "cpu-quick"' in (OLD_RUN / "config.toml").read_text()


def test_an_old_run_loads_with_its_config_upgraded():
    cfg = read_run_config(OLD_RUN)
    assert cfg["stage1"]["preset"] == "cpu-quick" and "profile" not in cfg["stage1"]
    pipe = flowkit_motion.load(OLD_RUN, device="cpu")
    assert pipe.latent_shape == (15, 16) and pipe.config["stage2"]["drift"]["width"] == 16


def test_an_old_run_samples_what_the_old_code_sampled(tmp_path):
    reference = load_samples(FIXTURES / "run-0dda51c-tiny-samples.npz")
    out = tmp_path / "s.npz"
    assert (
        cli_main(["sample", "--run", str(OLD_RUN), "--n", "2", "--seed", "0", "--no-progress", "--out", str(out)]) == 0
    )
    again = load_samples(out)
    assert again.positions.shape == (2, 60, 21, 3)
    np.testing.assert_array_equal(again.labels, reference.labels)
    np.testing.assert_allclose(again.positions, reference.positions, atol=1e-5)
